"""pybullet stand-in for the hardware: renders the camera, moves the robot, publishes /clock, /tf, ground truth.

Scenes: ``blobs`` (a camera looking at the 4-blob target, optionally rolling about its optical axis),
``marco`` (the Pioneer 2 with its pan/tilt camera in front of the target; it takes device-level
commands on ``sim/cmd_vel`` and ``sim/pan_tilt/cmd`` from the driver's sim backend and reports
``sim/odom`` and ``sim/joint_states`` as the robot's encoders would) and ``nxc100`` (the HP3JC arm
before two webcams, seed 001: publishes ``left/`` and ``right/image_raw`` and ``camera_info`` with
identical stamps, ``sim/joint_states`` every step, ``ground_truth/ball`` and ``ground_truth/tool``
in ``base_link`` every frame; takes point-to-point moves on ``sim/joint_command``, a JointState
of joint targets (position, rad) and joint speeds (velocity, rad/s, > 0)) and ``stereo_ibvs`` (the
arm with the parallel stereo rig on its flange before the 5-point target, seed 003: ``left/`` and
``right/image_raw`` and ``camera_info``, ``sim/joint_states`` every step, the true projections on
``ground_truth/left_features`` and ``ground_truth/right_features`` and the rig's pose on /tf every
frame; takes joint velocities on ``sim/joint_velocity``, a JointState of rates, rad/s) and ``icaro``
(the I.Ca.Ro. platform, seed 002, at a 1 ms physics step under carriage forces and brakes, its
eye-in-hand camera at ``camera.rate``: publishes ``camera/image_raw`` and ``camera_info``, the true
projections on ``ground_truth/features``, the camera's and the platform's true poses on /tf and
``sim/joint_states`` (every frame; every step with ``torque_loop.host`` driver, whose icaro_driver
needs them). The forces come from the torque loop (vs_sim.icaro_cell): with ``torque_loop.host`` sim it
runs here every step on ``features`` (IBVS) or ``target/point`` (PBVS) and hears ``e_stop``, and a
PBVS frame is answered once p4p_pose has answered it (or cvs has lost the pattern, to which p4p_pose
says nothing); with driver it takes ``sim/joint_effort`` and the latched ``sim/brakes`` and
``sim/gripper`` of icaro_driver. With the loop here, the task (vs_control.icaro_task_node) chooses its
mode on the latched ``move/goal`` (PointStamped in ``base_link``, the fixed frame with F_e's axes: a move
to that platform position; a NaN point: visual servoing) and closes the gripper on ``sim/gripper``,
which is refused under the e-stop as icaro_driver refuses it. The part the gripper carries is a body of
the scene; its true top centre goes out every frame on ``ground_truth/part`` (PointStamped, in
``base_link`` too). Its /diagnostics say why the loop holds, how many force commands it
applied per simulated and per wall second, and the platform's distance from the grasp. With the loop
here, /clock goes out once a frame (no node then needs a finer clock), and in lockstep the physics
runs on after a frame for as long as the loop would not yet use its answer (camera.latency), beside
the graph's work on it).

Every camera frame (a stereo pair: once) is announced on ``sim/frame_time``, a TimeReference stamped
with the frame's simulated time whose ``time_ref`` is the system clock's time as the image goes out:
a command stamped with that frame can then be timed from the camera, the image transport included.

TF (REP 105): the true poses of what moves go on /tf every frame under names of their own,
``ground_truth/<frame>`` (vs_common.tf.GROUND_TRUTH_PREFIX): the robot's own frames come from its
driver's odometry and vs_drivers.robot_state, and a second parent would break their tree. What is fixed
goes on /tf_static: an arm's ``world`` -> ``base_link``, the NXC-100's cameras, and in the MARCO scene
``world`` -> ``odom`` as the identity, because the simulated odometry (``sim/odom``) is the true pose in
world coordinates (no wheel slip is modelled). So one tree, rooted at ``world``, holds the robot as its
driver sees it (world -> odom -> base_link -> ... -> camera_optical_frame) and the truth beside it
(world -> ground_truth/base_link, world -> ground_truth/camera_optical_frame). The blobs scene's camera,
which is no robot's, is ``world`` -> ``camera.frame_id`` itself.

Runs reproducibly: a seed for the image noise, a fixed physics step, and a lockstep mode in which
simulated time stops after each camera frame until the graph has answered it: a message stamped
with that frame's time on every topic of ``lockstep.topics`` ("topic:pkg/msg/Type" entries), so a
result does not depend on how fast the machine is. A frame unanswered for ``lockstep.timeout`` wall
seconds ends lockstep: time then runs free at ``real_time_factor`` (1 if that is 0, "as fast as the
graph answers"), as a real robot's would, so that a driver's watchdog on simulated time stops the
robot as soon as it would on hardware, until every lockstep topic answers one frame again
(:class:`vs_sim.lockstep.LockstepGate`; the state is on /diagnostics). The first frame is waited for
``lockstep.startup_timeout`` instead: the graph is still coming up. While it waits, it publishes
/clock again, unchanged, every ``HEARTBEAT_S`` of wall time: a simulator that waits is alive, and
the drivers hold a robot whose simulator falls silent (vs_drivers.guarded_driver).
"""
from __future__ import annotations

import math
import time

import cv2
import numpy as np

from vs_common.camera_model import PinholeCamera, camera_info_msg
from vs_common.diagnostics import DIAGNOSTICS_TOPIC, OK, WARN, diagnostic_array
from vs_common.image import numpy_to_image
from vs_runtime.interfaces import (
    Bool, CameraInfo, Clock, DiagnosticArray, Header, Image, JointState, Odometry, Point, Point32, PointStamped,
    Polygon, PolygonStamped, TimeReference, TwistStamped, get_message)
from vs_common.params_util import declare_params
from vs_common.tf import GROUND_TRUTH_PREFIX, StaticTransformBroadcaster, TransformBroadcaster
from vs_runtime.ros import Node, QoSProfile, Time, qos_profile_latched, run_node
from vs_common.transforms import invert, quaternion, transform_points, transform_stamped_msg
from vs_control.marco_kinematics import MarcoKinematics, MarcoParams
from vs_control.icaro import JOINT_NAMES as ICARO_JOINTS
from vs_control.icaro_torque_loop import MOVE_FRAME, TorqueLoop, move_goal
from vs_control.robot_description import RIG_FRAME, rig_camera_frame
from vs_drivers.guarded_driver import subscribe_e_stop
from vs_sim import nxc100_scene as nxc
from vs_sim.camera_noise import SensorNoise
from vs_sim.hp3jc_model import JOINT_NAMES
from vs_sim.icaro_cell import HOSTS, IcaroCell
from vs_sim.icaro_loop import IcaroScenario, scenario_parameters
from vs_sim.lockstep import FREE_RUNNING, LockstepGate
from vs_sim.pioneer import PioneerSim, PioneerSimParams
from vs_sim.scenes import BlobTarget, BlobTargetParams, StaticCamera, StaticCameraParams
from vs_sim.stereo_arm_scene import StereoArmParams, StereoArmScene
from vs_sim.world import SimWorld

HEARTBEAT_S = 0.1  # wall s between two /clock messages while time stands still in lockstep
ODOM_FRAME = "odom"  # of sim/odom: the world itself (see the module)
ARM_BASE_FRAME = "base_link"  # of both arm scenes

COMMON = {
    "scene": "blobs", "time_step": 0.01, "real_time_factor": 1.0, "renderer": "auto", "seed": 0,
    "world_frame": "world",
    "camera.width": 640, "camera.height": 480, "camera.fx": 579.41, "camera.fy": 579.41,
    "camera.cx": 319.5, "camera.cy": 239.5,
    "camera.frame_id": "camera_optical_frame", "camera.noise_std": 0.0,
    "lockstep.topics": [""], "lockstep.timeout": 2.0, "lockstep.startup_timeout": 30.0,
}
# the MARCO 4-disc target, in the two scenes that look at it
TARGET = {"camera.period": 0.04, "target.center": [1.0, 0.0, 0.5], "target.board_size": 0.4, "target.spacing": 0.2,
          "target.disc_radius": 0.025}
BLOBS = {**TARGET, "camera.position": [0.0, 0.05, 0.55], "camera.look_at": [1.0, 0.0, 0.5],
         "camera.roll_amplitude_deg": 0.0, "camera.roll_period": 8.0}
MARCO = {**TARGET, "robot.x": 0.0, "robot.y": 0.0, "robot.theta": 0.0, "robot.pan": 0.0, "robot.tilt": 0.0,
         "robot.linear_accel": 0.3, "robot.angular_accel": 1.75, "robot.device_watchdog": 2.0,
         "robot.base_frame": "base_link"}
# camera.period: 0.1 s by default (the thesis's block matching made about 7 maps/s)
NXC100 = {"camera.period": 0.1, **nxc.Nxc100Params.parameter_defaults()}
# camera.period: the seed's video rate (30 Hz; with time_step 1/300 s a whole number of steps)
STEREO_IBVS = {"camera.period": 1.0 / 30.0, **StereoArmParams.parameter_defaults()}
# config/icaro.yaml and config/icaro_sim.yaml are the scene's defaults (the loop outside the graph reads
# them too), the frames at camera.rate (1/30 s is no whole number of 1 ms steps: each frame on the step
# nearest its time). The camera is monochrome (mono8), as an industrial one on the seed's NI CVS is: a third
# of rgb8's bytes to build, send and read, a frame's largest cost after rendering
ICARO = {**{k: v for k, v in scenario_parameters().items() if k not in ("use_sim_time", "scene")},
         "time_step": 0.001, "robot.base_position": [0.0, 0.0, 1.3], "torque_loop.host": "sim",
         "camera.encoding": "mono8"}
SCENES = {"blobs": BLOBS, "marco": MARCO, "nxc100": NXC100, "stereo_ibvs": STEREO_IBVS, "icaro": ICARO}
FEATURES_ANSWER = "features:geometry_msgs/msg/PolygonStamped"
POINT_ANSWER = "target/point:geometry_msgs/msg/PointStamped"


class SimNode(Node):
    def __init__(self) -> None:
        super().__init__("sim")
        if self.get_parameter("use_sim_time").value:
            raise ValueError("the simulator is the clock (/clock): it cannot run on simulated time; "
                             "give it use_sim_time:=false (a /** parameter file section set it true)")
        scene = self.declare_parameter("scene", COMMON["scene"]).value
        if scene not in SCENES:
            raise ValueError(f"unknown scene {scene!r}: expected one of {sorted(SCENES)}")
        # a scene's defaults replace the common ones (the I.Ca.Ro. camera, its step)
        p = {"scene": scene, **declare_params(self, {k: v for k, v in {**COMMON, **SCENES[scene]}.items()
                                                      if k != "scene"})}
        self.p = p
        # the NXC-100 cell lays its own (textured) floor
        self.world = SimWorld(p["time_step"], p["renderer"], ground=scene != "nxc100")
        self.camera = PinholeCamera(p["camera.width"], p["camera.height"], p["camera.fx"], p["camera.fy"],
                                    p["camera.cx"], p["camera.cy"])
        self.noise = SensorNoise(p["camera.noise_std"], p["seed"])
        self.target = self.rig = self.robot = self.cell = self.arm = self.icaro = None
        self.scene_answers: list[str] = []  # lockstep entries the scene's own controller adds
        # lockstep entries whose answers the scene's own subscriptions take: the frame counts as answered
        # once the controller here has the sample, not when another reader of the topic has it
        self.scene_subs: dict = {}
        # steps a frame's answer may take before the controller here needs it (its vision delay): the
        # physics runs on meanwhile, beside the graph's work on the frame
        self.answer_lead = 0
        self.answer_deadline = 0
        if scene in ("blobs", "marco"):
            self.target = BlobTarget(self.world, BlobTargetParams(
                tuple(p["target.center"]), p["target.board_size"], p["target.spacing"], p["target.disc_radius"]))
        if scene == "nxc100":
            self._init_nxc100(p)
        elif scene == "stereo_ibvs":
            self._init_stereo_ibvs(p)
        elif scene == "icaro":
            self._init_icaro(p)
        elif scene == "blobs":
            self.rig = StaticCamera(StaticCameraParams(
                tuple(p["camera.position"]), tuple(p["camera.look_at"]), p["camera.roll_amplitude_deg"],
                p["camera.roll_period"]))
        elif scene == "marco":
            kin = MarcoKinematics(MarcoParams.from_parameters(declare_params(self, MarcoParams.parameter_defaults())))
            self.robot = PioneerSim(self.world, kin, PioneerSimParams(
                p["robot.x"], p["robot.y"], p["robot.theta"], p["robot.pan"], p["robot.tilt"],
                p["robot.linear_accel"], p["robot.angular_accel"], p["robot.device_watchdog"]))
            self.create_subscription(TwistStamped, "sim/cmd_vel", self._on_base_cmd, 10)
            self.create_subscription(JointState, "sim/pan_tilt/cmd", self._on_head_cmd, 10)
            self.odom_pub = self.create_publisher(Odometry, "sim/odom", 10)
            self.joints_pub = self.create_publisher(JointState, "sim/joint_states", 10)
        self.frame_period = p["camera.period"] if "camera.period" in p else 1.0 / p["camera.rate"]
        self.frame_steps = self.frame_period / p["time_step"]  # each frame on the step nearest its time
        if not self.frame_steps >= 1 - 1e-9:
            raise ValueError(f"the camera period {self.frame_period} s is shorter than time_step {p['time_step']}")
        self.steps_per_frame = math.ceil(self.frame_steps - 1e-9)
        self.frame_slots = 1  # frames scheduled so far
        self.next_frame_step = round(self.frame_steps)
        # /clock every physics step; with the I.Ca.Ro. torque loop here, every frame: no node then runs on a
        # finer clock than the camera's, and 1000 clock messages per simulated second cost each of them
        self.clock_every_step = self.icaro is None or self.icaro.loop is None
        self.step_count = 0
        self.frames = 0
        self.graph_present = False  # lockstep: set once every camera topic has a reader

        # a failing camera, on demand: while true, frames are a uniform grey (tests of a lost pattern)
        self.blackout = False
        self.create_subscription(Bool, "sim/camera_blackout", lambda m: setattr(self, "blackout", bool(m.data)), 10)
        self.clock_pub = self.create_publisher(Clock, "/clock", 10)
        # each frame's wall time (time_ref, the system clock) as it goes out, stamped with its simulated
        # time: what a latency from the camera to a command, transport included, is measured from
        self.frame_time_pub = self.create_publisher(TimeReference, "sim/frame_time", 10)
        if self.cell is None and self.arm is None:
            self.image_pub = self.create_publisher(Image, "camera/image_raw", QoSProfile(depth=5))
            self.info_pub = self.create_publisher(CameraInfo, "camera/camera_info", QoSProfile(depth=5))
            self.truth_pub = self.create_publisher(PolygonStamped, "ground_truth/features", 10)
        self.tf = TransformBroadcaster(self)
        self.tf_static = StaticTransformBroadcaster(self)  # kept: its latched sample lives with its writer
        self.tf_static.send(self._fixed_transforms())
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        self.lockstep = [entry for entry in p["lockstep.topics"] if entry]
        if self.lockstep:  # a frame is answered once the controller here has its inputs
            self.lockstep = list(dict.fromkeys(self.lockstep + self.scene_answers))
        self.gate = LockstepGate(self.lockstep, p["lockstep.timeout"],
                                 startup_timeout=p["lockstep.startup_timeout"]) if self.lockstep else None
        self.answer_subs: list = []
        for entry in self.lockstep:
            if entry in self.scene_subs:
                self.answer_subs.append(self.scene_subs[entry])
                continue
            topic, _, type_name = entry.partition(":")
            if not type_name:
                raise ValueError(f"lockstep.topics entry {entry!r}: expected 'topic:pkg/msg/Type'")
            msg_type = get_message(type_name)
            if not hasattr(msg_type(), "header"):
                raise ValueError(f"lockstep.topics entry {entry!r}: {type_name} has no header, so no stamp "
                                 "to say which frame it answers")
            self.answer_subs.append(
                self.create_subscription(msg_type, topic, lambda msg, t=entry: self._on_answer(t, msg), 10))
        rtf = p["real_time_factor"]
        self.budget = 0.0
        self.last_wall = self.last_clock_wall = time.monotonic()
        self.create_timer(p["time_step"] / rtf if rtf > 0 else 1e-3, self._tick)
        self.create_timer(1.0, self._report)
        # the achieved real-time factor: since simulated time first ran, and over the last report period,
        # with the wall time spent making frames (render and publish), to show where the time goes
        self.run_start_wall: float | None = None
        self.window = (time.monotonic(), 0.0, 0.0, 0)  # wall, sim time, frame work (s), frames at its start
        self.frame_work = 0.0
        self.get_logger().info(
            f"scene {scene}, renderer {self.world.renderer}, camera {self.camera.width}x{self.camera.height} "
            f"every {self.frame_period:.4g} s, lockstep on {self.lockstep or 'nothing'}")

    def _fixed_transforms(self) -> list:
        world, stamp = self.p["world_frame"], self._sim_time().to_msg()
        if self.robot is not None:
            return [transform_stamped_msg(np.eye(4), world, ODOM_FRAME, stamp)]
        if self.cell is not None:
            return [transform_stamped_msg(self.cell.T_world_base, world, nxc.BASE_FRAME, stamp),
                    transform_stamped_msg(self.cell.rig.T_world_left, world, nxc.LEFT_FRAME, stamp),
                    transform_stamped_msg(self.cell.rig.T_world_right, world, nxc.RIGHT_FRAME, stamp)]
        if self.arm is not None:
            return [transform_stamped_msg(self.arm.T_world_base, world, ARM_BASE_FRAME, stamp)]
        return []

    def _init_nxc100(self, p: dict) -> None:
        params = nxc.Nxc100Params.from_parameters(p)
        self.cell = nxc.Nxc100Scene(self.world, self.camera, params, seed=p["seed"])
        self.commands = self.refused = 0
        self.create_subscription(JointState, "sim/joint_command", self._on_joint_command, 10)
        self.joints_pub = self.create_publisher(JointState, "sim/joint_states", 10)
        self._make_stereo_publishers()
        self.ball_pub = self.create_publisher(PointStamped, "ground_truth/ball", 10)
        self.tool_pub = self.create_publisher(PointStamped, "ground_truth/tool", 10)
        self.get_logger().info(
            f"nxc100: ball {params.ball_mode}, stereo baseline {params.stereo_baseline} m "
            f"at {list(params.stereo_center)}"
            f"{', chessboard on' if params.calibration_board else ''}")

    def _make_stereo_publishers(self) -> None:
        self.stereo_pubs = {}
        for side in ("left", "right"):
            self.stereo_pubs[side] = (self.create_publisher(Image, f"{side}/image_raw", QoSProfile(depth=5)),
                                      self.create_publisher(CameraInfo, f"{side}/camera_info", QoSProfile(depth=5)))

    def _init_stereo_ibvs(self, p: dict) -> None:
        self.arm = StereoArmScene(self.world, StereoArmParams.from_parameters(p))
        self.camera = self.arm.rig.camera
        self.commands = self.refused = 0
        self.create_subscription(JointState, "sim/joint_velocity", self._on_joint_velocity, 10)
        self.joints_pub = self.create_publisher(JointState, "sim/joint_states", 10)
        self.truth_pubs = {side: self.create_publisher(PolygonStamped, f"ground_truth/{side}_features", 10)
                           for side in ("left", "right")}
        self._make_stereo_publishers()
        q0 = np.degrees(self.arm.q_start).round(1).tolist()
        self.get_logger().info(f"stereo_ibvs: arm at {q0} deg, target {self.arm.points_world.mean(axis=0).round(3)}")

    def _init_icaro(self, p: dict) -> None:
        host = p["torque_loop.host"]
        if host not in HOSTS:
            raise ValueError(f"torque_loop.host must be one of {HOSTS}, got {host!r}")
        scenario = IcaroScenario.from_params(p)
        self.camera = scenario.camera
        # the vision unit's processing and serial link take camera.latency: in lockstep, simulated time
        # stands still while the graph works, so the loop here adds it
        loop = TorqueLoop.from_params({**p, "vision.delay": p["camera.latency"]}) if host == "sim" else None
        self.icaro = IcaroCell(self.world, scenario, p["robot.base_position"], loop)
        self.target = self.icaro.target
        self.commands = self.refused = 0
        self.e_stop_on = False
        self.joints_pub = self.create_publisher(JointState, "sim/joint_states", 10)
        self.part_pub = self.create_publisher(PointStamped, "ground_truth/part", 10)
        self.create_subscription(Bool, "sim/gripper", self._on_gripper, qos_profile_latched)
        self.torque_window = (time.monotonic(), 0.0, 0)  # wall, sim time, commands at the report period's start
        if loop is None:
            self.create_subscription(JointState, "sim/joint_effort", self._on_joint_effort, 10)
            self.create_subscription(Bool, "sim/brakes", self._on_brakes, qos_profile_latched)
        else:
            self.create_subscription(PointStamped, "move/goal", self._on_move_goal, qos_profile_latched)
            self.scene_subs[FEATURES_ANSWER] = self.create_subscription(
                PolygonStamped, "features", self._on_icaro_features, 10)
            if loop.law == "pbvs":
                self.scene_subs[POINT_ANSWER] = self.create_subscription(
                    PointStamped, "target/point", self._on_icaro_point, 10)
                self.scene_answers.append(POINT_ANSWER)
            self.answer_lead = math.ceil(loop.delay / p["time_step"] - 1e-9)
            self.e_stop_watch = subscribe_e_stop(self, self._on_e_stop)
        self.get_logger().info(f"icaro: torque loop in the {host}"
                               + (f", {loop.law}, vision delay {loop.delay} s" if loop else "")
                               + f", platform at q = {scenario.q0.tolist()}")

    def _on_e_stop(self, msg: Bool) -> None:
        self.e_stop_on = bool(msg.data)
        self._hold_for_e_stop()

    def _hold_for_e_stop(self) -> None:
        """The loop here holds under the e-stop, and until its state is known, as a driver does."""
        known = self.e_stop_watch.known()
        self.icaro.loop.set_e_stop(self.e_stop_on or not known, "e-stop" if known else "e-stop state not known yet")

    def _on_gripper(self, msg: Bool) -> None:
        closed = bool(msg.data)
        loop = self.icaro.loop
        if loop is not None and loop.e_stopped and closed != self.icaro.gripper_closed:
            # as icaro_driver: the gripper keeps its state under the e-stop (it must not drop a part)
            self.refused += 1
            self.get_logger().error(f"sim/gripper refused under the e-stop ({loop.hold_reason(0.0)})",
                                    throttle_duration_sec=1.0)
            return
        held = self.icaro.set_gripper(closed)
        self.get_logger().info(f"gripper {'closed' if closed else 'open'}"
                               + (f", {'holding' if held else 'on nothing'}" if closed else ""))

    def _on_move_goal(self, msg: PointStamped) -> None:
        goal = [msg.point.x, msg.point.y, msg.point.z]
        try:
            self.icaro.loop.set_move(move_goal(msg.header.frame_id, goal))
        except ValueError as exc:
            self.refused += 1
            self.get_logger().error(f"move/goal refused, mode kept ({self.icaro.loop.mode}): {exc}")
            return
        self.get_logger().info(f"torque loop: {self.icaro.loop.mode}"
                               + (f" to {np.round(goal, 4).tolist()}" if self.icaro.loop.mode == "move" else ""))

    def _on_icaro_features(self, msg: PolygonStamped) -> None:
        loop, stamp = self.icaro.loop, msg.header.stamp
        self.e_stop_watch.start.commanded()  # the graph is discovered: the e-stop's wait may run out
        points = [(pt.x, pt.y) for pt in msg.polygon.points]
        if len(points) != 4:
            loop.vision(_seconds(stamp), None)
            if self.gate is not None and POINT_ANSWER in self.lockstep:
                # p4p_pose says nothing to a lost pattern: the frame is answered all the same
                self.gate.answer(POINT_ANSWER, stamp.sec * 1_000_000_000 + stamp.nanosec)
        elif loop.law == "ibvs":
            self._take_vision(stamp, points)
        self._answered(FEATURES_ANSWER, msg)

    def _on_icaro_point(self, msg: PointStamped) -> None:
        self._take_vision(msg.header.stamp, [msg.point.x, msg.point.y, msg.point.z])
        self._answered(POINT_ANSWER, msg)

    def _answered(self, entry: str, msg) -> None:
        if self.gate is not None and entry in self.lockstep:
            self._on_answer(entry, msg)

    def _take_vision(self, stamp, value) -> None:
        try:
            self.icaro.loop.vision(_seconds(stamp), value)
        except ValueError as exc:
            self.refused += 1
            self.icaro.loop.vision(_seconds(stamp), None)  # no view of the target it can trust: hold
            self.get_logger().error(f"vision sample refused: {exc}", throttle_duration_sec=1.0)
            return
        self.commands += 1

    def _on_joint_effort(self, msg: JointState) -> None:
        try:
            by_name = dict(zip(msg.name, msg.effort))
            if sorted(msg.name) != sorted(ICARO_JOINTS) or len(msg.effort) != len(msg.name):
                raise ValueError(f"needs one effort for each of {list(ICARO_JOINTS)}, got {list(msg.name)} with "
                                 f"{len(msg.effort)} efforts")
            limit = self.icaro.scenario.robot.force_max
            effort = [float(by_name[n]) for n in ICARO_JOINTS]
            if not all(math.isfinite(v) for v in effort) or np.any(np.abs(effort) > limit * (1 + 1e-6)):
                raise ValueError(f"{effort} is not within the drives' {limit.tolist()} N")
            self.icaro.command(effort=effort)
        except ValueError as exc:
            self.refused += 1
            self.get_logger().error(f"sim/joint_effort refused: {exc}", throttle_duration_sec=1.0)
            return
        self.commands += 1

    def _on_brakes(self, msg: Bool) -> None:
        self.icaro.command(brakes=bool(msg.data))

    def _on_joint_velocity(self, msg: JointState) -> None:
        try:
            self.arm.command(list(msg.name), list(msg.velocity), self.world.time)
        except ValueError as exc:
            self.refused += 1
            self.get_logger().error(f"sim/joint_velocity refused: {exc}", throttle_duration_sec=1.0)
            return
        self.commands += 1

    def _sim_time(self) -> Time:
        return Time(nanoseconds=int(round(self.step_count * self.p["time_step"] * 1e9)))

    def _on_answer(self, entry: str, msg) -> None:
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if self.gate.answer(entry, stamp):
            # the simulated time of the switch: the frames after it are the ones waited for
            self.get_logger().info(
                f"lockstep: every lockstep topic answered the frame at {stamp / 1e9:.3f} s: back in lockstep "
                f"at {self._sim_time().nanoseconds / 1e9:.3f} s, after "
                f"{time.monotonic() - self.gate.free_since:.1f} s of free running")

    def _on_base_cmd(self, msg: TwistStamped) -> None:
        v, w = float(msg.twist.linear.x), float(msg.twist.angular.z)
        if self._device_refuses("sim/cmd_vel", [v, w], self.robot.kin.params.velocity_limits[:2]):
            return
        self.robot.command_base(v, w, self.world.time)

    def _device_refuses(self, topic: str, values: list[float], rated: np.ndarray) -> bool:
        """Whether a device refuses these speeds, as the arm's drives do (stereo_arm_scene): not finite, or
        beyond what it is rated for (the driver clamps into that). A NaN taken would end the simulation, and
        1e308 clamped would drive at full speed. The device keeps its last command (its watchdog stops it)."""
        if all(math.isfinite(v) and abs(v) <= r * (1 + 1e-6) for v, r in zip(values, rated)):
            return False
        self.get_logger().error(f"{topic} refused: {values} is not within the rated {list(rated)}",
                                throttle_duration_sec=1.0)
        return True

    def _on_joint_command(self, msg: JointState) -> None:
        names = list(msg.name)
        try:
            if sorted(names) != sorted(JOINT_NAMES):
                raise ValueError(f"names must be {list(JOINT_NAMES)} (any order), got {names}")
            if len(msg.position) != len(names) or len(msg.velocity) != len(names):
                raise ValueError(f"needs a position and a velocity per joint, got {len(msg.position)} positions "
                                 f"and {len(msg.velocity)} velocities for {len(names)} names")
            order = [names.index(n) for n in JOINT_NAMES]
            duration = self.cell.command([msg.position[i] for i in order], [msg.velocity[i] for i in order])
        except ValueError as exc:
            self.refused += 1
            self.get_logger().error(f"sim/joint_command refused: {exc}", throttle_duration_sec=1.0)
            return
        self.commands += 1
        self.get_logger().debug(f"joint move of {duration:.3f} s")

    def _on_head_cmd(self, msg: JointState) -> None:
        names = list(msg.name)
        if sorted(names) != ["pan", "tilt"] or len(msg.velocity) != 2:
            self.get_logger().error(f"sim/pan_tilt/cmd needs one velocity for each of pan and tilt, got {names} "
                                    f"with {len(msg.velocity)} velocities", throttle_duration_sec=2.0)
            return
        rates = dict(zip(names, (float(v) for v in msg.velocity)))
        values = [rates["pan"], rates["tilt"]]
        if not self._device_refuses("sim/pan_tilt/cmd", values, self.robot.kin.params.velocity_limits[2:]):
            self.robot.command_head(*values, self.world.time)

    def _camera_publishers(self) -> list:
        mono = [self.image_pub] if hasattr(self, "image_pub") else []
        return mono + [image_pub for image_pub, _ in getattr(self, "stereo_pubs", {}).values()]

    def _graph_present(self) -> bool:
        """In lockstep, time starts once every camera topic has a reader and every lockstep topic a
        writer: a frame published before the graph's discovery matched (seconds, with Fast DDS on a
        loaded machine) would reach nobody, or its answer would, and the wait for it would end only at
        the lockstep time-out, in free running."""
        if not self.graph_present:
            self.graph_present = (all(pub.get_subscription_count() > 0 for pub in self._camera_publishers())
                                  and all(sub.get_publisher_count() > 0 for sub in self.answer_subs))
            if self.graph_present:
                self.get_logger().info("lockstep: every camera topic has a reader and every lockstep topic a "
                                       "writer: simulated time runs")
        return self.graph_present

    def _tick(self) -> None:
        now = time.monotonic()
        elapsed, self.last_wall = now - self.last_wall, now
        gate = self.gate
        if gate is not None:
            if not self._graph_present():
                return
            was = gate.state
            if self.step_count >= self.answer_deadline and gate.blocked(now):
                # simulated time stands still while the graph works on the last frame; the clock says so
                if now - self.last_clock_wall >= HEARTBEAT_S:
                    self.clock_pub.publish(Clock(clock=self._sim_time().to_msg()))
                    self.last_clock_wall = now
                return
            if gate.state != was:
                self.get_logger().warning(
                    f"lockstep: no answer on {gate.silent} for {gate.limit()} s: going on, free running at "
                    f"real-time factor {self._rate():g} until every lockstep topic answers a frame")
        dt = self.p["time_step"]
        rate = self._rate()
        # real-time pacing by a budget of simulated time, so slow frames are caught up, not lost
        self.budget = self.budget + elapsed * rate if rate > 0 else dt * self.steps_per_frame
        self.budget = min(self.budget, dt * self.steps_per_frame)
        if self.run_start_wall is None and self.budget >= dt * (1 - 1e-9):
            self.run_start_wall = now
        while self.budget >= dt * (1 - 1e-9):
            if gate is not None and self.step_count >= self.answer_deadline and gate.blocked(time.monotonic()):
                break
            self.budget -= dt
            if self.robot is not None:
                self.robot.step(dt, self.world.time)
            if self.icaro is not None:
                self.icaro.step(self.step_count * dt)
            self.world.step()
            self.step_count += 1
            if self.cell is not None:
                self.cell.update(self.world.time)
            if self.arm is not None:
                self.arm.step(dt, self.world.time)
            stamp = self._sim_time().to_msg()
            frame_due = self.step_count == self.next_frame_step
            if frame_due or self.clock_every_step:
                self.clock_pub.publish(Clock(clock=stamp))
                self.last_clock_wall = now
            if self.robot is not None:
                self._publish_robot(stamp)
            if self.cell is not None or self.arm is not None:
                self._publish_arm(stamp)
            if self.icaro is not None and (frame_due or self.icaro.loop is None):
                self._publish_icaro_joints(stamp)
            if frame_due:
                self.frame_slots += 1
                self.next_frame_step = round(self.frame_slots * self.frame_steps)
                started = time.perf_counter()
                self._publish_frame(stamp)
                self.frame_work += time.perf_counter() - started
                # the gate follows one frame: the next goes out only once this one is answered
                self.answer_deadline = min(self.step_count + self.answer_lead, self.next_frame_step - 1)

    def _rate(self) -> float:
        """Simulated seconds per wall second (0: as fast as lockstep allows), as the gate's state sets it."""
        rtf = self.p["real_time_factor"]
        return rtf if self.gate is None else self.gate.rate(rtf)

    def _publish_robot(self, stamp) -> None:
        r = self.robot
        x, y, th, pan, tilt = r.state
        odom = Odometry(child_frame_id=self.p["robot.base_frame"])
        odom.header.stamp, odom.header.frame_id = stamp, ODOM_FRAME
        odom.pose.pose.position.x, odom.pose.pose.position.y = float(x), float(y)
        q = quaternion(r.base_pose())
        o = odom.pose.pose.orientation
        o.x, o.y, o.z, o.w = (float(v) for v in q)
        odom.twist.twist.linear.x, odom.twist.twist.angular.z = r.v, r.w
        self.odom_pub.publish(odom)
        joints = JointState(name=["pan", "tilt"], position=[float(pan), float(tilt)],
                            velocity=[r.pan_rate, r.tilt_rate], effort=[])
        joints.header.stamp, joints.header.frame_id = stamp, self.p["robot.base_frame"]  # the robot's joints
        self.joints_pub.publish(joints)

    def _publish_arm(self, stamp) -> None:
        q, qd = (self.cell or self.arm).joint_state()
        names = self.arm.joint_names if self.arm is not None else JOINT_NAMES  # the stereo scene's arm is chosen
        joints = JointState(name=list(names), position=[float(v) for v in q], velocity=[float(v) for v in qd],
                            effort=[])
        joints.header.stamp, joints.header.frame_id = stamp, ARM_BASE_FRAME  # the arm's joints
        self.joints_pub.publish(joints)

    def _camera_pose(self) -> np.ndarray:
        if self.icaro is not None:
            return self.icaro.camera_pose_world()
        return self.robot.camera_pose() if self.robot is not None else self.rig.pose(self.world.time)

    def _publish_icaro_joints(self, stamp) -> None:
        body = self.icaro.body
        q, qd = body.joint_state()
        joints = JointState(name=list(ICARO_JOINTS), position=[float(v) for v in q], velocity=[float(v) for v in qd],
                            effort=[float(v) for v in body.applied])
        joints.header.stamp, joints.header.frame_id = stamp, "base_link"  # the robot's joints
        self.joints_pub.publish(joints)

    def _camera_image(self, rgb: np.ndarray) -> np.ndarray:
        """A rendered frame as the camera delivers it: grey in a blackout, with sensor noise if asked for."""
        if self.blackout:
            rgb = np.full_like(rgb, 128)
        return self.noise.apply(rgb)

    def _await_answers(self, stamp) -> None:
        """Lockstep: simulated time stops until every lockstep topic has answered the frame of ``stamp``
        (free running: the gate watches for the answers). Called before the frame goes out, so that no
        answer can arrive before the gate expects it."""
        if self.gate is not None:
            self.gate.frame(stamp.sec * 1_000_000_000 + stamp.nanosec, time.monotonic())

    def _publish_frame(self, stamp) -> None:
        if self.cell is not None:
            self._publish_stereo_frame(stamp)
            return
        if self.arm is not None:
            self._publish_stereo_ibvs_frame(stamp)
            return
        T_world_cam = self._camera_pose()
        if self.icaro is not None and self.icaro.loop is not None:
            self._hold_for_e_stop()
        rgb = self._camera_image(self.icaro.render() if self.icaro is not None
                                 else self.world.render(self.camera, T_world_cam))
        encoding = self.p.get("camera.encoding", "rgb8")
        if encoding == "mono8":
            rgb = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        header = Header(stamp=stamp, frame_id=self.p["camera.frame_id"])
        points_cam = transform_points(invert(T_world_cam), self.target.points_world)
        # a point behind the camera has no projection; the truth then says so with an empty polygon
        truth = self.camera.project(points_cam) if np.all(points_cam[:, 2] > 0) else np.zeros((0, 2))
        self._await_answers(stamp)
        world, camera = self.p["world_frame"], self.p["camera.frame_id"]
        if self.icaro is not None:
            self.part_pub.publish(PointStamped(header=Header(stamp=stamp, frame_id=MOVE_FRAME),
                                               point=_point(self.icaro.part_position())))
            self.tf.send([transform_stamped_msg(T_world_cam, world, GROUND_TRUTH_PREFIX + camera, stamp),
                          transform_stamped_msg(self.icaro.body.platform_pose_world(), world,
                                                GROUND_TRUTH_PREFIX + "platform", stamp)])
        elif self.robot is None:
            self.tf.send([transform_stamped_msg(T_world_cam, world, camera, stamp)])
        else:
            self.tf.send([transform_stamped_msg(T_world_cam, world, GROUND_TRUTH_PREFIX + camera, stamp),
                          transform_stamped_msg(self.robot.base_pose(), world,
                                                GROUND_TRUTH_PREFIX + self.p["robot.base_frame"], stamp)])
        self.truth_pub.publish(PolygonStamped(header=header, polygon=Polygon(
            points=[Point32(x=float(u), y=float(v), z=0.0) for u, v in truth])))
        self.info_pub.publish(camera_info_msg(self.camera, header))
        image = numpy_to_image(rgb, encoding, header)
        self._publish_frame_time(header)
        self.image_pub.publish(image)
        self.frames += 1

    def _publish_frame_time(self, header) -> None:
        wall = time.time_ns()
        self.frame_time_pub.publish(TimeReference(
            header=header, time_ref=Time(nanoseconds=wall).to_msg(), source="sim: frame published"))

    def _publish_stereo_frame(self, stamp) -> None:
        cell = self.cell
        images = cell.render()
        self._await_answers(stamp)
        rig = {"left": (nxc.LEFT_FRAME, cell.rig.T_world_left), "right": (nxc.RIGHT_FRAME, cell.rig.T_world_right)}
        self.tf.send([transform_stamped_msg(cell.tool_pose_base(), nxc.BASE_FRAME, GROUND_TRUTH_PREFIX + nxc.TOOL_FRAME,
                                            stamp)])
        truth = Header(stamp=stamp, frame_id=nxc.BASE_FRAME)
        if cell.ball_base is not None:
            self.ball_pub.publish(PointStamped(header=truth, point=_point(cell.ball_base)))
        self.tool_pub.publish(PointStamped(header=truth, point=_point(cell.tool_pose_base()[:3, 3])))
        for (side, (frame, _)), rgb in zip(rig.items(), images):
            header = Header(stamp=stamp, frame_id=frame)
            image_pub, info_pub = self.stereo_pubs[side]
            info_pub.publish(camera_info_msg(self.camera, header))
            image = numpy_to_image(self._camera_image(rgb), "rgb8", header)
            if side == "left":  # one time reference a pair: the left image goes out first
                self._publish_frame_time(header)
            image_pub.publish(image)
        self.frames += 1

    def _publish_stereo_ibvs_frame(self, stamp) -> None:
        arm, world_frame = self.arm, self.p["world_frame"]
        images = arm.render()
        truth = arm.true_measurements()
        self._await_answers(stamp)
        self.tf.send([transform_stamped_msg(arm.rig_pose_world(), world_frame, GROUND_TRUTH_PREFIX + RIG_FRAME, stamp),
                      *(transform_stamped_msg(T, world_frame, GROUND_TRUTH_PREFIX + rig_camera_frame(side), stamp)
                        for side, T in arm.camera_poses().items())])
        for side, columns in (("left", slice(0, 2)), ("right", slice(2, 4))):
            header = Header(stamp=stamp, frame_id=rig_camera_frame(side))
            points = [] if truth is None else truth[:, columns]
            self.truth_pubs[side].publish(PolygonStamped(header=header, polygon=Polygon(
                points=[Point32(x=float(u), y=float(v), z=0.0) for u, v in points])))
            image_pub, info_pub = self.stereo_pubs[side]
            info_pub.publish(camera_info_msg(self.camera, header))
            image = numpy_to_image(self._camera_image(images[side]), "rgb8", header)
            if side == "left":  # one time reference a pair: the left image goes out first
                self._publish_frame_time(header)
            image_pub.publish(image)
        self.frames += 1

    def _report(self) -> None:
        now = time.monotonic()
        wall0, sim0, work0, frames0 = self.window
        self.window = (now, self.world.time, self.frame_work, self.frames)
        wall, frames = now - wall0, self.frames - frames0
        run = now - self.run_start_wall if self.run_start_wall is not None else 0.0
        gate = self.gate
        values = {"sim_time": f"{self.world.time:.3f}", "frames": self.frames,
                  # simulated s per wall s over the last period, and since simulated time first ran
                  "real_time_factor": f"{(self.world.time - sim0) / wall:.3f}",
                  "real_time_factor_run": f"{self.world.time / run:.3f}" if run > 0 else "0.000",
                  "real_time_factor_asked": f"{self.p['real_time_factor']:g}",
                  # wall ms per camera frame spent rendering and publishing it (the rest: physics, waiting)
                  "frame_ms": f"{1000 * (self.frame_work - work0) / frames:.1f}" if frames else "",
                  "renderer": self.world.renderer,
                  "shadow_pass": ("n/a" if self.world.renderer != "egl" else
                                  "kept: " + self.world.shadow_pass_kept if self.world.shadow_pass_kept else "off"),
                  "lockstep": "off" if gate is None else gate.state,
                  "lockstep_timeouts": 0 if gate is None else gate.timeouts}
        # a time-out leaves a WARN behind: the run no longer is reproducible, even once back in lockstep
        level, message = OK, "running"
        if gate is not None and gate.state == FREE_RUNNING:
            level = WARN
            message = (f"lockstep: free running for {time.monotonic() - gate.free_since:.1f} s, "
                       f"no answer on {gate.silent}")
        elif gate is not None and gate.timeouts:
            level, message = WARN, f"back in lockstep, after {gate.timeouts} lockstep time-out(s)"
        if self.cell is not None:
            values.update(joint_commands=self.commands, joint_commands_refused=self.refused,
                          moving=self.cell.motion.moving(self.world.time))
        if self.arm is not None:
            values.update(joint_commands=self.commands, joint_commands_refused=self.refused,
                          joint_limit_hits=self.arm.limit_hits)
        if self.icaro is not None:
            values.update(self._icaro_values(now))
        self.diag_pub.publish(diagnostic_array(
            self._sim_time().to_msg(), f"{self.get_name()}: simulator", level, message, values))

    def _icaro_values(self, now: float) -> dict:
        cell, t = self.icaro, self.step_count * self.p["time_step"]
        wall0, sim0, applied0 = self.torque_window
        self.torque_window = (now, t, cell.commands)
        sim, wall = t - sim0, now - wall0
        last = cell.last
        return {"torque_loop_host": "sim" if cell.loop is not None else "driver",
                "law": cell.loop.law if cell.loop is not None else "",
                # force commands applied per simulated and per wall second, over the last report period
                "torque_loop_rate_sim": f"{(cell.commands - applied0) / sim:.1f}" if sim > 0 else "0.0",
                "torque_loop_rate_wall": f"{(cell.commands - applied0) / wall:.1f}",
                "torque_commands": cell.commands, "brakes": cell.body.braked,
                "hold": (last.reason or ("servoing" if cell.loop.mode == "servo" else "moving"))
                if cell.loop is not None else "",
                "saturated": last.saturated, "efforts": " ".join(f"{v:.2f}" for v in cell.body.applied),
                "grasp_error_mm": " ".join(f"{1000 * v:.3f}" for v in cell.grasp_error()),
                "inputs": self.commands, "inputs_refused": self.refused, "gripper_closed": cell.gripper_closed,
                "part_held": cell.target.held_by is not None,
                "part_position_mm": " ".join(f"{1000 * v:.2f}" for v in cell.part_position())}

    def destroy_node(self) -> None:
        if self.cell is not None:
            self.cell.close()
        self.world.close()
        super().destroy_node()


def _seconds(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def _point(xyz) -> Point:
    return Point(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]))


def main(args: list[str] | None = None) -> int:
    return run_node(SimNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
