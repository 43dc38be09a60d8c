"""Pioneer 2 + EVI pan/tilt driver (Saphira-style client): the same topics whatever the backend.

In:  ``cmd_vel`` (TwistStamped: linear.x, angular.z), ``pan_tilt/cmd`` (JointState velocities of
     pan and tilt), ``e_stop`` (std_msgs/Bool, latched: true stops and latches, false releases).
Out: ``odom`` (nav_msgs/Odometry, ``odom_frame`` -> ``base_frame``), the same transform on ``/tf``
     (``publish_tf``, as diff_drive_controller's ``enable_odom_tf``: REP 105's odom -> base_link),
     ``joint_states`` (pan, tilt; vs_drivers.robot_state turns them into TF), ``/diagnostics``.

``backend:=sim`` drives the pybullet model over topics; ``backend:=hardware`` speaks ARCOS to the
base and VISCA to the camera over serial ports. The driver owns safety either way
(vs_drivers.command_guard): a command older than ``max_command_age`` or not finite is refused;
commands are clamped to the limits; no fresh command within ``watchdog_timeout`` stops base and
neck; an emergency stop holds them stopped until released and a fresh command arrives. Until it
knows the e-stop state (``e_stop.wait``, ``e_stop.required``: vs_drivers.guarded_driver) it holds
them too, so that a restart under a latched e-stop never moves. The head is commanded a short way
ahead (``head.horizon``, vs_drivers.pioneer_hardware), so that it stops by itself if the driver
dies, as the base does on its own watchdog. A robot that does not report its state is not moved:
commands are refused until it has, and once it falls silent (no sim/odom, sim/joint_states or
/clock for ``backend_timeout`` s of wall time, default 1.0; the hardware backend loses its link after
as long without a SIP) base and neck get a stop within a control period of wall time, whatever /clock does
(vs_drivers.guarded_driver), and move again on a fresh command once it reports again.
"""
from __future__ import annotations

import math

from vs_common.diagnostics import DIAGNOSTICS_TOPIC, diagnostic_array
from vs_common.tf import TransformBroadcaster
from vs_runtime.interfaces import DiagnosticArray, JointState, Odometry, TransformStamped, TwistStamped
from vs_common.params_util import declare_params
from vs_runtime.ros import Node, Time, run_node
from vs_control.marco_kinematics import MarcoParams
from vs_drivers.command_guard import CommandGuard
from vs_drivers.guarded_driver import BACKEND_TIMEOUT_S, GuardedDriver
from vs_drivers.hardware_interface import HardwareInterface
from vs_drivers.pioneer_backend import BaseCommand, HeadCommand, PioneerCommand, PioneerState, SimBackend

DEFAULTS = {
    "backend": "sim",
    "watchdog_timeout": 0.5,
    "max_command_age": 0.3,
    "backend_timeout": BACKEND_TIMEOUT_S,  # wall s without a word from the simulator: the robot is held
    "publish_rate": 20.0,
    "odom_frame": "odom",
    "base_frame": "base_link",
    "publish_tf": True,  # odom -> base_frame on /tf; false where another node (an EKF) publishes it
    # hardware backend (vs_drivers.pioneer_hardware)
    "base.port": "/dev/ttyS0",
    "base.baud": 9600,
    "head.port": "/dev/ttyS1",
    "head.baud": 9600,
    "head.horizon": 0.3,  # s of head motion commanded ahead: the drift if the driver dies
    "serial_timeout": 0.5,
}


class PioneerDriver(GuardedDriver, Node):
    held = "the robot"

    def __init__(self) -> None:
        super().__init__("pioneer_driver")
        self.p = declare_params(self, DEFAULTS)
        self.limits = MarcoParams.from_parameters(declare_params(self, MarcoParams.parameter_defaults()))
        self.guard = CommandGuard(self.p["watchdog_timeout"], self.p["max_command_age"], self.get_logger(),
                                  "base and neck")
        self.backend = self._make_backend(self.p["backend"])
        self.odom_pub = self.create_publisher(Odometry, "odom", 10)
        self.joints_pub = self.create_publisher(JointState, "joint_states", 10)
        self.tf = TransformBroadcaster(self) if self.p["publish_tf"] else None
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        self.create_subscription(TwistStamped, "cmd_vel", self.on_cmd_vel, 10)
        self.create_subscription(JointState, "pan_tilt/cmd", self.on_head_cmd, 10)
        self.start_loops()
        self.get_logger().info(f"backend {self.p['backend']}, watchdog {self.p['watchdog_timeout']} s")

    def _make_backend(self, kind: str) -> HardwareInterface[PioneerCommand, PioneerState]:
        if kind == "sim":
            return SimBackend(self, self.p["backend_timeout"], self.p["base_frame"])
        if kind == "hardware":
            from vs_drivers.pioneer_hardware import HardwareBackend

            return HardwareBackend(self.p, self.get_logger())
        raise ValueError(f"backend must be 'sim' or 'hardware', got {kind!r}")

    # -- commands -----------------------------------------------------------------------------
    def _checked(self, stamp, values: list[float], limits: list[float], what: str,
                 problem: str | None = None) -> list[float]:
        """``values`` each clamped to its limit, or zeros if refused (also beyond MAX_OVERSPEED times a limit;
        ``problem``: a reason the caller found) or under the e-stop."""
        now = self.get_clock().now().nanoseconds
        if problem is None and self.backend.read() is None:
            problem = "the robot does not report its state (not yet, or no longer)"
        if problem is not None:
            self.guard.refuse(f"{what}: {problem}")
            return [0.0] * len(values)
        if not self.guard.accept(now, stamp, values, what, limits):
            return [0.0] * len(values)
        # each axis alone, as the Pioneer always has: base and neck limits are independent
        return [self.guard.limit([v], [limit])[0] for v, limit in zip(values, limits)]

    def on_cmd_vel(self, msg: TwistStamped) -> None:
        t = msg.twist
        # a unicycle moves on two of the six, but NaN or 1e308 in the others is a corrupt message all the same:
        # all six are checked against the base's limits (linear against v_max, angular against w_max)
        lim = self.limits
        checked = self._checked(msg.header.stamp, [t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y,
                                                   t.angular.z],
                                [lim.v_max] * 3 + [lim.w_max] * 3, "cmd_vel")
        v, w = checked[0], checked[5]
        self.guard.call(lambda: self.backend.write(BaseCommand(v, w), msg.header.stamp))

    def on_head_cmd(self, msg: JointState) -> None:
        names, rates = list(msg.name), dict(zip(msg.name, msg.velocity))
        problem = None
        if sorted(names) != ["pan", "tilt"] or len(msg.velocity) != 2:
            problem = f"needs one velocity for each of pan and tilt, got names {names}, {len(msg.velocity)} velocities"
        pan, tilt = self._checked(msg.header.stamp, [rates.get("pan", math.nan), rates.get("tilt", math.nan)],
                                  [self.limits.pan_rate_max, self.limits.tilt_rate_max],
                                  f"pan_tilt/cmd {dict(rates)}", problem)
        self.guard.call(lambda: self.backend.write(HeadCommand(pan, tilt), msg.header.stamp))

    # -- periodic -----------------------------------------------------------------------------
    def tick(self) -> None:
        now = self.get_clock().now()
        self.hold_if_tripped(now.nanoseconds)
        state = self.backend.read()
        if state is None:
            return
        odom = Odometry(child_frame_id=self.p["base_frame"])
        odom.header.stamp, odom.header.frame_id = _measured(state.base_stamp_ns, now), self.p["odom_frame"]
        odom.pose.pose.position.x, odom.pose.pose.position.y = state.x, state.y
        odom.pose.pose.orientation.z, odom.pose.pose.orientation.w = math.sin(state.theta / 2), math.cos(state.theta / 2)
        odom.twist.twist.linear.x, odom.twist.twist.angular.z = state.v, state.w
        self.odom_pub.publish(odom)
        if self.tf is not None:
            tf = TransformStamped(header=odom.header, child_frame_id=odom.child_frame_id)
            position = odom.pose.pose.position
            tf.transform.translation.x, tf.transform.translation.y = position.x, position.y
            tf.transform.rotation = odom.pose.pose.orientation
            self.tf.send([tf])
        joints = JointState(name=["pan", "tilt"], position=[state.pan, state.tilt],
                            velocity=[state.pan_rate, state.tilt_rate], effort=[])
        # joint coordinates have no frame; the header names the robot they belong to
        joints.header.stamp, joints.header.frame_id = _measured(state.head_stamp_ns, now), self.p["base_frame"]
        self.joints_pub.publish(joints)

    def report(self) -> None:
        level, message = self.guard.status()
        values = {**self.guard.counts, **self.backend.faults()}
        self.diag_pub.publish(diagnostic_array(self.get_clock().now().to_msg(), f"{self.get_name()}: pioneer",
                                               level, message, values, hardware_id=self.p["backend"]))


def _measured(stamp_ns: int | None, now: Time):
    """A report's stamp: when it was measured, never later than ``now`` (a simulator's clock a little ahead
    of this node's is not data from the future), or ``now`` when the backend does not know."""
    return now.to_msg() if stamp_ns is None or stamp_ns > now.nanoseconds else Time(nanoseconds=stamp_ns).to_msg()


def main(args: list[str] | None = None) -> int:
    return run_node(PioneerDriver, args)


if __name__ == "__main__":
    raise SystemExit(main())
