# MARCO in simulation (driver:=sim): the pybullet stand-in and the graph's timing, beyond config/marco.yaml.
/**:
  ros__parameters:
    use_sim_time: true

/**/sim:
  ros__parameters:
    use_sim_time: false        # the simulator is the clock
    scene: marco
    seed: 3
    camera.period: 0.06        # the seed's sample time
    camera.noise_std: 2.0
    # the 4-disc target upright on a wall, its centre 1 m ahead of the camera at the goal pose
    # (camera at x = DX + b0 = 0.17 m, height r + h + h0 = 0.3075 m; board front face 5 mm before its centre)
    target.center: [1.175, 0.0, 0.3075]
    target.spacing: 0.2
    target.disc_radius: 0.025
    target.board_size: 0.4
    # the initial pose (robot.x, .y, .theta, .pan, .tilt) is an argument of config/launch/marco_sim.launch.yaml
    lockstep.topics: ["sim/cmd_vel:geometry_msgs/msg/TwistStamped", "sim/pan_tilt/cmd:sensor_msgs/msg/JointState"]
    # long enough that a loaded machine's pause (seen: > 1 s on CI) does not let the robot run a frame
    # on an old command; a graph that has died is the watchdog's business, not this wait's
    lockstep.timeout: 5.0

/**/blob_detector:
  ros__parameters:
    image_reliable: true
