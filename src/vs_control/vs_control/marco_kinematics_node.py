"""MARCO robot-level controller: (v, w1, w2, w3) for the base (cmd_vel) and the neck (pan_tilt/cmd).

``control.law``:
- ``two_stage``, the seed's (section 4): T = -lambda L+ e comes from the ibvs node on camera_twist,
  and (v, w1, w2, w3) = J+(pan, tilt) T.
- ``composite`` (default): from the features themselves, q' = -lambda (L J)+ e, the least-squares
  joint motion in feature space (ViSP's L cVe eJe). The two-stage law answers the error the robot
  cannot realise (noise, biases of the measured centres) ~100x more strongly and settles short of the
  goal in the simulated graph; this one converges.
The composite law's ``control.axis_gains`` fade to ones below ``control.axis_gains_fade`` px of error
(``marco_kinematics.faded_axis_gains``): they steer the base's heading on the way in, and near the goal the
plain law does not amplify image noise along base yaw against pan.
Either way the command is scaled uniformly into the velocity limits (it keeps its direction), and
its change is scaled uniformly into what the base can follow in the time since the last command
(``limits.v_accel_max``, ``limits.w_accel_max``; the head follows at once): from the rates that ``odom``
and ``joint_states`` report when both are fresh, brought up to now (``marco_kinematics.current_rates``: a
report is up to the driver's period old), else from the last command. Without that the head turns
at once and the base ramps up, and joints that must move in step drift apart: with ``control.axis_gains``
the target left the image within 1.5 s. From the last command alone is not enough: while a driver holds
the robot at start (until it knows the e-stop) the command runs ahead of the robot. A command carries the
stamp of the camera frame it answers. No fresh pan/tilt angles within the head's range (``limits.pan_*``,
``limits.tilt_*``), or no valid features: the null command, after which commands ramp up from rest again.
"""
from __future__ import annotations

import numpy as np

from vs_runtime.interfaces import JointState, Odometry, PolygonStamped, TwistStamped
from vs_common.stamps import age_problem, stamp_ns
from vs_common.params_util import declare_params
from vs_runtime.ros import Node, run_node
from vs_control.feature_servo import PARAMETERS as SERVO_PARAMETERS, FeatureServo
from vs_control.joint_mapping import limit_change
from vs_control.marco_kinematics import MarcoKinematics, MarcoParams, current_rates, faded_axis_gains

LAWS = ("composite", "two_stage")
ANGLE_TOLERANCE = 0.1  # rad beyond the head's range that its encoders may still read (overshoot at a stop)
# s without a command after which the base may be at rest (half the drivers' default watchdog, several
# camera frames): the ramp then starts from rest; odometry older than this is not the base's speed now
REST_AFTER = 0.25
# a camera_twist component beyond this many times the robot's largest speed limit is a fault, refused
# (the drivers' rule for commands, vs_drivers.command_guard.MAX_OVERSPEED)
TWIST_OVERSPEED = 10.0
# declared under either law; the composite law's FeatureServo declares the servo's (feature_servo.PARAMETERS)
LAW_PARAMETERS = {"control.law": "composite", "max_joint_state_age": 0.5, "base_frame": "base_link"}
# the composite law's own: the largest feature error (px) below which control.axis_gains fade to ones
# (vs_control.marco_kinematics.faded_axis_gains; 0: they never fade)
COMPOSITE_PARAMETERS = {"control.axis_gains_fade": 0.0}
PARAMETERS = {**MarcoParams.parameter_defaults(), **LAW_PARAMETERS, **COMPOSITE_PARAMETERS, **SERVO_PARAMETERS}


class MarcoKinematicsNode(Node):
    def __init__(self) -> None:
        super().__init__("marco_kinematics")
        self.kin = MarcoKinematics(MarcoParams.from_parameters(declare_params(self, MarcoParams.parameter_defaults())))
        p = declare_params(self, LAW_PARAMETERS)
        self.law = p["control.law"]
        if self.law not in LAWS:
            raise ValueError(f"control.law must be one of {LAWS}, got {self.law!r}")
        self.max_age_ns = int(p["max_joint_state_age"] * 1e9)
        self.base_frame = p["base_frame"]
        self.pan_tilt: tuple[float, float] | None = None
        self.pan_tilt_time = 0
        # what the robot was last told, and when (node clock): the ramp starts from it
        self.last_command = np.zeros(4)
        self.last_command_time: int | None = None
        self.base_speed: tuple[float, float] | None = None  # (v, w) on odom, and when it came (node clock)
        self.base_speed_time = 0
        self.head_rates: tuple[float, float] | None = None  # (pan, tilt) rates on joint_states, with pan_tilt
        self.base_report_time = self.head_report_time = 0  # when odom's, joint_states' rates were taken
        self.cmd_pub = self.create_publisher(TwistStamped, "cmd_vel", 10)
        self.head_pub = self.create_publisher(JointState, "pan_tilt/cmd", 10)
        self.create_subscription(JointState, "joint_states", self.on_joints, 10)
        self.create_subscription(Odometry, "odom", self.on_odom, 10)
        if self.law == "composite":
            self.servo = FeatureServo(self)
            self.fade = float(declare_params(self, COMPOSITE_PARAMETERS)["control.axis_gains_fade"])
            # checked now, so that a bad value stops the node at start, not every frame
            faded_axis_gains(self.servo.axis_gains, np.zeros(1), self.fade)
            self.create_subscription(PolygonStamped, "features", self.on_features, 10)
            self.get_logger().info(f"composite law q' = -lambda (L J)+ e: {self.servo.describe()}, axis gains fade "
                                   f"below {self.fade:g} px")
        else:
            self.create_subscription(TwistStamped, "camera_twist", self.on_twist, 10)
            self.get_logger().info("two-stage law q' = J+ T on camera_twist")

    def on_joints(self, msg: JointState) -> None:
        names = list(msg.name)
        if "pan" not in names or "tilt" not in names:
            return  # another device's joints
        if len(msg.position) != len(names) or len(set(names)) != len(names):
            # which value is whose cannot be told: a malformed message, not a reading
            self.pan_tilt = None
            self.get_logger().error(f"refused joint_states: {len(msg.position)} positions for the names {names}",
                                    throttle_duration_sec=2.0)
            return
        angles = dict(zip(names, msg.position))
        pan, tilt = float(angles["pan"]), float(angles["tilt"])
        p = self.kin.params
        # NaN, or a head far outside its range: the encoders are wrong, and so would be J(pan, tilt). The
        # angles before are no better (the fault may have begun earlier): none is used until a good one comes.
        if not (p.pan_min - ANGLE_TOLERANCE <= pan <= p.pan_max + ANGLE_TOLERANCE
                and p.tilt_min - ANGLE_TOLERANCE <= tilt <= p.tilt_max + ANGLE_TOLERANCE):
            self.pan_tilt = None
            self.get_logger().error(f"refused joint_states: pan {pan}, tilt {tilt} rad is not a head angle within "
                                    f"the range (+-{ANGLE_TOLERANCE} rad)", throttle_duration_sec=2.0)
            return
        self.pan_tilt = (pan, tilt)
        self.pan_tilt_time = self.get_clock().now().nanoseconds
        self.head_report_time = self._report_time(msg.header.stamp, self.pan_tilt_time)
        rates = dict(zip(names, msg.velocity)) if len(msg.velocity) == len(names) else {}
        head_rates = (float(rates.get("pan", np.nan)), float(rates.get("tilt", np.nan)))
        self.head_rates = head_rates if np.all(np.isfinite(head_rates)) else None

    def on_odom(self, msg: Odometry) -> None:
        v, w = float(msg.twist.twist.linear.x), float(msg.twist.twist.angular.z)
        if not (np.isfinite(v) and np.isfinite(w)):
            self.base_speed = None  # odometry gone wrong: the ramp falls back to the last command
            self.get_logger().error(f"refused odom: base speed v {v}, w {w}", throttle_duration_sec=2.0)
            return
        self.base_speed, self.base_speed_time = (v, w), self.get_clock().now().nanoseconds
        self.base_report_time = self._report_time(msg.header.stamp, self.base_speed_time)

    @staticmethod
    def _report_time(stamp, received: int) -> int:
        """When a driver's report was taken: its stamp, unless malformed or after its arrival (then the
        arrival). The ramp needs it: in the graph reports came 0-50 ms after their stamps."""
        try:
            return min(stamp_ns(stamp), received)
        except ValueError:
            return received

    def _joints_fresh(self) -> bool:
        if self.pan_tilt is None or self.get_clock().now().nanoseconds - self.pan_tilt_time > self.max_age_ns:
            self.get_logger().warning("null command: no fresh pan/tilt angles on joint_states",
                                      throttle_duration_sec=2.0)
            return False
        return True

    def on_features(self, msg: PolygonStamped) -> None:
        reason = self.servo.update(msg)
        if reason:
            self.get_logger().warning(f"null command: {reason}", throttle_duration_sec=2.0)
            self._publish(msg.header.stamp, None)
        elif self._joints_fresh():
            task = self.servo.task
            gains = faded_axis_gains(self.servo.axis_gains, task.error(), self.fade)
            q_dot = task.joint_velocity(self.kin.jacobian(*self.pan_tilt), axis_gains=gains).q_dot
            self._publish(msg.header.stamp, q_dot)
        else:
            self._publish(msg.header.stamp, None)

    def on_twist(self, msg: TwistStamped) -> None:
        t = msg.twist
        twist = np.array([t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z])
        # the composite law's checks of its features (FeatureServo.update), on the twist that answers them
        max_age = int(SERVO_PARAMETERS["control.max_feature_age"] * 1e9)
        fastest = TWIST_OVERSPEED * float(np.max(self.kin.params.velocity_limits))
        reason = None
        try:
            age = self.get_clock().now().nanoseconds - stamp_ns(msg.header.stamp)
        except ValueError as exc:
            reason = f"camera_twist has a malformed stamp: {exc}"
        else:
            if not np.all(np.isfinite(twist)):
                reason = "camera_twist is not finite"
            elif np.max(np.abs(twist)) > fastest:
                # scaled into the limits, 1e30 would drive at full speed: no law asks that, a fault does
                reason = f"camera_twist asks more than {fastest:g} m/s or rad/s"
            else:
                reason = age_problem(age, max_age, "camera_twist is")
        if reason:
            self.get_logger().error(f"null command: {reason}: {twist.tolist()}", throttle_duration_sec=2.0)
            self._publish(msg.header.stamp, None)
        elif self._joints_fresh():
            self._publish(msg.header.stamp, self.kin.joint_velocities(twist, *self.pan_tilt))
        else:
            self._publish(msg.header.stamp, None)

    def _ramped(self, q_dot: np.ndarray) -> np.ndarray:
        """``q_dot`` within the velocity limits, changed from the last command no faster than the base can follow."""
        q_dot = self.kin.scale_to_limits(q_dot)
        now = self.get_clock().now().nanoseconds
        # No last command, a clock gone back, or a gap after which the base may be at rest: start from rest
        dt = 0.0 if self.last_command_time is None else (now - self.last_command_time) / 1e9
        before = self.last_command
        if not 0.0 <= dt <= REST_AFTER:
            before, dt = np.zeros(4), min(max(dt, 0.0), REST_AFTER)
        measured = self._measured_rates(now, before)
        if measured is not None:
            before = measured
        q_dot = limit_change(q_dot, before, self.kin.params.acceleration_limits, dt)[0]
        self.last_command, self.last_command_time = q_dot, now
        return q_dot

    def _measured_rates(self, now: int, command: np.ndarray) -> np.ndarray | None:
        """(v, w1, w2, w3) now, from what odom and joint_states last reported and ``command`` since
        (:func:`~vs_control.marco_kinematics.current_rates`), within the limits (so that the command, between
        them and the law's, is within them too); None unless both reports are fresh. Both or neither: a head
        command that grows while the base is held still (and the base measured) runs ahead of it."""
        fresh = lambda t: 0 <= now - t <= REST_AFTER * 1e9  # noqa: E731
        if self.base_speed is None or self.head_rates is None or not (
                fresh(self.base_speed_time) and fresh(self.pan_tilt_time)):
            return None
        limits = self.kin.params.velocity_limits
        reported = np.clip([*self.base_speed, *self.head_rates], -limits, limits)
        since = now - self.last_command_time if self.last_command_time is not None else 0
        return current_rates(reported, (now - self.base_report_time) / 1e9, (now - self.head_report_time) / 1e9,
                             command, since / 1e9, self.kin.params)

    def _publish(self, stamp, q_dot: np.ndarray | None) -> None:
        """Send ``q_dot`` ramped, or the null command (``None``), which the robot obeys at once."""
        if q_dot is None:
            q_dot = np.zeros(4)
            self.last_command, self.last_command_time = q_dot, self.get_clock().now().nanoseconds
        else:
            q_dot = self._ramped(q_dot)
        head = JointState(name=["pan", "tilt"], position=[], velocity=[float(q_dot[2]), float(q_dot[3])], effort=[])
        head.header.stamp, head.header.frame_id = stamp, self.base_frame  # the robot the head is on
        self.head_pub.publish(head)
        cmd = TwistStamped()
        cmd.header.stamp, cmd.header.frame_id = stamp, self.base_frame
        cmd.twist.linear.x, cmd.twist.angular.z = float(q_dot[0]), float(q_dot[1])
        self.cmd_pub.publish(cmd)


def main(args: list[str] | None = None) -> int:
    return run_node(MarcoKinematicsNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
