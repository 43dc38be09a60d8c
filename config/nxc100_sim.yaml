# The NXC-100 cell in simulation (seed 001): the HP3JC before two webcams, and a red 3-inch ball.
# World frame: z up, the robot's S axis at the origin, its front along +x; the cameras stand at +x
# and look back at it. Ball positions and paths are in base_link, everything else in world.
# Lists of numbers must be written with a decimal point (ROS types them as double arrays).
/**:
  ros__parameters:
    use_sim_time: true           # every node of the simulated graph runs on /clock ...

/**/sim:
  ros__parameters:
    use_sim_time: false          # ... that the simulator publishes
    scene: nxc100
    # EGL (llvmpipe here) with its shadow-map pass off (vs_sim.egl_shadow_pass): 40 ms a stereo pair of
    # the cell against TinyRenderer's 155 (in-process, 2026-12-24), which kept an rclpy simulator busy
    # and made moves wait for it (the moving ball 25 mm behind instead of 7). auto falls back to tiny
    # where EGL cannot load; both are calibrated to the same K (nxc100_scene.rendering_camera)
    renderer: auto
    seed: 1
    # two Logitech-class webcams at 640x480: 45 deg vertical, 57.8 deg horizontal field of view
    camera.width: 640
    camera.height: 480
    camera.fx: 579.41
    camera.fy: 579.41
    camera.cx: 319.5
    camera.cy: 239.5
    camera.period: 0.1           # the thesis's block matching ran about 7 maps/s
    camera.noise_std: 2.0
    # the arm on the floor at the world origin (base_link 133 mm above the floor), at home
    robot.base_xyz: [0.0, 0.0, 0.0]
    robot.q0: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    # the rig 1.45 m in front of the robot and above it, both cameras aimed behind the end
    # effector's upright pose: the robot's reach is 1.0-1.3 m away (Table 3.3: z 1.06-1.28 m)
    stereo.center: [1.45, 0.0, 0.75]
    stereo.look_at: [0.25, 0.0, 0.35]
    stereo.baseline: 0.12
    stereo.convergent: true
    # the target: still | track | tool (on the flange, for camera-to-base calibration) | hidden
    ball.mode: track
    ball.radius: 0.0381
    ball.position: [0.42, 0.10, 0.30]
    ball.path: figure8           # figure8 | polygon
    ball.speed: 0.05             # m/s
    ball.path_center: [0.40, 0.0, 0.40]   # the whole path inside the driver's workspace box (z >= 0.25)
    ball.path_size: [0.06, 0.20, 0.10]   # half-amplitudes in depth (x), width (y), height (z)
    ball.polygon: [0.40, -0.20, 0.22, 0.40, 0.20, 0.22, 0.46, 0.0, 0.45]
    ball.tool_offset: [0.0, 0.0, 0.0]
    # smaller red balls by the back wall, 2.5-2.9 m from the cameras: beyond the robot's reach
    distractors.positions: [-1.30, -0.75, 0.35, -1.30, 0.70, 0.60, -1.10, 0.30, 0.05, -1.25, -0.25, 0.85]
    distractors.radius: 0.03
    clutter.wall_x: -1.5
    clutter.boxes: 4
    # chessboard for `vs calibrate stereo`: 9x6 inner corners, 30 mm squares, a new pose every 2 s
    calibration.board: false
    calibration.poses: 24
    calibration.period: 2.0
    calibration.pattern: [9, 6]
    calibration.square: 0.03
    # the NXC-100 graph may run free; for a lockstep run: ["target/point:geometry_msgs/msg/PointStamped"]
    # (but the detector publishes nothing when it sees no ball, so each such frame waits the timeout)
    lockstep.topics: [""]
    lockstep.timeout: 2.0
