# I.Ca.Ro. (seed 002): the 3-CPU translating parallel robot, its eye-in-hand camera and target, and the
# two visual PD laws with gravity compensation. Conventions: vs_control/icaro.py.
/**:
  ros__parameters:
    # q_dot = J v_e, a constant rotation. The three orthogonal slideways meet at the top of the robot
    # and make equal angles (54.7 deg) with the vertical z_e, which points down.
    robot.J: [0.816496581, 0.0, 0.577350269, -0.40824829, 0.707106781, 0.577350269,
              -0.40824829, -0.707106781, 0.577350269]
    robot.q_min: [0.0, 0.0, 0.0]           # carriage strokes, m
    robot.q_max: [0.6, 0.6, 0.6]
    robot.platform_mass: 12.0              # platform, camera, gripper and a share of the heavy legs, kg
    robot.carriage_masses: [6.0, 6.0, 6.0] # each carriage with its leg's share, kg
    robot.friction: [40.0, 40.0, 40.0]     # viscous, N s/m
    robot.force_max: [600.0, 600.0, 600.0] # per linear module, N
    # the carriage forces that hold the robot at rest, as identified (config/icaro_calibration.yaml sets
    # them); NaN: the model's, from the masses above
    robot.gravity_load: [.nan, .nan, .nan]
    # Basler 1024x768 ROI behind a 16 mm lens (4.65 um pixels: 3441 px), 30 fps
    camera.width: 1024
    camera.height: 768
    camera.fx: 3441.0
    camera.fy: 3441.0
    camera.cx: 511.5
    camera.cy: 383.5
    camera.rate: 30.0
    # R_e^c as designed (z_c along z_e); the calibration (config/icaro_calibration.yaml, made by
    # `vs calibrate icaro`: the axis moves of eq. 1) replaces it with the mounting's
    camera.R_e_c: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    # four white circles of 5 mm on the vertices of a 30 mm square; the target frame's origin on one
    target.side: 0.03
    target.circle_diameter: 0.005
    control.rate: 1000.0                   # the dSPACE loop, Hz
    control.law: pbvs                      # pbvs | ibvs
    control.t_d: [0.0, 0.0, 0.25]          # target centre in F_c at the grasp, m
    control.pbvs.kp: [400.0, 400.0, 400.0] # N/m
    control.pbvs.kd: [120.0, 120.0, 120.0] # N s/m
    control.ibvs.mapping: pinv             # pinv: L^+ (eq. 7, the text) | transpose: L^T (eq. 8 as printed)
    control.ibvs.kp: 400.0                 # per image coordinate; with pinv, N/m in F_c near the goal
    control.ibvs.kd: 120.0
    control.fir.taps: 7                    # FIR low-pass on t_B (or on s), at the camera rate
    control.fir.cutoff: 6.0                # Hz
    control.gravity_compensation: true
    control.hold_damping: 200.0            # N s/m per carriage while the target is not in view
    # the torque loop's move mode (lift and place, not visual): PD to a platform goal with gravity
    # compensation, its reference on a straight line at move.speed. Stiffer than the visual PD (a 0.1 kg
    # part sags the platform 0.3 mm) and near critical damping for the 18 kg per axis (2 sqrt(kp m) = 465)
    move.kp: [3000.0, 3000.0, 3000.0]      # N/m, F_e axes
    move.kd: [465.0, 465.0, 465.0]         # N s/m
    move.speed: 0.1                        # m/s
    # the gripper: where its fingers hold the part's top centre, F_e (m); the mounting's, measured on the
    # robot (in simulation: where the mounted camera sees the target centre at control.t_d)
    gripper.grasp_point_e: [0.0687, 0.0065, 0.3298]
    # the pick and place (vs_control.icaro_task): close once ||t_B - t_d|| stayed under grasp_error for
    # dwell; lift; carry at the lift height; lower to release_height above the place; open; retreat
    task.grasp_error: 0.0005               # m; both laws are under it 2.4-2.7 s from the start
    task.dwell: 0.3                        # s
    task.close_time: 0.3                   # s the valve takes (7 bar, double-acting)
    task.open_time: 0.3
    task.lift: 0.08                        # m
    task.place: [0.08, 0.05, 0.86]         # the part's top centre at the place spot, fixed frame (F_e axes), m
    task.release_height: 0.002             # m above the spot where the gripper opens
    task.arrive: 0.001                     # m: a move is done this close to its goal ...
    task.settle_speed: 0.005               # ... below this speed, m/s
    task.max_age: 0.2                      # s: an older estimate or joint state is none
    task.servo_timeout: 15.0               # s
    task.move_timeout: 10.0                # s
    # the torque loop of the graph (vs_control.icaro_torque_loop): a vision sample older than this (by its
    # stamp) no longer drives the robot, which then holds (zero force, brakes): 3 frames at 30 fps
    vision.max_age: 0.1
# The torque driver (vs_drivers.icaro_driver_node): what a site sets; the rest are the node's defaults.
/**/icaro_driver:
  ros__parameters:
    backend: sim                           # sim | hardware
    joints.effort_max: [600.0, 600.0, 600.0]  # N, saturation per carriage: robot.force_max, the drives' limit
    board.host: 192.168.10.2               # the real-time board (backend hardware)
    board.port: 9870
