"""``vs calibrate camera-to-base``: the rigid transform from the stereo camera to the arm's base (seed 001, 3.2).

With a target held on the tool (the ball riding on the flange), the arm is moved through N >= 12 poses
(the thesis's Table 3.2, 20 poses, by default); at each the tool position follows from the joint
angles by forward kinematics and the target's position from stereo (``target/point``), and
x_base = R x_cam + t is fitted by least squares (closed form, then a nonlinear refinement). Also fitted,
and reported: x_base = s R x_cam + t, which absorbs a stereo scale error. Both residual tables are
printed in the form of the thesis's Table 4.1; the chosen model is written for the controller.

    vs calibrate camera-to-base [--ns /nxc100] [--samples 5] [--settle 0.3] [--timeout 60]
        [--ball-offset 0 0 -0.06] [--model similarity|rigid] [-o config/nxc100_camera_to_base.yaml]
        [--use-sim-time]

It drives the robot through the running graph: it publishes ``goal`` points (the tool positions of the
poses, reached with the wrist at zero as eq. 3.16 does) and waits for ``joint_states`` to settle there.
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from vs_control.hp3jc import CALIBRATION_POSES, Hp3jc, UnreachableError
from vs_control.rigid_fit import fit_rigid, fit_similarity, format_table, residual_table, save_fit

JOINTS = ["s", "l", "u", "r", "b", "t"]


def tool_point(arm: Hp3jc, q: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Base-frame position of the target held at ``offset`` in the tool0 frame."""
    T = arm.fkine(q)
    return T[:3, :3] @ offset + T[:3, 3]


class _Collector:
    """The calibration's hand in the graph: goals out, joint angles and stereo points in."""

    def __init__(self, ns: str, use_sim_time: bool) -> None:
        from vs_runtime.interfaces import JointState, PointStamped
        from vs_runtime.ros import Node, Parameter, init

        init(args=[])
        # goals are stamped with the graph's clock: the driver refuses goals from another time base
        self.node = Node("calibrate_camera_to_base",
                         parameter_overrides=[Parameter("use_sim_time", value=use_sim_time)])
        self.q = None
        self.q_time = 0.0
        self.points: list[tuple[float, np.ndarray]] = []
        self.frame = ""
        self.goal_pub = self.node.create_publisher(PointStamped, f"{ns}/goal", 10)
        self.node.create_subscription(JointState, f"{ns}/joint_states", self._on_joints, 10)
        self.node.create_subscription(PointStamped, f"{ns}/target/point", self._on_point, 10)
        self._point_type = PointStamped

    def _on_joints(self, msg) -> None:
        pos = dict(zip(msg.name, msg.position))
        if all(j in pos for j in JOINTS):
            q = np.array([pos[j] for j in JOINTS])
            if self.q is None or np.abs(q - self.q).max() > 1e-6:
                self.q_time = time.monotonic()
            self.q = q

    def _on_point(self, msg) -> None:
        self.frame = msg.header.frame_id
        self.points.append((time.monotonic(), np.array([msg.point.x, msg.point.y, msg.point.z])))

    def spin_until(self, predicate, timeout: float) -> bool:
        from vs_runtime.ros import spin_once

        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if predicate():
                return True
            spin_once(self.node, timeout_sec=0.05)
        return predicate()

    def send_goal(self, p: np.ndarray) -> None:
        msg = self._point_type()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.header.frame_id = "base_link"
        msg.point.x, msg.point.y, msg.point.z = (float(v) for v in p)
        self.goal_pub.publish(msg)

    def close(self) -> None:
        from vs_runtime.ros import try_shutdown

        self.node.destroy_node()
        try_shutdown()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="vs calibrate camera-to-base", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ns", default="/nxc100")
    ap.add_argument("--samples", type=int, default=5, help="stereo points averaged (median) per pose")
    ap.add_argument("--settle", type=float, default=0.3, help="s the joints must rest before measuring")
    ap.add_argument("--timeout", type=float, default=60.0, help="s allowed per pose")
    ap.add_argument("--ball-offset", type=float, nargs=3, default=[0.0, 0.0, -0.06],
                    help="target centre in the tool0 frame (m); tool0's z points back at the robot at "
                         "the calibration poses, so -z puts the target on the cameras' side of the flange")
    ap.add_argument("--model", choices=("similarity", "rigid"), default="similarity")
    ap.add_argument("-o", "--output", default="config/nxc100_camera_to_base.yaml")
    ap.add_argument("--use-sim-time", action="store_true", help="the graph runs on /clock (a simulation)")
    args = ap.parse_args(argv)
    if args.samples < 1:
        ap.error("--samples must be at least 1")
    arm, offset = Hp3jc(), np.asarray(args.ball_offset, float)
    goals = []
    for i, q in enumerate(CALIBRATION_POSES):
        p = arm.fkine(q)[:3, 3]
        try:
            arm.ikine(p)
            goals.append((i + 1, p))
        except UnreachableError as exc:
            print(f"pose {i + 1:02d} skipped: {exc}")
    if len(goals) < 12:
        print(f"only {len(goals)} reachable poses: the calibration needs at least 12", file=sys.stderr)
        return 1
    col = _Collector(args.ns, args.use_sim_time)
    cam, base, used = [], [], []
    try:
        for number, p in goals:
            col.send_goal(p)
            arrived = col.spin_until(lambda: col.q is not None and np.linalg.norm(arm.fkine(col.q)[:3, 3] - p) < 2e-3
                                     and time.monotonic() - col.q_time > args.settle, args.timeout)
            if not arrived:
                print(f"pose {number:02d}: the arm did not reach {np.round(p, 3).tolist()} within {args.timeout} s")
                continue
            start = time.monotonic()
            got = col.spin_until(lambda: sum(t > start for t, _ in col.points) >= args.samples, 10.0)
            fresh = [x for t, x in col.points if t > start]
            if not got:
                print(f"pose {number:02d}: stereo saw the target {len(fresh)} times, {args.samples} needed: skipped")
                continue
            cam.append(np.median(np.array(fresh[:args.samples]), axis=0))
            base.append(tool_point(arm, col.q, offset))
            used.append(number)
            print(f"pose {number:02d}: camera {np.round(cam[-1], 4).tolist()} m, base {np.round(base[-1], 4).tolist()} m")
    finally:
        frame = col.frame
        col.close()
    if len(cam) < 12:
        print(f"only {len(cam)} poses measured: at least 12 are needed", file=sys.stderr)
        return 1
    cam_a, base_a = np.array(cam), np.array(base)
    fits = {"rigid": fit_rigid(cam_a, base_a), "similarity": fit_similarity(cam_a, base_a)}
    for name, fit in fits.items():
        table = residual_table(fit, cam_a, base_a)
        print(f"\n{name} fit (scale {fit.scale:.4f}), poses {used}:")
        print(format_table(table, unit="mm", factor=1000.0, decimals=2))
    chosen = fits[args.model]
    save_fit(args.output, chosen, "base_link", frame or "left_camera_optical_frame",
             residual_table(chosen, cam_a, base_a))
    print(f"\nwrote the {args.model} fit to {args.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
