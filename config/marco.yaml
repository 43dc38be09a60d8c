# MARCO (seed 000): 2-D visual servoing of a Pioneer 2 DX with a Sony EVI-D30/D31
# pan/tilt camera.  ROS 2 parameter file; flat dotted names; SI units (m, s, rad).
# Sources of the figures: vs_control/marco_kinematics.py (MarcoParams docstring).
/**:
  ros__parameters:
    # Kinematic chain of seed section 2 (vs_control.marco_kinematics.MarcoParams).
    kinematics.dx: 0.13        # DX: pan axis ahead of the wheel axle (estimate; calibrate)
    kinematics.h: 0.21         # h: pan/tilt centre above the axle (estimate; calibrate)
    kinematics.r: 0.0825       # r: wheel radius (16.5 cm Pioneer 2-DX wheels)
    kinematics.a0: 0.0         # a0, b0, h0: optical centre in the tilt frame: left,
    kinematics.b0: 0.04        #   along the line of sight, up (estimates; the seed
    kinematics.h0: 0.015       #   obtains them by neck-eye calibration)
    # Command limits of (v, w1, w2, w3) and joint ranges.
    limits.v_max: 0.5          # m/s, chosen operating limit (P2-DX firmware cap: 2.2 m/s)
    limits.w_max: 1.0          # rad/s, chosen operating limit (firmware cap: 500 deg/s)
    limits.pan_rate_max: 1.3962634   # 80 deg/s, EVI-D30/D31 fastest pan speed
    limits.tilt_rate_max: 0.8726646  # 50 deg/s, EVI-D30/D31 fastest tilt speed
    limits.v_accel_max: 0.3          # m/s^2, how fast the base ramps (ARCOS TransAccel default): the law's
    limits.w_accel_max: 1.75         # rad/s^2   command changes no faster, so that base and head keep in step
    limits.pan_min: -1.7453293       # -100 deg (pan is positive to the left)
    limits.pan_max: 1.7453293        # +100 deg
    limits.tilt_min: -0.4363323      # -25 deg (tilt is positive looking down)
    limits.tilt_max: 0.4363323       # +25 deg
    # EVI-D30/D31 at the wide end (48.8 deg horizontal view) grabbed as PAL by a
    # PXC200 with square pixels, 768x576: fx = 384 / tan(24.4 deg).  Ideal
    # principal point (pixel centres at integers); calibrate for real use.
    camera.width: 768
    camera.height: 576
    camera.fx: 846.5
    camera.fy: 846.5
    camera.cx: 383.5
    camera.cy: 287.5
    # Control (seed section 4 and 6; its "about 60 ms" sample time is the camera's, config/marco_sim.yaml).
    control.gain: 0.5                # lambda, 1/s (not given by the seed)
    control.interaction: current_at_desired_depth  # L(s, Z*): the seed does not estimate depth
    control.law: composite           # -lambda (L J)+ e; two_stage is the seed's J+ (-lambda L+ e)
    control.desired_depth: 1.0       # Z*, m (not given by the seed)
    # s*: the target square seen from Z* on the optical axis, upright, in the canonical order TL, TR, BR, BL,
    # worked out from camera_info (vs_control.feature_servo.centred_square); control.desired_features
    # [u, v, ...] in pixels would replace it.
    # Target: four discs at the corners of a square (not given by the seed; the simulated board, with the
    # discs' size, is config/marco_sim.yaml's).
    target.side: 0.2                 # m, distance between neighbouring disc centres
    # Blob pipeline of seed section 6; what is not set here keeps vs_perception.blobs.BlobParams' defaults.
    blobs.threshold: 100             # the seed's binarisation threshold
    blobs.polarity: dark             # dark discs on a light sheet (the seed does not say)

# the composite law's own (the ibvs node of law:=two_stage keeps the seed's law: control.axis_gains all ones)
/**/marco_kinematics:
  ros__parameters:
    # lambda's factors per camera screw axis (vx, vy, vz, wx, wy, wz), faded to ones (the seed's law) as the largest
    # feature error falls below control.axis_gains_fade px. [6, 1, 1, 1, 1, 1] takes out the sideways offset 6x
    # faster than the depth while the camera still has a way to come, so that it comes in along its axis and the
    # base, trailing it, faces the target at the goal; near the goal the plain law, which does not amplify image
    # noise along base yaw against pan (tests/test_marco_redundancy.py). All ones: the plain law everywhere.
    control.axis_gains: [6.0, 1.0, 1.0, 1.0, 1.0, 1.0]
    control.axis_gains_fade: 60.0    # px; 0: the factors never fade
