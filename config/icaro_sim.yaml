# I.Ca.Ro. in simulation: the camera as mounted (not as calibrated), the image noise, the target and
# the start of the pick-and-place approach.

# IBVS's s_d and Z_d (eq. 6-8), taught as the seed teaches them: read with the robot at its goal (in the
# vision unit's order, pixels; vs_sim.icaro_loop.IcaroScenario.desired_features), for every node that runs
# the torque loop (the simulator, or icaro_controller)
/**:
  ros__parameters:
    use_sim_time: true                    # the simulator's, which sets it false for itself
    control.ibvs.s_d: [402.08, 112.0, 781.7, 274.35, 620.21, 653.23, 240.36, 493.03]
    control.ibvs.z_d: [0.2492, 0.2504, 0.2508, 0.2496]

/**/sim:
  ros__parameters:
    use_sim_time: false                   # the simulator is the clock
    scene: icaro
    # every frame waits for the vision unit's answer (PBVS with the loop in the simulator: for p4p_pose's too)
    lockstep.topics: ["features:geometry_msgs/msg/PolygonStamped"]
    lockstep.timeout: 5.0                 # wall s; see config/marco_sim.yaml
    # the real mounting: z_c along z_e but off by (1.5, -2, 3) deg (section 2.3: "not physically achievable")
    camera.R_e_c_true: [0.998021197, -0.053230332, -0.03346973, 0.052304075, 0.998239517, -0.027966946,
                        0.034899497, 0.026161002, 0.999048361]
    camera.position_e: [0.06, 0.0, 0.08]  # lens centre on the platform, F_e axes, m
    camera.noise_px: 0.15                 # centroid noise, standard deviation
    camera.latency: 0.033                 # image to controller (CVS processing and the serial link), s
    target.center: [0.0, 0.0, 0.86]       # top centre of the cylinder on the table, fixed frame, m
    target.yaw_deg: 20.0                  # its turn about the vertical (not of interest, section 2.3)
    target.mass: 0.1                      # kg: the part's weight loads the platform once it is held
    gripper.reach: 0.003                  # m: the part's top centre this close to the grasp point is picked
    start.q: [0.1837, 0.2761, 0.2676]     # carriages at the start: camera 0.36 m above the target, 13 mm aside

/**/cvs:
  ros__parameters:
    image_reliable: true                  # in lockstep a lost image is a frame never answered
