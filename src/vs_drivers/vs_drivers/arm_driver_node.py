"""Joint-velocity driver of the arm carrying the Stereo IBVS rig: the same topics whatever the backend.

``arm.model`` (``pa10``, the seed's 7-joint Mitsubishi PA-10, or ``hp3jc``, the 6-joint Motoman) sets
the defaults of ``joints.names`` and of the limits below to that arm's (vs_control.serial_arm.make_arm);
set ``joints.*`` as well for tighter soft limits.

In:  ``joint_velocity_cmd`` (sensor_msgs/JointState: ``name`` and ``velocity`` per joint, rad/s, any
     order; the stamp is that of the camera frame the command answers), ``e_stop`` (std_msgs/Bool,
     latched: true stops and latches, false releases).
Out: ``joint_states`` (name, position, velocity, at ``publish_rate``), ``/diagnostics`` (each second:
     level, message, the counters and the last error).

The driver owns safety (vs_drivers.command_guard), as the Pioneer driver does: a command that is
stale, not finite, names joints other than exactly ``joints.names`` or lacks a velocity per name is
refused and answered with zero velocities, stamped with the command's stamp (a lockstep simulator
waits for an answer to every frame); so is every command before the backend has reported a joint
state, and every command while that state is not finite or puts a joint outside the range the arm
can be in (the model's, or the configured one if wider, plus ``ENCODER_TOLERANCE``). Speeds over
``joints.velocity_max`` (up to command_guard.MAX_OVERSPEED times it: beyond, the command is refused) scale the
whole vector down by one factor, keeping the direction of the end-effector motion; a joint within
``joints.limit_margin`` of a position limit may only move away from it (``limit_stops`` counts the
commands that had a joint stopped). No fresh command within ``watchdog_timeout`` stops the arm; an
emergency stop holds it stopped until released and a fresh command arrives. An arm that falls silent
(no joint state and no /clock for ``backend_timeout`` s of wall time, default 1.0) is stopped within
a control period of wall time: a stopped or dead simulator stops /clock too, so no watchdog on
simulated time would (vs_drivers.guarded_driver); it moves again on a fresh command once it reports
again.

``backend:=sim`` drives the pybullet arm over sim/joint_velocity and reads sim/joint_states; a
hardware backend for a real arm is a vs_drivers.hardware_interface.HardwareInterface as :class:`SimBackend`
is, written velocities (rad/s in the configured joint order) and read :class:`ArmState`.
"""
from __future__ import annotations

import math
from typing import NamedTuple, Sequence

from vs_common.diagnostics import DIAGNOSTICS_TOPIC, diagnostic_array
from vs_runtime.interfaces import DiagnosticArray, JointState
from vs_common.params_util import declare_params
from vs_runtime.ros import Node, run_node
from vs_control.serial_arm import SerialArm, make_arm
from vs_drivers.command_guard import CommandGuard, SilenceWatch
from vs_drivers.guarded_driver import BACKEND_TIMEOUT_S, GuardedDriver, hear_clock
from vs_drivers.hardware_interface import HardwareInterface, Stamp

ARM_MODEL_DEFAULT = "pa10"  # the seed's arm
ENCODER_TOLERANCE = 0.05  # rad past the arm's range that its encoders may still read


def arm_defaults(arm: SerialArm) -> dict:
    """The driver's parameters and their defaults for ``arm``: its joint names, published speeds and ranges."""
    return {
        "backend": "sim",
        "watchdog_timeout": 0.5,  # s without a fresh command before the arm is stopped
        "max_command_age": 0.3,  # s, command stamp to arrival
        "backend_timeout": BACKEND_TIMEOUT_S,  # wall s without a joint state from the arm: it is held
        "publish_rate": 50.0,  # Hz: watchdog, joint_states
        "base_frame": "base_link",  # the arm's, in the headers of its joint states and commands
        "joints.names": list(arm.joint_names),
        # The arm's published speeds (rad/s) and range (rad) per joint, in the order of joints.names.
        "joints.velocity_max": [float(v) for v in arm.qd_max],
        "joints.position_min": [float(v) for v in arm.qlim[:, 0]],
        "joints.position_max": [float(v) for v in arm.qlim[:, 1]],
        "joints.limit_margin": 0.05,  # rad: closer than this to a limit, a joint only moves away from it
    }


DEFAULTS = {"arm.model": ARM_MODEL_DEFAULT, **arm_defaults(make_arm(ARM_MODEL_DEFAULT))}


class ArmState(NamedTuple):
    """Joint positions (rad) and velocities (rad/s) in the configured joint order."""

    position: list[float]
    velocity: list[float]


class JointLimits(NamedTuple):
    names: list[str]
    velocity_max: list[float]
    position_min: list[float]
    position_max: list[float]
    margin: float

    @classmethod
    def from_params(cls, p: dict) -> "JointLimits":
        names = list(p["joints.names"])
        if not names or len(set(names)) != len(names):
            raise ValueError(f"joints.names must be distinct joint names, got {names}")
        vectors = [[float(v) for v in p[f"joints.{key}"]] for key in ("velocity_max", "position_min", "position_max")]
        for key, values in zip(("velocity_max", "position_min", "position_max"), vectors):
            if len(values) != len(names) or not all(math.isfinite(v) for v in values):
                raise ValueError(f"joints.{key} must be {len(names)} finite numbers, one per joint of "
                                 f"{names}, got {p[f'joints.{key}']}")
        speeds, lows, highs = vectors
        if any(v <= 0 for v in speeds):
            raise ValueError(f"joints.velocity_max must be positive, got {speeds}")
        margin = float(p["joints.limit_margin"])
        if not margin >= 0:
            raise ValueError(f"joints.limit_margin must be >= 0 rad, got {margin}")
        if any(hi - lo <= 2 * margin for lo, hi in zip(lows, highs)):
            # else a joint between both margins could move neither way
            raise ValueError(f"joints.position_min must be below joints.position_max by more than twice "
                             f"joints.limit_margin ({margin} rad), got {lows} and {highs}")
        return cls(names, speeds, lows, highs, margin)


class SimBackend(HardwareInterface[Sequence[float], ArmState]):
    """The pybullet arm behind topics: sim/joint_velocity out, sim/joint_states (the encoders) in.

    ``read()`` is None while the arm has not reported, after a malformed joint state, or while the
    simulator has sent neither a joint state nor /clock (which it repeats while it waits in lockstep)
    for ``timeout_s`` of wall time.
    """

    def __init__(self, node, names: Sequence[str], timeout_s: float, frame: str) -> None:
        self._names, self._frame = list(names), frame
        self.link = SilenceWatch(timeout_s, "the simulator (sim/joint_states, /clock)")
        hear_clock(node, self.link)
        self._pub = node.create_publisher(JointState, "sim/joint_velocity", 10)
        self.publishers = (self._pub,)  # what carries a stop (GuardedDriver waits for it on exit)
        node.create_subscription(JointState, "sim/joint_states", self._on_joint_states, 10)
        self._state: ArmState | None = None

    def write(self, velocities: Sequence[float], stamp: Stamp) -> None:
        msg = JointState(name=self._names, position=[], velocity=[float(v) for v in velocities], effort=[])
        msg.header.stamp, msg.header.frame_id = stamp, self._frame
        self._pub.publish(msg)

    def stop(self, stamp: Stamp) -> None:
        self.write([0.0] * len(self._names), stamp)

    def read(self) -> ArmState | None:
        return None if self.link.silence() else self._state

    def silence(self) -> str:
        return self.link.silence()

    def close(self) -> None:
        """Nothing to release: the topics go with the node."""

    def _on_joint_states(self, msg) -> None:
        names = list(msg.name)
        if len(msg.position) != len(names) or len(set(names)) != len(names) or \
                (len(msg.velocity) and len(msg.velocity) != len(names)):
            # which value is whose cannot be told: where the arm is, is unknown until a well-formed state
            self._state = None
            return
        pos, vel = dict(zip(names, msg.position)), dict(zip(names, msg.velocity))
        if all(n in pos for n in self._names):
            self._state = ArmState([pos[n] for n in self._names], [vel.get(n, 0.0) for n in self._names])
            self.link.heard()


class ArmDriver(GuardedDriver, Node):
    held = "the arm"

    def __init__(self) -> None:
        super().__init__("arm_driver")
        # the model first: the other parameters' defaults are its joints and limits
        model = self.declare_parameter("arm.model", ARM_MODEL_DEFAULT).value
        self.arm = make_arm(model)  # ValueError naming the known models
        self.p = {"arm.model": model, **declare_params(self, arm_defaults(self.arm))}
        self.joints = JointLimits.from_params(self.p)
        if len(self.joints.names) != self.arm.n:
            raise ValueError(f"joints.names must name the {self.arm.n} joints of arm.model {model!r} "
                             f"({list(self.arm.joint_names)}), got {self.joints.names}")
        # where a joint can be at all: the model's range or the configured one, whichever is wider, and a
        # little more (an encoder reads past a hard stop); a state outside it is a fault, not a position
        self.readable = ([min(lo, m) - ENCODER_TOLERANCE for lo, m in zip(self.joints.position_min, self.arm.qlim[:, 0])],
                         [max(hi, m) + ENCODER_TOLERANCE for hi, m in zip(self.joints.position_max, self.arm.qlim[:, 1])])
        self.guard = CommandGuard(self.p["watchdog_timeout"], self.p["max_command_age"], self.get_logger(), "the arm",
                                  extra_counts=("limit_stops",))
        self.backend = self._make_backend(self.p["backend"])
        self.arm_reported = False  # whether the arm has ever reported a joint state: why a command is refused
        self.joints_pub = self.create_publisher(JointState, "joint_states", 10)
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        self.create_subscription(JointState, "joint_velocity_cmd", self.on_command, 10)
        self.start_loops()
        self.get_logger().info(f"backend {self.p['backend']}, arm {self.arm.name}, joints {self.joints.names}, "
                               f"watchdog {self.p['watchdog_timeout']} s")

    def _make_backend(self, kind: str) -> HardwareInterface[Sequence[float], ArmState]:
        if kind == "sim":
            return SimBackend(self, self.joints.names, self.p["backend_timeout"], self.p["base_frame"])
        raise ValueError(f"backend must be 'sim' (the only arm backend so far), got {kind!r}")

    # -- commands -----------------------------------------------------------------------------
    def on_command(self, msg: JointState) -> None:
        velocities = self._checked(msg)
        self.guard.call(lambda: self.backend.write(velocities, msg.header.stamp))

    def _checked(self, msg: JointState) -> list[float]:
        """The velocities to send for ``msg`` in the configured order: zeros unless it is safe to move."""
        names, rates = list(msg.name), list(msg.velocity)
        zeros = [0.0] * len(self.joints.names)
        if sorted(names) != sorted(self.joints.names):
            self.guard.refuse(f"joint_velocity_cmd names {names}, expected {self.joints.names} in any order")
            return zeros
        if len(rates) != len(names):
            self.guard.refuse(f"joint_velocity_cmd has {len(rates)} velocities for the {len(names)} joints {names}")
            return zeros
        state = self._read()
        if state is None:
            self.guard.refuse(f"joint_velocity_cmd while the arm does not report a joint state: "
                              f"{self.backend.silence() or 'its last one was malformed'}" if self.arm_reported else
                              "joint_velocity_cmd before the arm reported a joint state")
            return zeros
        if not all(math.isfinite(q) for q in state.position):
            # a NaN position passes every limit comparison (all are False): where the arm is, is unknown
            self.guard.refuse(f"the arm's joint state is not finite: {list(state.position)}")
            return zeros
        outside = [n for n, q, lo, hi in zip(self.joints.names, state.position, *self.readable) if not lo <= q <= hi]
        if outside:
            # an encoder fault (1e308 rad): "away from the limit" means nothing there, where the arm is, is unknown
            self.guard.refuse(f"the arm's joint state puts {outside} outside the range the arm can be in: "
                              f"{list(state.position)}")
            return zeros
        by_name = dict(zip(names, rates))
        values = [by_name[n] for n in self.joints.names]
        if not self.guard.accept(self.get_clock().now().nanoseconds, msg.header.stamp,
                                 values, "joint_velocity_cmd", self.joints.velocity_max):
            return zeros
        return self._away_from_limits(self.guard.limit(values, self.joints.velocity_max), state.position)

    def _away_from_limits(self, values: list[float], position: list[float]) -> list[float]:
        j = self.joints
        stopped = [n for n, v, q, lo, hi in zip(j.names, values, position, j.position_min, j.position_max)
                   if (v < 0 and q <= lo + j.margin) or (v > 0 and q >= hi - j.margin)]
        if not stopped:
            return values
        self.guard.counts["limit_stops"] += 1
        self.get_logger().warning(f"joints {stopped} within {j.margin} rad of a limit: not moved towards it",
                                  throttle_duration_sec=2.0)
        return [0.0 if n in stopped else v for n, v in zip(j.names, values)]

    def _read(self) -> ArmState | None:
        state = self.backend.read()
        self.arm_reported = self.arm_reported or state is not None
        return state

    # -- periodic -----------------------------------------------------------------------------
    def tick(self) -> None:
        now = self.get_clock().now()
        self.hold_if_tripped(now.nanoseconds)
        state = self._read()
        if state is None:
            return
        msg = JointState(name=self.joints.names, position=list(state.position), velocity=list(state.velocity),
                         effort=[])
        # joint coordinates have no frame; the header names the arm they belong to
        msg.header.stamp, msg.header.frame_id = now.to_msg(), self.p["base_frame"]
        self.joints_pub.publish(msg)

    def report(self) -> None:
        level, message = self.guard.status()
        # the limits it enforces, so that a recording says how close the arm came to them
        values = {**self.guard.counts, "last_error": self.guard.last_error, "arm": self.p["arm.model"],
                  "position_min": " ".join(f"{v:.6f}" for v in self.joints.position_min),
                  "position_max": " ".join(f"{v:.6f}" for v in self.joints.position_max)}
        self.diag_pub.publish(diagnostic_array(self.get_clock().now().to_msg(), f"{self.get_name()}: arm", level,
                                               message, values, hardware_id=self.p["backend"]))


def main(args: list[str] | None = None) -> int:
    return run_node(ArmDriver, args)


if __name__ == "__main__":
    raise SystemExit(main())
