"""I.Ca.Ro. calibration through the graph, as on hardware (seed 002, section 2.3): R_e^c from platform moves
along the axes of F_e (eq. 1) and the gravity load from the robot held at rest, written to one parameter
file that the controller loads (vs_control.icaro_calibration does the work; this is its shell).

In:  ``joint_states`` (icaro_driver's: carriages, velocities, the efforts applied), ``target/point`` (t_B
     from p4p_pose), ``features`` (cvs: one per camera frame, empty when the pattern is lost), ``/tf`` (the
     simulator's ``ground_truth/`` camera and platform, if there: the angle error against the truth).
Out: ``effort_cmd`` (JointState effort, N, to icaro_driver), one per camera frame, stamped with the frame:
     a lockstep simulator can wait for it (``sim/joint_effort`` in its lockstep.topics), so the PID runs
     as a clean sampled loop at the camera rate; ``/diagnostics`` every second; the file ``output``.

One command per frame because that is the rate a command crossing processes reaches in lockstep (about
30 per simulated second, bench/bench_icaro_torque_loop.py): the gains (calibration.kp, ki, kd) are
chosen for a 1/30 s sample period and stay stable with a frame of delay. No command goes out on a joint
state older than ``max_state_age`` (either way) or one that is malformed (names missing or repeated, arrays
of other lengths, a value not finite, a carriage beyond its stroke, an effort applied beyond
``robot.force_max``), nor a force beyond FORCE_SANITY times ``robot.force_max`` (it answers a state no
robot is in): the driver's watchdog then brakes. Refusals are counted on ``/diagnostics``, the last with
its reason.
The node ends (exit code 0) once the file is written, or with an error (1) when the procedure fails
(the robot not at rest, the pattern lost at a pose, moves that do not span F_e): the driver brakes.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from vs_common.config_files import config_dir
from vs_common.diagnostics import DIAGNOSTICS_TOPIC, ERROR, OK, WARN, diagnostic_array
from vs_common.params_util import declare_params
from vs_common.stamps import stamp_ns
from vs_common.tf import GROUND_TRUTH_PREFIX, TF_QOS, TF_TOPIC
from vs_control.icaro import JOINT_NAMES, IcaroRobot, read_joint_state
from vs_control.icaro_calibration import CalibrationError, CalibrationRun, CalibrationSettings
from vs_runtime.interfaces import DiagnosticArray, JointState, PointStamped, PolygonStamped, TFMessage
from vs_runtime.ros import Node, Time, run_node, try_shutdown
from vs_runtime.rosargs import load_params_file

PARAMETERS = {
    # the robot's model (config/icaro.yaml): kinematics for the moves, strokes, force limits
    **{k: v for k, v in load_params_file(config_dir() / "icaro.yaml", "/icaro/icaro_calibrator").items()
       if k.startswith("robot.")},
    # one move per axis from where the robot starts (F_e, m; the seed: small in x and y, the camera's field
    # is small); signs that keep the simulated target in view (it starts 15 mm off the optical axis)
    "calibration.moves": [-0.015, 0.0, 0.0, 0.0, -0.015, 0.0, 0.0, 0.0, -0.03],
    # PID per carriage for a 1/30 s period and 18 kg: closed loop about 1.5 Hz, stable with a frame of delay
    "calibration.kp": 1500.0,  # N/m
    "calibration.ki": 3000.0,  # N/(m s)
    "calibration.kd": 250.0,  # N s/m
    "calibration.speed": 0.1,  # m/s of the reference between poses
    "calibration.position_tolerance": 0.0005,  # m, "at rest": near the pose ...
    "calibration.velocity_tolerance": 0.001,  # m/s ... still ...
    "calibration.force_tolerance": 1.0,  # N ... and held by the drives as commanded (not by the brakes)
    "calibration.settle": 0.1,  # s at rest before averaging
    "calibration.window": 0.3,  # s of averaging (9 frames)
    "calibration.pose_timeout": 6.0,  # s a pose may take to come to rest
    # the PID's integral starts at the model's load so that the platform does not drop when the brakes let
    # go; the load written is the applied force at rest, whatever the start
    "calibration.start_from_model": True,
    "output": "icaro_calibration.yaml",
    "max_state_age": 0.1,  # s, joint state stamp to the frame's
    "max_point_age": 0.1,  # s, t_B stamp to the frame's: 3 frames
    "truth.camera_frame": GROUND_TRUTH_PREFIX + "camera_optical_frame",
    "truth.platform_frame": GROUND_TRUTH_PREFIX + "platform",
}
# times robot.force_max beyond which a force answers a state no robot is in (a rate of 1e30 m/s): not sent,
# as icaro_driver would refuse it (vs_drivers.command_guard.MAX_OVERSPEED)
FORCE_SANITY = 10.0


def _rotation(q) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()


class IcaroCalibrator(Node):
    def __init__(self) -> None:
        super().__init__("icaro_calibrator")
        p = declare_params(self, PARAMETERS)
        self.p = p
        self.robot = IcaroRobot.from_params(p)
        settings = CalibrationSettings(np.asarray(p["calibration.moves"], float).reshape(-1, 3),
                                       *(float(p[f"calibration.{k}"]) for k in (
                                           "kp", "ki", "kd", "speed", "position_tolerance", "velocity_tolerance",
                                           "force_tolerance", "settle", "window", "pose_timeout")))
        start = self.robot.model_gravity() if p["calibration.start_from_model"] else np.zeros(3)
        self.run = CalibrationRun(self.robot, settings, start)
        self.output = Path(p["output"])
        self.state: tuple[int, np.ndarray, np.ndarray, np.ndarray] | None = None  # stamp ns, q, q_dot, applied
        self.point: tuple[int, np.ndarray] | None = None
        self.R_true: np.ndarray | None = None
        self.failure = ""
        self.last_refusal = ""
        self.exit_code: int | None = None  # set when the procedure has ended: the node then ends too
        self.counts = {"frames": 0, "commands": 0, "stale_state": 0, "joint_states_refused": 0, "frames_refused": 0,
                       "forces_refused": 0}
        self.pub = self.create_publisher(JointState, "effort_cmd", 10)
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        self.create_subscription(JointState, "joint_states", self.on_joint_states, 10)
        self.create_subscription(PointStamped, "target/point", self.on_point, 10)
        self.create_subscription(PolygonStamped, "features", self.on_frame, 10)
        self.create_subscription(TFMessage, TF_TOPIC, self.on_tf, TF_QOS)
        self.create_timer(1.0, self.report)
        self.get_logger().info(f"calibrating: {len(self.run.moves) + 2} poses, moves {settings.moves.tolist()} m, "
                               f"writing {self.output}")

    def on_joint_states(self, msg: JointState) -> None:
        try:
            stamp = stamp_ns(msg.header.stamp)
            q, q_dot, applied = read_joint_state(self.robot, msg.name, msg.position, msg.velocity, msg.effort)
        except (ValueError, TypeError) as exc:
            self.counts["joint_states_refused"] += 1
            self.last_refusal = f"joint state refused: {exc}"
            self.get_logger().error(self.last_refusal, throttle_duration_sec=2.0)
            self.state = None  # where the robot is cannot be told: no command until a good state
            return
        self.state = (stamp, q, q_dot, applied)

    def on_point(self, msg: PointStamped) -> None:
        value = np.array([msg.point.x, msg.point.y, msg.point.z], float)
        try:
            self.point = (stamp_ns(msg.header.stamp), value) if np.all(np.isfinite(value)) else None
        except (ValueError, TypeError):
            self.point = None

    def on_tf(self, msg: TFMessage) -> None:
        frames = {t.child_frame_id: t for t in msg.transforms}
        cam, plat = frames.get(self.p["truth.camera_frame"]), frames.get(self.p["truth.platform_frame"])
        if cam is not None and plat is not None and cam.header.frame_id == plat.header.frame_id:
            # v_c = R_world_c^T R_world_e v_e
            self.R_true = _rotation(cam.transform.rotation).T @ _rotation(plat.transform.rotation)

    def on_frame(self, msg: PolygonStamped) -> None:
        """A camera frame: one PID step on the joint state at that time and the latest t_B."""
        if self.run.done or self.failure:
            return
        self.counts["frames"] += 1
        try:
            frame_ns = stamp_ns(msg.header.stamp)
        except (ValueError, TypeError) as exc:
            self.counts["frames_refused"] += 1
            self.last_refusal = f"features refused: {exc}"
            return
        if self.state is None or abs(frame_ns - self.state[0]) > self.p["max_state_age"] * 1e9:
            self.counts["stale_state"] += 1
            return  # no command: the driver's watchdog brakes
        _, q, q_dot, applied = self.state
        t_B = None
        if len(msg.polygon.points) == 4 and self.point is not None and \
                0 <= frame_ns - self.point[0] <= self.p["max_point_age"] * 1e9:
            t_B = self.point[1]
        try:
            with np.errstate(over="ignore", invalid="ignore"):  # a rate of 1e300 m/s gives inf: refused below
                force = self.run.step(frame_ns * 1e-9, q, q_dot, applied, t_B)
        except (CalibrationError, ValueError) as exc:
            self.fail(str(exc))
            return
        if not np.all(np.abs(force) <= FORCE_SANITY * self.robot.force_max):  # NaN fails too
            self.counts["forces_refused"] += 1
            self.last_refusal = f"force {force.tolist()} N not sent: beyond {FORCE_SANITY:g} times robot.force_max"
            self.get_logger().error(self.last_refusal, throttle_duration_sec=2.0)
            return  # the driver's watchdog brakes
        command = JointState(name=list(JOINT_NAMES), position=[], velocity=[], effort=[float(v) for v in force])
        command.header.stamp = Time(nanoseconds=frame_ns).to_msg()
        self.pub.publish(command)
        self.counts["commands"] += 1
        if self.run.done:
            self.finish()

    def finish(self) -> None:
        try:
            result = self.run.result()
            text = result.to_yaml(f"{len(result.samples)} poses at rest on {self.get_namespace()}", self.R_true)
            self.output.parent.mkdir(parents=True, exist_ok=True)
            self.output.write_text(text)
        except (CalibrationError, ValueError, OSError) as exc:
            self.fail(str(exc))
            return
        g = result.gravity
        truth = f", {result.angle_error_deg(self.R_true):.3f} deg from the truth" if self.R_true is not None else ""
        self.get_logger().info(f"R_e^c{truth}; gravity load {np.round(g.load, 2).tolist()} N (model "
                               f"{np.round(g.model, 2).tolist()}), residuals up to {np.abs(g.residuals).max():.3f} N; "
                               f"written to {self.output}")
        self.report()
        self.end(0)

    def fail(self, why: str) -> None:
        self.failure = why
        self.get_logger().error(f"calibration failed: {why}")
        self.report()
        self.end(1)

    def end(self, code: int) -> None:
        """The procedure is over: end the spin (run_node then destroys the node), with ``code`` for main."""
        self.exit_code = code
        try_shutdown()

    def report(self) -> None:
        level, message = ((ERROR, f"failed: {self.failure}") if self.failure else
                          (OK, f"done: {self.output}") if self.run.done else
                          (OK if self.counts["commands"] else WARN, f"pose {self.run.pose + 1} of "
                           f"{len(self.run.moves) + 2}"))
        self.diag_pub.publish(diagnostic_array(self.get_clock().now().to_msg(), f"{self.get_name()}: calibration",
                                               level, message, {**self.counts, "last_refusal": self.last_refusal}))


def main(args: list[str] | None = None) -> int:
    nodes: list[IcaroCalibrator] = []

    def build() -> IcaroCalibrator:
        nodes.append(IcaroCalibrator())
        return nodes[-1]

    code = run_node(build, args)
    return code or (nodes[0].exit_code or 0 if nodes else 0)


if __name__ == "__main__":
    sys.exit(main())
