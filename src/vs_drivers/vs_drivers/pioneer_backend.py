"""What the Pioneer driver node tells the robot below it and hears from it, and the backend that is the pybullet model.

A backend takes device-level commands and reports the robot's state through the drivers' one contract
(vs_drivers.hardware_interface); the driver node above it owns safety (watchdog, limits, emergency
stop, stale commands), whatever the backend is. The hardware backend (vs_drivers.pioneer_hardware)
speaks ARCOS to the base and VISCA to the camera head.

Base and head are two commands, not one: they come on two topics at their own rates, and a command to
one must leave the other as it was.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

from vs_common.stamps import stamp_ns
from vs_drivers.hardware_interface import HardwareInterface, Stamp


@dataclass
class PioneerState:
    """Odometry of the base (m, rad, m/s, rad/s, odom frame) and the pan/tilt head (rad, rad/s).

    ``base_stamp_ns`` and ``head_stamp_ns``: when each was measured, on the node's clock, if the backend
    knows (the simulator stamps its reports); None: as of the read. A controller that brings the
    reported rates forward to now needs their true age: stamped with the driver's tick instead, they
    were up to a tick and a frame older than they said, and in the loaded graph base and pan swung.
    """

    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0
    v: float = 0.0
    w: float = 0.0
    pan: float = 0.0
    tilt: float = 0.0
    pan_rate: float = 0.0
    tilt_rate: float = 0.0
    base_stamp_ns: int | None = None
    head_stamp_ns: int | None = None


class BaseCommand(NamedTuple):
    """The unicycle's speeds: m/s forward, rad/s about z."""

    v: float
    w: float


class HeadCommand(NamedTuple):
    """The pan/tilt head's rates, rad/s."""

    pan_rate: float
    tilt_rate: float


PioneerCommand = BaseCommand | HeadCommand


class SimBackend(HardwareInterface[PioneerCommand, PioneerState]):
    """The pybullet model behind topics: sim/cmd_vel and sim/pan_tilt/cmd out, sim/odom and sim/joint_states in.

    Commands carry the robot's ``base_frame`` (the twist's frame, and the robot the head belongs to).

    ``read()`` is None until both have come, and again while the simulator has sent none of them nor
    /clock (which it repeats while it waits in lockstep) for ``timeout_s`` of wall time: it is stopped
    or dead, and vs_drivers.guarded_driver holds the robot.
    """

    def __init__(self, node, timeout_s: float, base_frame: str) -> None:
        from vs_drivers.command_guard import SilenceWatch
        from vs_drivers.guarded_driver import hear_clock
        from vs_runtime.interfaces import JointState, Odometry, TwistStamped

        self.link = SilenceWatch(timeout_s, "the simulator (sim/odom, sim/joint_states, /clock)")
        hear_clock(node, self.link)

        self._twist_type, self._joint_type = TwistStamped, JointState
        self._frame = base_frame
        self._base = node.create_publisher(TwistStamped, "sim/cmd_vel", 10)
        self._head = node.create_publisher(JointState, "sim/pan_tilt/cmd", 10)
        self.publishers = (self._base, self._head)  # what carries a stop (GuardedDriver waits for it on exit)
        node.create_subscription(Odometry, "sim/odom", self._on_odom, 10)
        node.create_subscription(JointState, "sim/joint_states", self._on_joints, 10)
        self._state = PioneerState()
        self._have_odom = self._have_joints = False

    def write(self, command: PioneerCommand, stamp: Stamp) -> None:
        if isinstance(command, BaseCommand):
            msg = self._twist_type()
            msg.header.stamp, msg.header.frame_id = stamp, self._frame
            msg.twist.linear.x, msg.twist.angular.z = float(command.v), float(command.w)
            self._base.publish(msg)
        else:
            msg = self._joint_type(name=["pan", "tilt"], position=[],
                                   velocity=[float(command.pan_rate), float(command.tilt_rate)], effort=[])
            msg.header.stamp, msg.header.frame_id = stamp, self._frame
            self._head.publish(msg)

    def stop(self, stamp: Stamp) -> None:
        self.write(BaseCommand(0.0, 0.0), stamp)
        self.write(HeadCommand(0.0, 0.0), stamp)

    def read(self) -> PioneerState | None:
        return self._state if (self._have_odom and self._have_joints and not self.link.silence()) else None

    def close(self) -> None:
        """Nothing to release: the topics go with the node."""

    def _on_odom(self, msg) -> None:
        import math

        q = msg.pose.pose.orientation
        s = self._state
        s.x, s.y = msg.pose.pose.position.x, msg.pose.pose.position.y
        s.theta = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
        s.v, s.w = msg.twist.twist.linear.x, msg.twist.twist.angular.z
        s.base_stamp_ns = _stamp_ns_or_none(msg.header.stamp)
        self._have_odom = True
        self.link.heard()

    def _on_joints(self, msg) -> None:
        pos = dict(zip(msg.name, msg.position))
        vel = dict(zip(msg.name, msg.velocity))
        if "pan" in pos and "tilt" in pos:
            s = self._state
            s.pan, s.tilt = pos["pan"], pos["tilt"]
            s.pan_rate, s.tilt_rate = vel.get("pan", 0.0), vel.get("tilt", 0.0)
            s.head_stamp_ns = _stamp_ns_or_none(msg.header.stamp)
            self._have_joints = True
            self.link.heard()


def _stamp_ns_or_none(stamp) -> int | None:
    """A report's stamp in ns, or None (taken as "now") when it is no time."""
    try:
        return stamp_ns(stamp)
    except ValueError:
        return None
