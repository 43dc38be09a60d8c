"""Reading recordings back for evaluation: messages of a topic, and features against ground truth."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Reader
from scipy.optimize import linear_sum_assignment

from vs_common.tf import GROUND_TRUTH_PREFIX
from vs_runtime.interfaces import typestore


def read_topic(bag: str | Path, topic: str) -> list[tuple[int, object]]:
    """(receive time ns, message) of every message on ``topic``, decoded by rosbags."""
    store = typestore()
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            raise ValueError(f"{bag} has no topic {topic} (it has {sorted({c.topic for c in reader.connections})})")
        return [(t, store.deserialize_cdr(data, c.msgtype)) for c, t, data in reader.messages(connections=conns)]


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def polygon_points(msg) -> np.ndarray:
    return np.array([[p.x, p.y] for p in msg.polygon.points], dtype=float).reshape(-1, 2)


@dataclass
class FeatureComparison:
    frames: int            # ground-truth frames
    answered: int          # frames the detector answered (any number of points)
    complete: int          # frames with the full pattern
    errors: np.ndarray     # complete x n_points pixel errors, in the order fixed at the first frame
    order_changes: int     # frames whose best assignment differs from the first frame's

    @property
    def max_error(self) -> float:
        return float(self.errors.max()) if self.errors.size else float("nan")

    @property
    def mean_error(self) -> float:
        return float(self.errors.mean()) if self.errors.size else float("nan")

    def summary(self) -> str:
        return (f"{self.frames} frames, {self.answered} answered, {self.complete} with all points; "
                f"error mean {self.mean_error:.3f} px, max {self.max_error:.3f} px; "
                f"feature order changed in {self.order_changes} frames")


def compare_features(features: list, truth: list) -> FeatureComparison:
    """Detected features against ground-truth projections, frame by frame (matched by stamp).

    The detector's order is its own; what must hold is that it never changes: the point-to-truth
    assignment is fixed at the first complete frame and every later frame is scored in it.
    """
    by_stamp = {stamp_ns(m): polygon_points(m) for _, m in features}
    fixed = None
    errors, changes, answered = [], 0, 0
    for _, gt_msg in truth:
        gt = polygon_points(gt_msg)
        det = by_stamp.get(stamp_ns(gt_msg))
        if det is None:
            continue
        answered += 1
        if len(det) != len(gt):
            continue
        cost = np.linalg.norm(det[:, None, :] - gt[None, :, :], axis=2)
        rows, cols = linear_sum_assignment(cost)
        if fixed is None:
            fixed = cols.copy()
        elif not np.array_equal(cols, fixed):
            changes += 1
        errors.append(cost[np.arange(len(det)), fixed])
    return FeatureComparison(len(truth), answered, len(errors),
                             np.array(errors).reshape(-1, len(truth[0][1].polygon.points) if truth else 0),
                             changes)


def _tf_positions(bag, child: str) -> tuple[np.ndarray, np.ndarray]:
    times, xyz = [], []
    for _, msg in read_topic(bag, "/tf"):
        for tf in msg.transforms:
            if tf.child_frame_id == child:
                times.append(stamp_ns(tf) / 1e9)
                tr = tf.transform.translation
                xyz.append((tr.x, tr.y, tr.z))
    return np.array(times), np.array(xyz).reshape(-1, 3)


@dataclass
class ServoLog:
    """A servoing run read back from its recording; times in seconds of the graph's clock (stamps)."""

    desired: np.ndarray            # P x 2, s*
    t: np.ndarray                  # frames with the full pattern
    features: np.ndarray           # N x P x 2
    lost_t: np.ndarray             # frames without it
    cmd_t: np.ndarray
    cmd: np.ndarray                # M x 2: v (m/s), w1 (rad/s)
    head_t: np.ndarray
    head: np.ndarray               # K x 2: pan rate, tilt rate (rad/s)
    base_t: np.ndarray
    base_xyz: np.ndarray           # ground-truth base position (world)
    camera_t: np.ndarray
    camera_xyz: np.ndarray         # ground-truth camera position (world)

    @property
    def error(self) -> np.ndarray:
        """N x P pixel error of every point."""
        return np.linalg.norm(self.features - self.desired[None], axis=2)

    @property
    def error_norm(self) -> np.ndarray:
        """N, ||s - s*|| (pixels, the 2P-vector's norm)."""
        return np.linalg.norm((self.features - self.desired[None]).reshape(len(self.t), -1), axis=1)


def servo_log_topics(namespace: str = "/marco") -> list[str]:
    """What :func:`load_servo_log` and the MARCO report read, and the driver's side of the loop: a recording
    for them need not carry the camera's images (a 768x576 frame is 1.3 MB, the rest a few kB)."""
    return ["/tf", "/diagnostics", *(f"{namespace}/{topic}" for topic in (
        "desired_features", "features", "cmd_vel", "pan_tilt/cmd", "camera/camera_info", "joint_states", "odom",
        "e_stop", "sim/cmd_vel", "sim/pan_tilt/cmd", "sim/odom", "sim/joint_states"))]


def load_servo_log(bag, namespace: str = "/marco") -> ServoLog:
    desired_msgs = read_topic(bag, f"{namespace}/desired_features")
    desired = polygon_points(desired_msgs[-1][1])
    frames = [(stamp_ns(m) / 1e9, polygon_points(m)) for _, m in read_topic(bag, f"{namespace}/features")]
    full = [(t, p) for t, p in frames if len(p) == len(desired)]
    cmds = [(stamp_ns(m) / 1e9, m.twist.linear.x, m.twist.angular.z) for _, m in read_topic(bag, f"{namespace}/cmd_vel")]
    heads = [(stamp_ns(m) / 1e9, *m.velocity) for _, m in read_topic(bag, f"{namespace}/pan_tilt/cmd")]
    base_t, base_xyz = _tf_positions(bag, GROUND_TRUTH_PREFIX + "base_link")
    cam_t, cam_xyz = _tf_positions(bag, GROUND_TRUTH_PREFIX + "camera_optical_frame")
    return ServoLog(
        desired=desired,
        t=np.array([t for t, _ in full]), features=np.array([p for _, p in full]).reshape(-1, len(desired), 2),
        lost_t=np.array([t for t, p in frames if len(p) != len(desired)]),
        cmd_t=np.array([c[0] for c in cmds]), cmd=np.array([c[1:] for c in cmds]).reshape(-1, 2),
        head_t=np.array([h[0] for h in heads]), head=np.array([h[1:3] for h in heads]).reshape(-1, 2),
        base_t=base_t, base_xyz=base_xyz, camera_t=cam_t, camera_xyz=cam_xyz)


@dataclass
class StereoServoLog:
    """A stereo IBVS run read back from its recording (times: the graph's clock, s)."""

    desired: np.ndarray      # P x 4, s* as (u_l, v_l, u_r, v_r)
    t: np.ndarray            # frames with the full pattern in both images
    measurements: np.ndarray # N x P x 4
    lost_t: np.ndarray       # frames without it in one image or both
    twist_t: np.ndarray
    twist: np.ndarray        # M x 6, the screw of F_e in F_e
    cmd_t: np.ndarray
    cmd: np.ndarray          # K x J joint rates the servo asked for (rad/s)
    joints_t: np.ndarray
    joints: np.ndarray       # joint positions the driver reported (rad)
    rig_t: np.ndarray
    rig_xyz: np.ndarray      # ground-truth position of F_e (world)

    @property
    def error(self) -> np.ndarray:
        """N x P: the largest pixel error of each point over its four coordinates."""
        return np.abs(self.measurements - self.desired[None]).max(axis=2)


def stereo_servo_log_topics(namespace: str = "/stereo_ibvs") -> list[str]:
    """What :func:`load_stereo_servo_log` and the stereo report read: a recording for them need not carry
    the two cameras' images."""
    return ["/tf", "/diagnostics", *(f"{namespace}/{topic}" for topic in (
        "desired_measurements", "left/features", "right/features", "left/camera_info", "right/camera_info",
        "ee_twist", "joint_velocity_cmd", "joint_states"))]


def load_stereo_servo_log(bag, namespace: str = "/stereo_ibvs",
                          rig_frame: str = GROUND_TRUTH_PREFIX + "stereo_rig") -> StereoServoLog:
    desired = np.array(read_topic(bag, f"{namespace}/desired_measurements")[-1][1].data, float).reshape(-1, 4)
    sides = [{stamp_ns(m): polygon_points(m) for _, m in read_topic(bag, f"{namespace}/{side}/features")}
             for side in ("left", "right")]
    stamps = sorted(set(sides[0]) & set(sides[1]))
    full = [s for s in stamps if len(sides[0][s]) == len(sides[1][s]) == len(desired)]
    complete = set(full)
    twists = [(stamp_ns(m) / 1e9, m.twist.linear.x, m.twist.linear.y, m.twist.linear.z, m.twist.angular.x,
               m.twist.angular.y, m.twist.angular.z) for _, m in read_topic(bag, f"{namespace}/ee_twist")]
    cmds = [(stamp_ns(m) / 1e9, *m.velocity) for _, m in read_topic(bag, f"{namespace}/joint_velocity_cmd")]
    joints = [(stamp_ns(m) / 1e9, *m.position) for _, m in read_topic(bag, f"{namespace}/joint_states")]
    rig_t, rig_xyz = _tf_positions(bag, rig_frame)
    n = len(desired)
    return StereoServoLog(
        desired=desired, t=np.array(full, float) / 1e9,
        measurements=np.array([np.hstack((sides[0][s], sides[1][s])) for s in full]).reshape(-1, n, 4),
        lost_t=np.array([s for s in stamps if s not in complete], float) / 1e9,
        twist_t=np.array([c[0] for c in twists]), twist=np.array([c[1:] for c in twists]).reshape(-1, 6),
        cmd_t=np.array([c[0] for c in cmds]), cmd=np.array([c[1:] for c in cmds]),
        joints_t=np.array([c[0] for c in joints]), joints=np.array([c[1:] for c in joints]),
        rig_t=rig_t, rig_xyz=rig_xyz)


@dataclass
class Nxc100Log:
    """An NXC-100 tracking run read back from its recording (times: the graph's clock, s)."""

    t: np.ndarray                  # stamps of the ground truth that has both the ball and the tool
    ball: np.ndarray               # N x 3, the ball (base frame, m)
    tool: np.ndarray               # N x 3, tool0
    status_t: np.ndarray           # when the recorder received each move_status
    status: list[dict[str, str]]   # its key-value pairs (queue_length, moves_done, received, dropped, refused)

    @property
    def queue_length(self) -> np.ndarray:
        return np.array([float(s.get("queue_length", "nan")) for s in self.status])


def load_nxc100_log(bag, namespace: str = "/nxc100") -> Nxc100Log:
    ball = {stamp_ns(m): (m.point.x, m.point.y, m.point.z) for _, m in read_topic(bag, f"{namespace}/ground_truth/ball")}
    # paired by stamp: the recorder may have missed a sample of either topic (the first, the last)
    tool = [(stamp_ns(m), (m.point.x, m.point.y, m.point.z))
            for _, m in read_topic(bag, f"{namespace}/ground_truth/tool") if stamp_ns(m) in ball]
    status = read_topic(bag, f"{namespace}/move_status")
    return Nxc100Log(t=np.array([s for s, _ in tool], float) / 1e9,
                     ball=np.array([ball[s] for s, _ in tool]).reshape(-1, 3),
                     tool=np.array([p for _, p in tool]).reshape(-1, 3),
                     status_t=np.array([t for t, _ in status], float) / 1e9,
                     status=[{kv.key: kv.value for kv in m.values} for _, m in status])
