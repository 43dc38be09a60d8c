# I.Ca.Ro. closed loop (seed 002) - pybullet platform at 1 kHz with its eye-in-hand camera at 30 fps, the vision
# unit (cvs), P4P (p4p_pose) and the torque loop, PBVS or IBVS with gravity compensation, in lockstep.
#   ros2 launch vs_common icaro_sim.launch.yaml [controller:=ibvs] [host:=driver] [task:=true] [overrides:=FILE]
# task:=true adds the pick and place (icaro_task): servo to the grasp, close the gripper, lift, place, open;
# it chooses the torque loop's mode on move/goal. Without it the loop servos to the grasp and stays.
# host:=sim runs the torque loop inside the simulator, every physics step (as gz_ros2_control runs its
# controllers in the simulator's process); host:=driver sends sim/joint_effort through icaro_driver from the
# icaro_controller node, over topics: the design that bench/bench_icaro_torque_loop.py measures against it.
# Every node ends the launch when it ends (on_exit: shutdown).
launch:
  - arg: {name: controller, default: pbvs, choice: [{value: pbvs}, {value: ibvs}],
          description: "pbvs: PD on t_B (section 4.1); ibvs: PD in the image plane (eq. 8)"}
  - arg: {name: host, default: sim, choice: [{value: sim}, {value: driver}],
          description: "where the 1 kHz torque loop runs: in the simulator, or in icaro_controller + icaro_driver"}
  - arg: {name: task, default: "false", choice: [{value: "true"}, {value: "false"}],
          description: "true: run the pick and place (vs_control.icaro_task_node)"}
  - arg: {name: calibration, default: $(dirname)/../icaro_calibration.yaml,
          description: "R_e^c and the gravity load as calibrated (vs calibrate icaro; icaro_calibrate_sim.launch.yaml)"}
  - arg: {name: overrides, default: $(dirname)/../icaro_overrides_none.yaml,
          description: "a parameter file loaded after the others: one run's changes (see icaro_overrides_none.yaml)"}
  - arg: {name: real_time_factor, default: "0.0", description: "simulated s per wall s; 0: as fast as lockstep allows"}
  - arg: {name: lockstep_timeout, default: "5.0", description: "wall s the simulator waits for an answer to a frame"}
  - group:
      children:
        - push-ros-namespace: {namespace: icaro}
        - set_parameters_from_file: {filename: $(dirname)/../icaro.yaml}
        - set_parameters_from_file: {filename: $(var calibration)}
        - set_parameters_from_file: {filename: $(dirname)/../icaro_sim.yaml}
        - set_parameters_from_file: {filename: $(var overrides)}
        - node:
            pkg: vs_sim
            exec: sim
            name: sim
            output: screen
            on_exit: shutdown
            param:
              - {name: control.law, value: $(var controller)}
              - {name: torque_loop.host, value: $(var host)}
              - {name: real_time_factor, value: $(var real_time_factor)}
              - {name: lockstep.timeout, value: $(var lockstep_timeout)}
        - node: {pkg: vs_drivers, exec: cvs, name: cvs, output: screen, on_exit: shutdown}
        - node: {pkg: vs_perception, exec: p4p_pose, name: p4p_pose, output: screen, on_exit: shutdown}
        # host:=driver: the torque loop as a node, and the driver between it and the simulated robot
        - node: {pkg: vs_control, exec: icaro_controller, name: icaro_controller, if: $(equals $(var host) driver),
                 output: screen, on_exit: shutdown,
                 # the simulated vision unit's processing and serial link (camera.latency of config/icaro_sim.yaml)
                 param: [{name: control.law, value: $(var controller)}, {name: vision.delay, value: "0.033"}]}
        - node: {pkg: vs_drivers, exec: icaro_driver, name: icaro_driver, if: $(equals $(var host) driver),
                 output: screen, on_exit: shutdown,
                 # the controller's state at its own rate
                 param: [{name: backend, value: sim}, {name: publish_rate, value: "1000.0"}]}
        # the pick and place: with the loop in the simulator, it hears the simulator's joints and drives its gripper
        - node: {pkg: vs_control, exec: icaro_task, name: icaro_task, output: screen, on_exit: shutdown,
                 if: $(and $(var task) $(equals $(var host) sim)),
                 remap: [{from: joint_states, to: sim/joint_states}, {from: gripper/cmd, to: sim/gripper}]}
        - node: {pkg: vs_control, exec: icaro_task, name: icaro_task, output: screen, on_exit: shutdown,
                 if: $(and $(var task) $(equals $(var host) driver))}
