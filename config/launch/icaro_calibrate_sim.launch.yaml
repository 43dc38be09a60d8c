# I.Ca.Ro. calibration (seed 002, section 2.3) in simulation, through the graph as on hardware: the pybullet
# platform (torque_loop.host driver), cvs, p4p_pose, icaro_driver and icaro_calibrator, which holds the
# platform with a PID through effort_cmd at each pose until it is at rest, moves it along the axes of F_e,
# and writes R_e^c (eq. 1, made a rotation) and the gravity load to one parameter file, then ends the launch.
#   ros2 launch vs_common icaro_calibrate_sim.launch.yaml [output:=/path/icaro_calibration.yaml]
# Lockstep waits for the calibrator's command of every frame (sim/joint_effort, stamped with the frame),
# so the PID runs as a sampled loop at the camera rate whatever the machine's speed.
launch:
  - arg: {name: output, default: icaro_calibration.yaml, description: "the calibration file to write"}
  - arg: {name: real_time_factor, default: "0.0", description: "simulated s per wall s; 0: as fast as lockstep allows"}
  - arg: {name: lockstep_timeout, default: "5.0", description: "wall s the simulator waits for an answer to a frame"}
  - group:
      children:
        - push-ros-namespace: {namespace: icaro}
        - set_parameters_from_file: {filename: $(dirname)/../icaro.yaml}
        - set_parameters_from_file: {filename: $(dirname)/../icaro_sim.yaml}
        - node:
            pkg: vs_sim
            exec: sim
            name: sim
            output: screen
            on_exit: shutdown
            param:
              - {name: torque_loop.host, value: driver}
              - {name: real_time_factor, value: $(var real_time_factor)}
              - {name: lockstep.timeout, value: $(var lockstep_timeout)}
              - {name: lockstep.topics, value: ["features:geometry_msgs/msg/PolygonStamped",
                                                "sim/joint_effort:sensor_msgs/msg/JointState"]}
        - node: {pkg: vs_drivers, exec: cvs, name: cvs, output: screen, on_exit: shutdown}
        - node: {pkg: vs_perception, exec: p4p_pose, name: p4p_pose, output: screen, on_exit: shutdown}
        - node: {pkg: vs_drivers, exec: icaro_driver, name: icaro_driver, output: screen, on_exit: shutdown,
                 # joint states every physics step, so the one of each frame's time is there when its features come
                 param: [{name: backend, value: sim}, {name: publish_rate, value: "1000.0"}]}
        - node: {pkg: vs_control, exec: icaro_calibrator, name: icaro_calibrator, output: screen, on_exit: shutdown,
                 param: [{name: output, value: $(var output)}]}
