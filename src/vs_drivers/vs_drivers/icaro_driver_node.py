"""I.Ca.Ro. torque driver (seed 002, section 2.1: the dSPACE board drives the linear modules, the brakes
and the gripper's valve): the same topics whatever the backend.

In:  ``effort_cmd`` (sensor_msgs/JointState: ``name`` and ``effort`` per carriage, N, any order; the
     stamp is that of the vision data the torque answers), ``gripper/cmd`` (std_msgs/Bool: true closes
     the valve), ``e_stop`` (std_msgs/Bool, latched: true brakes and latches, false releases).
Out: ``joint_states`` (carriage positions m, velocities m/s, the efforts applied N, at ``publish_rate``),
     ``gripper/state`` (std_msgs/Bool, latched: the valve as the robot reports it), ``/diagnostics``
     (each second: level, message, the counters, the link's refusals and the last error).

JointState rather than Float64MultiArray (ros2_control's forward effort controller): its names make the
order of the carriages explicit, and its stamp lets the driver refuse a stale torque, which a bare array
cannot say. The gripper is a topic, not a std_srvs/SetBool service: the embedded runtime has no services,
and ``ros2 topic pub`` drives it just the same.

Safety is the driver's (vs_drivers.command_guard, vs_drivers.guarded_driver), as for the other drivers.
A command that is stale (``max_command_age``, either way), not finite, more than MAX_OVERSPEED times
``joints.effort_max``, names joints other than exactly ``joints.names`` or lacks an effort per name,
comes while the robot does not report, or while it reports a carriage outside its stroke
(``joints.position_min`` .. ``joints.position_max``, give or take STROKE_MARGIN: an encoder fault), is
refused: the answer is zero torque with the brakes engaged, stamped with the command's stamp (a
lockstep simulator waits for an answer to every frame). Efforts over ``joints.effort_max`` are
saturated per carriage, as the drives themselves saturate (scaling the vector down instead would take
the gravity hold off the carriages within their limits). No fresh
command within ``watchdog_timeout``, a silent robot (``backend_timeout`` of wall time) or the e-stop:
zero torque and the brakes, until a fresh command. The gripper does not move while the e-stop holds
(nor before the e-stop state is known), and keeps its state under it: a gripper holding a part must
not drop it. A command stamped before the e-stop's release was sent under it, and is refused when it
is delivered after (a gripper command has no stamp: one delivered after the release is taken).

``backend:=sim``: sim/joint_effort (JointState, effort) and the latched sim/brakes and sim/gripper
(std_msgs/Bool) out, sim/joint_states in; the simulator is silent when neither its joint states nor
/clock come for ``backend_timeout``. ``backend:=hardware``: fixed-rate UDP frames with the real-time
board (vs_drivers.dspace_link; its emulator vs_drivers.dspace_emulator).
"""
from __future__ import annotations

import math
from typing import NamedTuple, Sequence

from vs_common.diagnostics import DIAGNOSTICS_TOPIC, diagnostic_array
from vs_common.params_util import declare_params
from vs_common.stamps import stamp_ns
from vs_control.icaro import JOINT_NAMES
from vs_drivers.command_guard import LOG_PERIOD, CommandGuard, SilenceWatch
from vs_drivers.dspace_link import BoardLink
from vs_drivers.guarded_driver import BACKEND_TIMEOUT_S, E_STOP_DEFAULTS, GuardedDriver, hear_clock
from vs_drivers.hardware_interface import HardwareInterface, Stamp
from vs_runtime.interfaces import Bool, DiagnosticArray, JointState
from vs_runtime.ros import Node, qos_profile_latched, run_node

BACKENDS = ("sim", "hardware")
# wall s without a reply taken before the board counts as silent: the command watchdog's default, 100
# frames at 1 kHz (the simulator's is the other drivers', as it repeats /clock only every 0.1 s while it
# waits in lockstep)
BOARD_TIMEOUT_S = 0.1
# m a carriage may read beyond its stroke's end (at the end stop, an encoder's offset); further off, the reading
# is a fault and where the robot is cannot be told
STROKE_MARGIN = 0.01


def backend_defaults(kind: str) -> dict:
    """The driver's parameters and their defaults with backend ``kind``."""
    return {
        "watchdog_timeout": 0.1,  # s without a fresh effort_cmd: zero torque, brakes
        "max_command_age": 0.1,  # s, command stamp to arrival, either way
        "backend_timeout": BACKEND_TIMEOUT_S if kind == "sim" else BOARD_TIMEOUT_S,
        "publish_rate": 100.0,  # Hz: watchdog, joint_states
        "base_frame": "base_link",  # the robot's, in the headers of its joint states
        "joints.names": list(JOINT_NAMES),
        "joints.effort_max": [600.0, 600.0, 600.0],  # N per carriage (robot.force_max of config/icaro.yaml)
        "joints.position_min": [0.0, 0.0, 0.0],  # m, the carriages' strokes (robot.q_min, q_max of config/icaro.yaml)
        "joints.position_max": [0.6, 0.6, 0.6],
        # hardware backend
        "board.host": "192.168.10.2",  # the board's address: set it
        "board.port": 9870,
        "board.rate": 1000.0,  # Hz of command frames: the seed's dSPACE loop
        # s from a command frame to its reply, beyond which the reply is stale: 20 frames, 2 ticks of joint_states
        "board.max_reply_age": 0.02,
    }


PARAMETERS = {"backend": "sim", **backend_defaults("sim"), **E_STOP_DEFAULTS}  # all the node declares


class IcaroState(NamedTuple):
    """The carriages in the configured joint order, and what the robot says of brakes and valve."""

    position: list[float]
    velocity: list[float]
    effort: list[float]  # applied
    valve_closed: bool | None  # None: not known (never commanded, in simulation)


class TorqueCommand(NamedTuple):
    """The carriages' efforts (N) in the configured joint order: the brakes come off to apply them."""

    efforts: Sequence[float]


class GripperCommand(NamedTuple):
    """The gripper's valve: on a topic of its own, it leaves the torque and the brakes as they are."""

    closed: bool


IcaroCommand = TorqueCommand | GripperCommand


def saturate(values: Sequence[float], limits: Sequence[float]) -> tuple[list[float], bool]:
    """Each value clipped to +-its limit; and whether any was."""
    out = [math.copysign(min(abs(v), lim), v) for v, lim in zip(values, limits)]
    return out, out != list(values)


class SimBackend(HardwareInterface[IcaroCommand, IcaroState]):
    """The pybullet platform behind topics; ``stop`` is zero torque with the brakes, as on the board."""

    def __init__(self, node, names: Sequence[str], timeout_s: float, frame: str) -> None:
        self._names, self._frame = list(names), frame
        self.link = SilenceWatch(timeout_s, "the simulator (sim/joint_states, /clock)")
        hear_clock(node, self.link)
        self._effort = node.create_publisher(JointState, "sim/joint_effort", 10)
        # latched: a simulator that starts or restarts later still gets them
        self._brakes = node.create_publisher(Bool, "sim/brakes", qos_profile_latched)
        self._gripper = node.create_publisher(Bool, "sim/gripper", qos_profile_latched)
        self.publishers = (self._effort, self._brakes, self._gripper)  # GuardedDriver waits for them on exit
        node.create_subscription(JointState, "sim/joint_states", self._on_joint_states, 10)
        self._braked: bool | None = None
        self._valve: bool | None = None
        self._state: IcaroState | None = None

    def write(self, command: IcaroCommand, stamp: Stamp) -> None:
        if isinstance(command, GripperCommand):
            self._valve = bool(command.closed)
            self._gripper.publish(Bool(data=self._valve))
        else:
            self._publish_effort(command.efforts, stamp)
            self._set_brakes(False)

    def stop(self, stamp: Stamp) -> None:
        # brakes first: zero torque without them lets the platform fall
        self._set_brakes(True)
        self._publish_effort([0.0] * len(self._names), stamp)

    def read(self) -> IcaroState | None:
        return None if self.link.silence() else self._state

    def silence(self) -> str:
        return self.link.silence()

    def faults(self) -> dict:
        return {"brakes": self._braked}

    def close(self) -> None:
        """Nothing to release: the topics go with the node."""

    def _set_brakes(self, on: bool) -> None:
        if on != self._braked:  # latched state, sent on change
            self._braked = on
            self._brakes.publish(Bool(data=on))

    def _publish_effort(self, efforts: Sequence[float], stamp) -> None:
        msg = JointState(name=self._names, position=[], velocity=[], effort=[float(v) for v in efforts])
        msg.header.stamp, msg.header.frame_id = stamp, self._frame
        self._effort.publish(msg)

    def _on_joint_states(self, msg) -> None:
        names = list(msg.name)
        if len(msg.position) != len(names) or len(set(names)) != len(names) or \
                (len(msg.velocity) and len(msg.velocity) != len(names)) or \
                (len(msg.effort) and len(msg.effort) != len(names)) or \
                not all(math.isfinite(v) for v in (*msg.position, *msg.velocity, *msg.effort)):
            # which value is whose, or where the robot is, cannot be told: unknown until a well-formed state
            self._state = None
            return
        pos, vel, eff = dict(zip(names, msg.position)), dict(zip(names, msg.velocity)), dict(zip(names, msg.effort))
        if not all(n in pos for n in self._names):
            # not our carriages: the last state would go on passing for the robot's while /clock keeps the
            # simulator alive
            self._state = None
            return
        self._state = IcaroState([pos[n] for n in self._names], [vel.get(n, 0.0) for n in self._names],
                                 [eff.get(n, 0.0) for n in self._names], self._valve)
        self.link.heard()


class HardwareBackend(HardwareInterface[IcaroCommand, IcaroState]):
    """The real-time board over UDP (vs_drivers.dspace_link.BoardLink); the joints in the model's order."""

    def __init__(self, p: dict) -> None:
        self.link = BoardLink(p["board.host"], p["board.port"], rate_hz=p["board.rate"],
                              timeout_s=p["backend_timeout"], hold_after_s=p["watchdog_timeout"],
                              max_age_s=p["board.max_reply_age"])

    def write(self, command: IcaroCommand, stamp: Stamp) -> None:
        if isinstance(command, GripperCommand):
            self.link.set_valve(command.closed)
        else:
            self.link.set_torque(command.efforts)

    def stop(self, stamp: Stamp) -> None:
        self.link.brake()

    def read(self) -> IcaroState | None:
        s = self.link.state()
        if s is None:
            return None
        return IcaroState(s.position.tolist(), s.velocity.tolist(), s.applied.tolist(), s.valve_closed)

    def silence(self) -> str:
        return self.link.silence()

    def faults(self) -> dict:
        return {**self.link.counts(), "link_error": self.link.last_error}

    def close(self) -> None:
        self.link.close()


class IcaroDriver(GuardedDriver, Node):
    held = "the I.Ca.Ro. platform"

    def __init__(self) -> None:
        super().__init__("icaro_driver")
        kind = self.declare_parameter("backend", PARAMETERS["backend"]).value
        if kind not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {kind!r}")
        self.p = {"backend": kind, **declare_params(self, backend_defaults(kind))}
        self.names = list(self.p["joints.names"])
        if len(self.names) != len(JOINT_NAMES) or len(set(self.names)) != len(self.names):
            raise ValueError(f"joints.names must be {len(JOINT_NAMES)} distinct names, got {self.names}")
        self.effort_max = [float(v) for v in self.p["joints.effort_max"]]
        if len(self.effort_max) != len(self.names) or not all(math.isfinite(v) and v > 0 for v in self.effort_max):
            raise ValueError(f"joints.effort_max must be {len(self.names)} positive numbers (N), one per joint "
                             f"of {self.names}, got {self.p['joints.effort_max']}")
        self.strokes = [(float(lo) - STROKE_MARGIN, float(hi) + STROKE_MARGIN)
                        for lo, hi in zip(self.p["joints.position_min"], self.p["joints.position_max"])]
        if len(self.strokes) != len(self.names) or not all(math.isfinite(lo) and lo < hi for lo, hi in self.strokes):
            raise ValueError(f"joints.position_min and joints.position_max must be {len(self.names)} finite strokes "
                             f"(m), min below max, got {self.p['joints.position_min']} and "
                             f"{self.p['joints.position_max']}")
        self.guard = CommandGuard(self.p["watchdog_timeout"], self.p["max_command_age"], self.get_logger(), self.held,
                                  extra_counts=("gripper_refused",))
        self.backend = (SimBackend(self, self.names, self.p["backend_timeout"], self.p["base_frame"]) if kind == "sim"
                        else HardwareBackend(self.p))
        self.valve_reported: bool | None = None
        # when the last e-stop was released: a command stamped before it was sent under the e-stop and, delivered
        # late (a reader's queue holds up to 10), must not move the robot after the release
        self.released_ns = -1
        self.joints_pub = self.create_publisher(JointState, "joint_states", 10)
        self.gripper_pub = self.create_publisher(Bool, "gripper/state", qos_profile_latched)
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        self.create_subscription(JointState, "effort_cmd", self.on_command, 10)
        self.create_subscription(Bool, "gripper/cmd", self.on_gripper, 10)
        self.guard.call(lambda: self.backend.stop(self.hold_stamp()))  # braked until the first good command
        self.start_loops()
        self.get_logger().info(f"backend {kind}, joints {self.names}, effort_max {self.effort_max} N, "
                               f"watchdog {self.p['watchdog_timeout']} s")

    # -- commands -----------------------------------------------------------------------------
    def on_command(self, msg: JointState) -> None:
        efforts = self._checked(msg)
        if efforts is None:
            self.guard.call(lambda: self.backend.stop(msg.header.stamp))
        else:
            self.guard.call(lambda: self.backend.write(TorqueCommand(efforts), msg.header.stamp))

    def _checked(self, msg: JointState) -> list[float] | None:
        """The efforts to apply for ``msg`` in the configured order, saturated; None: brake."""
        names, efforts = list(msg.name), list(msg.effort)
        if sorted(names) != sorted(self.names):
            self.guard.refuse(f"effort_cmd names {names}, expected {self.names} in any order")
            return None
        if len(efforts) != len(names):
            self.guard.refuse(f"effort_cmd has {len(efforts)} efforts for the {len(names)} joints {names}")
            return None
        state = self.backend.read()
        if state is None:
            self.guard.refuse("effort_cmd while the robot does not report: "
                              f"{self.backend.silence() or 'its last state was malformed'}")
            return None
        outside = [n for n, q, (lo, hi) in zip(self.names, state.position, self.strokes) if not lo <= q <= hi]
        if outside:
            # an encoder fault (1e308 m): a torque is only safe where the robot is known
            self.guard.refuse(f"the robot reports {outside} outside their strokes: {list(state.position)} m")
            return None
        try:
            sent_ns = stamp_ns(msg.header.stamp)
        except (ValueError, TypeError, AttributeError):
            sent_ns = None  # guard.accept refuses it, with its reason
        if sent_ns is not None and sent_ns < self.released_ns:
            self.guard.refuse("effort_cmd was sent before the emergency stop was released")
            return None
        by_name = dict(zip(names, efforts))
        values = [float(by_name[n]) for n in self.names]
        if not self.guard.accept(self.get_clock().now().nanoseconds, msg.header.stamp, values, "effort_cmd",
                                 self.effort_max):
            return None
        out, clipped = saturate(values, self.effort_max)
        self.guard.counts["clamped"] += clipped
        return out

    def on_e_stop(self, msg) -> None:
        held = self.guard.e_stopped
        super().on_e_stop(msg)
        if held and not self.guard.e_stopped:
            self.released_ns = self.get_clock().now().nanoseconds

    def on_gripper(self, msg: Bool) -> None:
        closed = bool(msg.data)
        what = "close" if closed else "open"
        if self.guard.e_stopped or not self.guard.e_stop_known:
            self._refuse_gripper(f"gripper/cmd {what}: " + ("emergency stop" if self.guard.e_stopped
                                                            else "the e-stop state is not known yet"))
            return
        silence = self.backend.silence()
        if silence:
            self._refuse_gripper(f"gripper/cmd {what} while the robot does not report: {silence}")
            return
        self.guard.call(lambda: self.backend.write(GripperCommand(closed), self.get_clock().now().to_msg()))

    def _refuse_gripper(self, reason: str) -> None:
        self.guard.counts["gripper_refused"] += 1
        self.guard.last_error = reason
        self.get_logger().error(f"refused: {reason}", throttle_duration_sec=LOG_PERIOD)

    # -- periodic -----------------------------------------------------------------------------
    def tick(self) -> None:
        now = self.get_clock().now()
        self.hold_if_tripped(now.nanoseconds)
        state = self.backend.read()
        if state is None:
            return
        msg = JointState(name=self.names, position=list(state.position), velocity=list(state.velocity),
                         effort=list(state.effort))
        msg.header.stamp, msg.header.frame_id = now.to_msg(), self.p["base_frame"]
        self.joints_pub.publish(msg)
        if state.valve_closed is not None and state.valve_closed != self.valve_reported:
            self.valve_reported = state.valve_closed
            self.gripper_pub.publish(Bool(data=state.valve_closed))

    def report(self) -> None:
        level, message = self.guard.status()
        values = {**self.guard.counts, "last_error": self.guard.last_error, "gripper_closed": self.valve_reported,
                  "effort_max": " ".join(f"{v:g}" for v in self.effort_max), **self.backend.faults()}
        self.diag_pub.publish(diagnostic_array(self.get_clock().now().to_msg(), f"{self.get_name()}: torque",
                                               level, message, values, hardware_id=self.p["backend"]))


def main(args: list[str] | None = None) -> int:
    return run_node(IcaroDriver, args)


if __name__ == "__main__":
    raise SystemExit(main())
