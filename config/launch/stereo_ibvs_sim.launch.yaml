# Stereo IBVS - pybullet arm with a parallel stereo rig on its flange, blob features per camera, stereo servo,
# velocity arm driver.
#   ros2 launch vs_common stereo_ibvs_sim.launch.yaml [feature:=stereo_2d|points_3d|disparity] [gain:=0.5]
launch:
  # feature: stereo_2d | points_3d | disparity (the seed's three feature vectors); gain: lambda
  - arg: {name: feature, default: points_3d,
          choice: [{value: stereo_2d}, {value: points_3d}, {value: disparity}],
          description: "the stereo servo's feature vector"}
  - arg: {name: gain, default: "0.5", description: "the servo's gain lambda"}
  - arg: {name: real_time_factor, default: "1.0", description: "simulated s per wall s; 0: as fast as lockstep allows"}
  - group:
      children:
        - push-ros-namespace: {namespace: stereo_ibvs}
        - set_parameters_from_file: {filename: $(dirname)/../stereo_ibvs.yaml}
        - set_parameters_from_file: {filename: $(dirname)/../stereo_ibvs_sim.yaml}
        - node: {pkg: vs_sim, exec: sim, name: sim, output: screen, on_exit: shutdown,
                 param: [{name: real_time_factor, value: $(var real_time_factor)}]}
        - node: {pkg: vs_perception, exec: blob_detector, name: left_detector, output: screen, on_exit: shutdown,
                 remap: [{from: camera/image_raw, to: left/image_raw}, {from: features, to: left/features}]}
        - node: {pkg: vs_perception, exec: blob_detector, name: right_detector, output: screen, on_exit: shutdown,
                 remap: [{from: camera/image_raw, to: right/image_raw}, {from: features, to: right/features}]}
        - node: {pkg: vs_control, exec: stereo_servo, name: stereo_servo, output: screen, on_exit: shutdown,
                 param: [{name: control.feature, value: $(var feature)}, {name: control.gain, value: $(var gain)}]}
        - node: {pkg: vs_drivers, exec: arm_driver, name: arm_driver, output: screen, on_exit: shutdown,
                 param: [{name: backend, value: sim}]}
        # the URDF of arm.model with the rig's frames (config/stereo_ibvs.yaml's rig.*), joint states into TF
        - node: {pkg: vs_drivers, exec: robot_state, name: robot_state, output: screen, on_exit: shutdown,
                 param: [{name: robot.model, value: arm}, {name: robot.stereo_rig, value: true}]}
