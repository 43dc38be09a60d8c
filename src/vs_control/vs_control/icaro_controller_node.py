"""The I.Ca.Ro. torque loop as a node of its own (``torque_loop.host:=driver``): the second design, kept to be
measured against the loop inside the simulator (bench/bench_icaro_torque_loop.py).

In:  ``joint_states`` (icaro_driver's), ``target/point`` (PBVS: t_B from p4p_pose) or ``features`` (IBVS,
     and the lost pattern for both), the latched ``move/goal`` (the task's choice of mode,
     vs_control.icaro_torque_loop.move_goal).
Out: ``effort_cmd`` (sensor_msgs/JointState effort, N) every ``control.rate`` tick of the node's clock,
     stamped with the vision sample the forces answer (while moving: with the tick's time);
     ``/diagnostics`` every second.

The e-stop is icaro_driver's, which stands between this node and the robot: it zeroes the forces and
brakes whatever comes on effort_cmd.

The law, the filter and the hold rules are vs_control.icaro_torque_loop's, as in the simulator. While the
loop holds, nothing is sent: icaro_driver's watchdog then zeroes the forces and engages the brakes
(``watchdog_timeout``), as it does for a controller that died.
"""
from __future__ import annotations

import numpy as np

from vs_common.config_files import config_dir
from vs_common.diagnostics import DIAGNOSTICS_TOPIC, OK, WARN, diagnostic_array
from vs_common.params_util import declare_params
from vs_common.stamps import age_problem, stamp_ns
from vs_control.icaro import JOINT_NAMES, read_joint_state
from vs_control.icaro_torque_loop import TorqueLoop, move_goal
from vs_runtime.interfaces import DiagnosticArray, JointState, PointStamped, PolygonStamped
from vs_runtime.ros import Node, Time, qos_profile_latched, run_node
from vs_runtime.rosargs import load_params_file

# the robot, camera and control parameters of config/icaro.yaml, and the IBVS goal taught in simulation
PARAMETERS = {**{k: v for f in ("icaro.yaml", "icaro_sim.yaml")
                 for k, v in load_params_file(config_dir() / f, "/icaro/icaro_controller").items()
                 if k != "use_sim_time"},  # the runtime's
              "vision.delay": 0.0}  # s from a sample's stamp to its use: 0 on hardware, where it is real


class IcaroController(Node):
    def __init__(self) -> None:
        super().__init__("icaro_controller")
        p = declare_params(self, PARAMETERS)
        self.loop = TorqueLoop.from_params(p)
        self.state: tuple[float, np.ndarray, np.ndarray] | None = None  # stamp s, q, q_dot
        self.counts = {"ticks": 0, "commands": 0, "vision": 0, "vision_refused": 0, "joint_states_refused": 0,
                       "move_goals_refused": 0}
        self.pub = self.create_publisher(JointState, "effort_cmd", 10)
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        self.create_subscription(JointState, "joint_states", self.on_joint_states, 10)
        self.create_subscription(PolygonStamped, "features", self.on_features, 10)
        if self.loop.law == "pbvs":
            self.create_subscription(PointStamped, "target/point",
                                     lambda m: self.take(m.header.stamp, [m.point.x, m.point.y, m.point.z]), 10)
        self.create_subscription(PointStamped, "move/goal", self.on_move_goal, qos_profile_latched)
        self.create_timer(1.0 / float(p["control.rate"]), self.tick)
        self.create_timer(1.0, self.report)
        self.get_logger().info(f"torque loop: {self.loop.law} at {p['control.rate']:g} Hz, vision delay "
                               f"{self.loop.delay} s, max age {self.loop.max_age} s")

    def on_joint_states(self, msg: JointState) -> None:
        try:
            stamp = stamp_ns(msg.header.stamp) * 1e-9
            q, qd, _ = read_joint_state(self.loop.robot, msg.name, msg.position, msg.velocity)
        except (ValueError, TypeError) as exc:
            self.counts["joint_states_refused"] += 1
            self.state = None  # where the robot is cannot be told: hold
            self.get_logger().error(f"joint state refused: {exc}", throttle_duration_sec=1.0)
            return
        self.state = (stamp, q, qd)

    def on_move_goal(self, msg: PointStamped) -> None:
        try:
            self.loop.set_move(move_goal(msg.header.frame_id, [msg.point.x, msg.point.y, msg.point.z]))
        except ValueError as exc:
            self.counts["move_goals_refused"] += 1
            self.get_logger().error(f"move/goal refused, mode kept ({self.loop.mode}): {exc}")
            return
        self.get_logger().info(f"torque loop: {self.loop.mode}")

    def on_features(self, msg: PolygonStamped) -> None:
        points = [(pt.x, pt.y) for pt in msg.polygon.points]
        if len(points) != 4:
            self.take(msg.header.stamp, None)
        elif self.loop.law == "ibvs":
            self.take(msg.header.stamp, points)

    def take(self, stamp, value) -> None:
        try:
            # the loop refuses what the camera cannot have seen, and a stamp too far ahead of this clock
            self.loop.vision(stamp_ns(stamp) * 1e-9, value, now=self.get_clock().now().nanoseconds * 1e-9)
            self.counts["vision"] += 1
        except (ValueError, TypeError) as exc:
            self.counts["vision_refused"] += 1
            self.get_logger().error(f"vision sample refused: {exc}", throttle_duration_sec=1.0)

    def state_problem(self, now: float) -> str:
        """Why the joint state cannot drive the loop now ("" if it can): none, or stamped further than
        vision.max_age from now, either way (one from the future would drive the loop until then)."""
        if self.state is None:
            return "no joint states"
        return age_problem(int(round((now - self.state[0]) * 1e9)), int(self.loop.max_age * 1e9),
                           "the joint state is") or ""

    def tick(self) -> None:
        self.counts["ticks"] += 1
        now = self.get_clock().now().nanoseconds * 1e-9
        if self.state_problem(now):
            return
        command = self.loop.step(now, *self.state[1:])
        if command.reason:
            return
        msg = JointState(name=list(JOINT_NAMES), position=[], velocity=[], effort=[float(v) for v in command.torque])
        msg.header.stamp = Time(nanoseconds=int(round(self.loop.stamp * 1e9))).to_msg()
        self.pub.publish(msg)
        self.counts["commands"] += 1

    def report(self) -> None:
        now = self.get_clock().now()
        reason = self.state_problem(now.nanoseconds * 1e-9) or self.loop.hold_reason(now.nanoseconds * 1e-9)
        self.diag_pub.publish(diagnostic_array(now.to_msg(), f"{self.get_name()}: torque loop", WARN if reason else OK,
                                               reason or "servoing", dict(self.counts, law=self.loop.law, mode=self.loop.mode)))


def main(args: list[str] | None = None) -> int:
    return run_node(IcaroController, args)


if __name__ == "__main__":
    raise SystemExit(main())
