# NXC-100 stereo PBVS - pybullet HP3JC before two webcams, stereo detector, controller, point-to-point driver.
#   ros2 launch vs_common nxc100_sim.launch.yaml [phase:=stereo_calibration|camera_to_base] [calibration:=DIR]
launch:
  # driver:=hardware: the real cabinet over HSES (config/nxc100_hardware.yaml), no simulator
  - arg: {name: driver, default: sim, choice: [{value: sim}, {value: hardware}],
          description: "sim: the pybullet arm; hardware: the real cabinet"}
  # phase: stereo_calibration (chessboard, sim only: run `vs calibrate stereo --topics`),
  #        camera_to_base (ball 6 cm before the flange, on the cameras' side, as `vs calibrate camera-to-base`
  #        assumes by default), track (the servo loop)
  - arg: {name: phase, default: track,
          choice: [{value: stereo_calibration}, {value: camera_to_base}, {value: track}],
          description: "what runs: the chessboard, the ball on the flange, or the servo loop"}
  # calibration: the directory `vs calibrate` wrote left.yaml, right.yaml, extrinsics.yaml, camera_to_base.yaml into
  - arg: {name: calibration, default: out/nxc100_calibration, description: "directory of the calibration files"}
  # ball: track | still (the ball's mode in phase track); speed: of the ball along its path (m/s)
  - arg: {name: ball, default: track, choice: [{value: track}, {value: still}],
          description: "the ball's mode in phase track"}
  - arg: {name: speed, default: "0.05", description: "speed of the ball along its path (m/s)"}
  - arg: {name: real_time_factor, default: "1.0", description: "simulated s per wall s; 0: as fast as lockstep allows"}
  # board_period: s per chessboard pose in phase stereo_calibration (`vs calibrate stereo --min-interval`)
  - arg: {name: board_period, default: "2.0", description: "s of simulated time per chessboard pose"}
  - group:
      children:
        - push-ros-namespace: {namespace: nxc100}
        - set_parameters_from_file: {filename: $(dirname)/../nxc100.yaml}
        - set_parameters_from_file: {filename: $(dirname)/../nxc100_$(var driver).yaml}
        # one simulator entry per phase (only one runs): what the scene shows differs
        - node:
            pkg: vs_sim
            exec: sim
            name: sim
            if: $(and $(equals $(var driver) sim) $(equals $(var phase) stereo_calibration))
            output: screen
            on_exit: shutdown
            param:
              - {name: calibration.board, value: true}
              - {name: calibration.period, value: $(var board_period)}
              - {name: ball.mode, value: hidden}
              - {name: real_time_factor, value: $(var real_time_factor)}
        - node:
            pkg: vs_sim
            exec: sim
            name: sim
            if: $(and $(equals $(var driver) sim) $(equals $(var phase) camera_to_base))
            output: screen
            on_exit: shutdown
            param:
              - {name: ball.mode, value: tool}
              - {name: ball.tool_offset, value: [0.0, 0.0, -0.06]}
              - {name: real_time_factor, value: $(var real_time_factor)}
        - node:
            pkg: vs_sim
            exec: sim
            name: sim
            if: $(and $(equals $(var driver) sim) $(equals $(var phase) track))
            output: screen
            on_exit: shutdown
            param:
              - {name: ball.mode, value: $(var ball)}
              - {name: ball.speed, value: $(var speed)}
              - {name: real_time_factor, value: $(var real_time_factor)}
        # the detector, the driver and robot_state run in phases camera_to_base and track
        - node:
            pkg: vs_perception
            exec: stereo_detector
            name: stereo_detector
            unless: $(equals $(var phase) stereo_calibration)
            output: screen
            on_exit: shutdown
            param:
              - {name: calibration.left, value: $(var calibration)/left.yaml}
              - {name: calibration.right, value: $(var calibration)/right.yaml}
              - {name: calibration.extrinsics, value: $(var calibration)/extrinsics.yaml}
        - node:
            pkg: vs_control
            exec: nxc100_controller
            name: nxc100_controller
            if: $(equals $(var phase) track)
            output: screen
            on_exit: shutdown
            param: [{name: calibration.camera_to_base, value: $(var calibration)/camera_to_base.yaml}]
        - node:
            pkg: vs_drivers
            exec: nxc100_driver
            name: nxc100_driver
            unless: $(equals $(var phase) stereo_calibration)
            output: screen
            on_exit: shutdown
            param: [{name: backend, value: $(var driver)}]
        # the HP3JC's URDF on robot_description, the driver's joint states into TF
        - node:
            pkg: vs_drivers
            exec: robot_state
            name: robot_state
            unless: $(equals $(var phase) stereo_calibration)
            output: screen
            on_exit: shutdown
            param: [{name: robot.model, value: arm}, {name: arm.model, value: hp3jc}]
