"""Stereo IBVS (seed 003) as a node: left and right features -> the arm's joint velocities.

In: ``left/features`` and ``right/features`` (PolygonStamped, the 5 target points in the detector's
order, pixels; frames with the same stamp are one stereo measurement), ``joint_states``.
Out: ``joint_velocity_cmd`` (JointState velocities, stamped with the frame they answer),
``ee_twist`` (TwistStamped, the screw of F_e in F_e, frame ``rig_frame``), ``desired_measurements``
(Float64MultiArray, latched: s* as u_l, v_l, u_r, v_r per point), ``/diagnostics``.

The screw is v = -lambda L+ (s - s*) on the feature vector ``control.feature`` (stereo_2d |
points_3d | disparity, vs_control.stereo_features) and goes to the joints by the pseudo-inverse of
the arm's Jacobian of F_e, scaled down as a whole if a joint would exceed its speed. Every frame
gets an answer; it is the null command when the pattern is lost in either image, the features are
not finite or have no positive disparity, or the joint state is missing or stale. s* are taught
measurements (``control.desired_measurements``, u_l, v_l, u_r, v_r per point, e.g. read with the
arm at the goal), or, when empty, what the nominal rig model would see of the target at
``target.center`` in F_e's goal frame.
"""
from __future__ import annotations

import numpy as np

from vs_common.diagnostics import DIAGNOSTICS_TOPIC, OK, WARN, diagnostic_array
from vs_runtime.interfaces import DiagnosticArray, Float64MultiArray, JointState, PolygonStamped, TwistStamped
from vs_common.params_util import declare_params
from vs_runtime.ros import Node, Time, qos_profile_latched, run_node
from vs_common.transforms import from_position_quaternion
from vs_control.hp3jc import Hp3jc
from vs_control.stereo_features import StereoServoTask, target_points
from vs_control.stereo_rig import ParallelStereoRig

DEFAULTS = {
    "rig.fu": 300.0, "rig.fv": 450.0, "rig.u0": 100.0, "rig.v0": 100.0, "rig.baseline": 0.118,
    "rig.width": 200, "rig.height": 200,
    "rig.mount_position": [0.0, 0.0, -0.06], "rig.mount_quaternion": [0.70710678, -0.70710678, 0.0, 0.0],
    "rig_frame": "stereo_rig",
    "target.half_side": 0.055, "target.center": [0.0, 0.0, 0.5],
    "control.feature": "points_3d", "control.gain": 0.5, "control.interaction": "current",
    "control.desired_measurements": [0.0],
    "control.max_joint_state_age": 0.1,
    "joints.names": ["s", "l", "u", "r", "b", "t"],
}


MIN_SEPARATION_PX = 2.0  # two blob centres closer than this are one blob seen twice


def check_measurements(m: np.ndarray, width: int, height: int) -> None:
    """ValueError unless every point (rows u_l, v_l, u_r, v_r) lies in both images and no two coincide."""
    u, v = m[:, [0, 2]], m[:, [1, 3]]
    if np.any((u < 0) | (u > width) | (v < 0) | (v > height)):
        raise ValueError(f"features outside the {width}x{height} images: {np.round(m, 1).tolist()}")
    for cols in ((0, 1), (2, 3)):
        pts = m[:, cols]
        gaps = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=2)
        np.fill_diagonal(gaps, np.inf)
        if gaps.min() < MIN_SEPARATION_PX:
            raise ValueError(f"two features lie within {MIN_SEPARATION_PX} px of each other in one image")


class StereoServo(Node):
    def __init__(self) -> None:
        super().__init__("stereo_servo")
        p = declare_params(self, DEFAULTS)
        self.rig = ParallelStereoRig.from_params(p)
        self.T_tool_e = from_position_quaternion(p["rig.mount_position"], p["rig.mount_quaternion"])
        self.arm = Hp3jc()
        self.names = list(p["joints.names"])
        if len(self.names) != 6:
            raise ValueError(f"joints.names must name the arm's 6 joints, got {self.names}")
        taught = np.asarray(p["control.desired_measurements"], float)
        if taught.size > 1:
            if taught.size % 4:
                raise ValueError(f"control.desired_measurements needs u_l, v_l, u_r, v_r per point, got {taught.size}")
            desired, source = taught.reshape(-1, 4), "taught"
        else:
            desired = self.rig.project(target_points(p["target.center"], p["target.half_side"]))
            source = "from the nominal model"
        self.task = StereoServoTask(p["control.feature"], self.rig, desired, p["control.gain"],
                                    p["control.interaction"])
        self.rig_frame = p["rig_frame"]
        self.max_joint_age_ns = int(p["control.max_joint_state_age"] * 1e9)
        self.pending: dict[int, dict[str, PolygonStamped]] = {}
        self.joints: JointState | None = None
        self.counts = {"frames": 0, "commands": 0, "null_commands": 0, "scaled": 0}
        self.last_reason = "no frame yet"
        self.cmd_pub = self.create_publisher(JointState, "joint_velocity_cmd", 10)
        self.twist_pub = self.create_publisher(TwistStamped, "ee_twist", 10)
        self.create_publisher(Float64MultiArray, "desired_measurements", qos_profile_latched).publish(
            Float64MultiArray(data=[float(x) for x in desired.ravel()]))
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        for side in ("left", "right"):
            self.create_subscription(PolygonStamped, f"{side}/features", lambda m, s=side: self.on_features(s, m), 10)
        self.create_subscription(JointState, "joint_states", self.on_joints, 10)
        self.create_timer(1.0, self.report)
        self.get_logger().info(f"{self.task.kind.value} features, gain {self.task.gain}, L {self.task.interaction}, "
                               f"s* {source}: {np.round(desired, 1).tolist()}")

    def on_joints(self, msg: JointState) -> None:
        self.joints = msg

    def on_features(self, side: str, msg: PolygonStamped) -> None:
        stamp = Time.from_msg(msg.header.stamp).nanoseconds
        pair = self.pending.setdefault(stamp, {})
        pair[side] = msg
        if len(pair) < 2:
            # a frame whose partner never comes must not pile up: keep the newest few
            for old in sorted(self.pending)[:-4]:
                del self.pending[old]
            return
        del self.pending[stamp]
        self.counts["frames"] += 1
        try:
            q_dot = self._joint_rates(pair["left"], pair["right"], stamp)
        except ValueError as exc:
            q_dot = np.zeros(6)
            self.counts["null_commands"] += 1
            self.last_reason = str(exc)
            self.get_logger().warning(f"null command: {exc}", throttle_duration_sec=2.0)
        else:
            self.counts["commands"] += 1
            self.last_reason = "servoing"
        cmd = JointState(name=self.names, position=[], velocity=[float(v) for v in q_dot], effort=[])
        cmd.header.stamp = msg.header.stamp
        self.cmd_pub.publish(cmd)

    def _joint_rates(self, left: PolygonStamped, right: PolygonStamped, stamp_ns: int) -> np.ndarray:
        n = len(self.task.m_star)
        points = [np.array([(pt.x, pt.y) for pt in m.polygon.points], float).reshape(-1, 2) for m in (left, right)]
        if any(len(p) != n for p in points):
            raise ValueError(f"pattern lost: {len(points[0])} left and {len(points[1])} right points, expected {n}")
        m = np.hstack(points)
        if not np.all(np.isfinite(m)):
            raise ValueError("features are not finite")
        check_measurements(m, self.rig.width, self.rig.height)
        q = self._joint_positions(stamp_ns)
        rank = np.linalg.matrix_rank(self.task.interaction_matrix(m), tol=1e-6)
        if rank < 6:
            # a degenerate pattern (points on a line, one depth) leaves screws unobserved: L+ would invent them
            raise ValueError(f"the interaction matrix has rank {rank} < 6: the pattern cannot fix the rig's motion")
        v = self.task.velocity(m)  # refuses points without a positive disparity
        q_dot = np.linalg.pinv(self.arm.jacobian(q, self.T_tool_e), rcond=1e-6) @ v
        over = np.max(np.abs(q_dot) / self.arm.qd_max)
        if over > 1.0:
            q_dot /= over  # one scale for all joints keeps the direction of the screw
            self.counts["scaled"] += 1
        header_stamp = left.header.stamp
        twist = TwistStamped()
        twist.header.stamp, twist.header.frame_id = header_stamp, self.rig_frame
        (twist.twist.linear.x, twist.twist.linear.y, twist.twist.linear.z,
         twist.twist.angular.x, twist.twist.angular.y, twist.twist.angular.z) = (float(c) for c in v)
        self.twist_pub.publish(twist)
        return q_dot

    def _joint_positions(self, stamp_ns: int) -> np.ndarray:
        js = self.joints
        if js is None:
            raise ValueError("no joint state yet")
        if abs(stamp_ns - Time.from_msg(js.header.stamp).nanoseconds) > self.max_joint_age_ns:
            raise ValueError(f"joint state is {(stamp_ns - Time.from_msg(js.header.stamp).nanoseconds) / 1e9:.3f} s "
                             f"away from the frame")
        by_name = dict(zip(js.name, js.position))
        if sorted(by_name) != sorted(self.names):
            raise ValueError(f"joint_states names {list(js.name)}, expected {self.names}")
        q = np.array([by_name[n] for n in self.names], float)
        if not np.all(np.isfinite(q)):
            raise ValueError("joint positions are not finite")
        return q

    def report(self) -> None:
        level = OK if self.last_reason == "servoing" else WARN
        self.diag_pub.publish(diagnostic_array(self.get_clock().now().to_msg(), f"{self.get_name()}: stereo servo",
                                               level, self.last_reason,
                                               {"feature": self.task.kind.value, "gain": self.task.gain,
                                                "interaction": self.task.interaction, **self.counts}))


def main(args: list[str] | None = None) -> int:
    return run_node(StereoServo, args)


if __name__ == "__main__":
    raise SystemExit(main())
