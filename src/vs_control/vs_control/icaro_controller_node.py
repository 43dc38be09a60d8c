"""The I.Ca.Ro. torque loop as a node of its own (``torque_loop.host:=driver``): the second design, kept to be
measured against the loop inside the simulator (bench/bench_icaro_torque_loop.py).

In:  ``joint_states`` (icaro_driver's), ``target/point`` (PBVS: t_B from p4p_pose) or ``features`` (IBVS,
     and the lost pattern for both).
Out: ``effort_cmd`` (sensor_msgs/JointState effort, N) every ``control.rate`` tick of the node's clock,
     stamped with the vision sample the forces answer; ``/diagnostics`` every second.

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
from vs_common.stamps import stamp_ns
from vs_control.icaro import JOINT_NAMES
from vs_control.icaro_torque_loop import TorqueLoop
from vs_runtime.interfaces import DiagnosticArray, JointState, PointStamped, PolygonStamped
from vs_runtime.ros import Node, Time, run_node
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
        self.state: tuple[np.ndarray, np.ndarray] | None = None
        self.counts = {"ticks": 0, "commands": 0, "vision": 0, "vision_refused": 0, "joint_states_refused": 0}
        self.pub = self.create_publisher(JointState, "effort_cmd", 10)
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        self.create_subscription(JointState, "joint_states", self.on_joint_states, 10)
        self.create_subscription(PolygonStamped, "features", self.on_features, 10)
        if self.loop.law == "pbvs":
            self.create_subscription(PointStamped, "target/point",
                                     lambda m: self.take(m.header.stamp, [m.point.x, m.point.y, m.point.z]), 10)
        self.create_timer(1.0 / float(p["control.rate"]), self.tick)
        self.create_timer(1.0, self.report)
        self.get_logger().info(f"torque loop: {self.loop.law} at {p['control.rate']:g} Hz, vision delay "
                               f"{self.loop.delay} s, max age {self.loop.max_age} s")

    def on_joint_states(self, msg: JointState) -> None:
        by_name = {n: i for i, n in enumerate(msg.name)}
        try:
            index = [by_name[n] for n in JOINT_NAMES]
            q = np.array([msg.position[i] for i in index], float)
            qd = np.array([msg.velocity[i] for i in index], float)
        except (KeyError, IndexError):
            self.counts["joint_states_refused"] += 1
            self.state = None  # where the robot is cannot be told: hold
            return
        self.state = (q, qd) if np.all(np.isfinite(q)) and np.all(np.isfinite(qd)) else None

    def on_features(self, msg: PolygonStamped) -> None:
        points = [(pt.x, pt.y) for pt in msg.polygon.points]
        if len(points) != 4:
            self.take(msg.header.stamp, None)
        elif self.loop.law == "ibvs":
            self.take(msg.header.stamp, points)

    def take(self, stamp, value) -> None:
        t = stamp_ns(stamp) * 1e-9
        try:
            self.loop.vision(t, value)
            self.counts["vision"] += 1
        except ValueError as exc:
            self.counts["vision_refused"] += 1
            self.loop.vision(t, None)
            self.get_logger().error(f"vision sample refused: {exc}", throttle_duration_sec=1.0)

    def tick(self) -> None:
        self.counts["ticks"] += 1
        if self.state is None:
            return
        command = self.loop.step(self.get_clock().now().nanoseconds * 1e-9, *self.state)
        if command.reason:
            return
        msg = JointState(name=list(JOINT_NAMES), position=[], velocity=[], effort=[float(v) for v in command.torque])
        msg.header.stamp = Time(nanoseconds=int(round(self.loop.stamp * 1e9))).to_msg()
        self.pub.publish(msg)
        self.counts["commands"] += 1

    def report(self) -> None:
        now = self.get_clock().now()
        reason = "no joint states" if self.state is None else self.loop.hold_reason(now.nanoseconds * 1e-9)
        self.diag_pub.publish(diagnostic_array(now.to_msg(), f"{self.get_name()}: torque loop", WARN if reason else OK,
                                               reason or "servoing", dict(self.counts, law=self.loop.law)))


def main(args: list[str] | None = None) -> int:
    return run_node(IcaroController, args)


if __name__ == "__main__":
    raise SystemExit(main())
