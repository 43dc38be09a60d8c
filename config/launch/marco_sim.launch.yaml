# MARCO closed loop - pybullet Pioneer 2 with pan/tilt camera, blob features, IBVS, J+ kinematics, driver.
#   ros2 launch vs_common marco_sim.launch.yaml [driver:=hardware] [law:=two_stage] [x:=-0.4 ...]
# Every node ends the launch when it ends (on_exit: shutdown): a graph that drives a robot is not left
# running with a dead member.
launch:
  # driver:=hardware runs the same graph on the real robot (no simulator)
  - arg: {name: driver, default: sim, choice: [{value: sim}, {value: hardware}],
          description: "sim: the pybullet robot; hardware: the real one (config/marco_hardware.yaml)"}
  # law:=two_stage is the seed's T = -lambda L+ e then J+ T (via the ibvs node), composite is -lambda (L J)+ e
  - arg: {name: law, default: composite, choice: [{value: composite}, {value: two_stage}],
          description: "control law of marco_kinematics"}
  # x..tilt: the simulated start pose
  - arg: {name: x, default: "-0.35", description: "start pose: robot x (m)"}
  - arg: {name: y, default: "0.06", description: "start pose: robot y (m)"}
  - arg: {name: theta, default: "0.08", description: "start pose: robot heading (rad)"}
  - arg: {name: pan, default: "-0.05", description: "start pose: camera pan (rad)"}
  - arg: {name: tilt, default: "0.04", description: "start pose: camera tilt (rad)"}
  - arg: {name: real_time_factor, default: "1.0", description: "simulated s per wall s; 0: as fast as lockstep allows"}
  # lockstep_timeout: wall seconds the simulator waits for the graph's answer to a frame; past it, time runs
  # free at real_time_factor (1 if 0) until the graph answers a frame again: the driver's watchdog stops a robot
  # whose controller died that long plus its 0.5 s of sim time after the death (bench/bench_watchdog_after_kill.py)
  - arg: {name: lockstep_timeout, default: "5.0", description: "wall s the simulator waits for an answer to a frame"}
  - group:
      children:
        - push-ros-namespace: {namespace: marco}
        - set_parameters_from_file: {filename: $(dirname)/../marco.yaml}
        - set_parameters_from_file: {filename: $(dirname)/../marco_$(var driver).yaml}
        - node:
            pkg: vs_sim
            exec: sim
            name: sim
            if: $(equals $(var driver) sim)
            output: screen
            on_exit: shutdown
            param:
              - {name: robot.x, value: $(var x)}
              - {name: robot.y, value: $(var y)}
              - {name: robot.theta, value: $(var theta)}
              - {name: robot.pan, value: $(var pan)}
              - {name: robot.tilt, value: $(var tilt)}
              - {name: real_time_factor, value: $(var real_time_factor)}
              - {name: lockstep.timeout, value: $(var lockstep_timeout)}
        - node: {pkg: vs_perception, exec: blob_detector, name: blob_detector, output: screen, on_exit: shutdown}
        - node: {pkg: vs_control, exec: ibvs, name: ibvs, if: $(equals $(var law) two_stage), output: screen,
                 on_exit: shutdown}
        - node: {pkg: vs_control, exec: marco_kinematics, name: marco_kinematics, output: screen, on_exit: shutdown,
                 param: [{name: control.law, value: $(var law)}]}
        - node: {pkg: vs_drivers, exec: pioneer_driver, name: pioneer_driver, output: screen, on_exit: shutdown,
                 param: [{name: backend, value: $(var driver)}]}
        # the URDF from config/marco.yaml's kinematics.* on robot_description, pan and tilt into TF
        - node: {pkg: vs_drivers, exec: robot_state, name: robot_state, output: screen, on_exit: shutdown,
                 param: [{name: robot.model, value: marco}]}
