"""NXC-100 point-to-point driver: validated goals in, one non-pre-emptible move at a time out (seed 001, ch. 3).

In:  ``goal`` (geometry_msgs/PointStamped, frame base_link, metres: where the end point of
     vs_control.hp3jc must go), ``e_stop`` (std_msgs/Bool, latched: true holds the arm and refuses
     goals, false releases).
Out: ``joint_states`` (s, l, u, r, b, t; rad, rad/s), ``move_status`` (diagnostic_msgs/DiagnosticStatus,
     message "idle" | "moving" | "refused: <why>" | "e-stop", on every change and at 10 Hz),
     ``/diagnostics`` (each second).

The controller cannot be pre-empted: once a move starts it runs to its end. Goals arrive far faster
than moves complete, so they wait in a vs_drivers.ptp_queue.GoalQueue that prunes them while keeping
the turns of the target's path; whenever the arm is idle the next goal is popped and ONE move to it
is started. "In order to protect the robot" (seed, section 3.3) every goal is checked before it is
queued: finite, in ``goal_frame``, not older than ``max_goal_age``, inside the ``workspace`` box,
reachable by the inverse kinematics (eq. 3.16) within the joint limits ``joint_limits.*``. A refused
goal is logged, counted, published as "refused: ..." and never sent.

``backend:=sim`` drives the pybullet arm over sim/joint_command; ``backend:=hardware`` speaks HSES to
the cabinet (vs_drivers.nxc100_backends). A backend failure is an ERROR: the queue is cleared and
goals are refused until the backend answers again.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from vs_common.diagnostics import DIAGNOSTICS_TOPIC, ERROR, OK, WARN, diagnostic_array
from vs_runtime.interfaces import Bool, DiagnosticArray, DiagnosticStatus, JointState, PointStamped
from vs_common.params_util import declare_params
from vs_common.stamps import stamp_ns as _stamp_ns
from vs_runtime.ros import Node, run_node
from vs_drivers.guarded_driver import E_STOP_DEFAULTS, subscribe_e_stop
from vs_control.hp3jc import Hp3jc, UnreachableError
from vs_drivers.hardware_interface import HardwareInterface
from vs_drivers.nxc100_backends import JOINT_NAMES, JointMove, Nxc100Command, Nxc100State, Release, SimBackend
from vs_drivers.ptp_queue import GoalQueue, GoalQueueParams

_ARM = Hp3jc()

DEFAULTS = {
    "backend": "sim",
    "speed_fraction": 0.3,  # of Hp3jc.qd_max, every joint
    "goal_frame": "base_link",
    "max_goal_age": 1.0,  # s, goal stamp to arrival
    # Base_link box (m) the end point may be sent into. It holds every point of the seed's Table 3.4
    # (x 0.045-0.560, |y| <= 0.269, z 0.415-0.728) with margin; z >= 0.25 keeps the tool above the
    # robot's own column (S housing and L axis at z = 0.157) and far above the floor (z = -0.133, the
    # base frame being 133 mm above the physical base), x >= 0 keeps it from reaching over its back.
    "workspace.min": [0.0, -0.45, 0.25],
    "workspace.max": [0.65, 0.45, 0.80],
    # Soft joint limits (rad, S..T); the defaults are Hp3jc's datasheet range.
    "joint_limits.lower": [float(v) for v in _ARM.qlim[:, 0]],
    "joint_limits.upper": [float(v) for v in _ARM.qlim[:, 1]],
    "control_rate": 50.0,  # Hz: idle check, next move, joint_states
    "status_rate": 10.0,  # Hz: move_status
    # sim backend
    "sim.position_tolerance": 2e-3,  # rad
    "sim.velocity_tolerance": 1e-2,  # rad/s
    # hardware backend
    "hses.host": "192.168.255.1",  # the cabinet's address: set it
    "hses.port": 10040,
    "hses.timeout": 0.2,  # s per transmission
    "hses.retries": 2,
    "hses.poll_period": 0.02,  # s between status/position polls
    # Seed, chapter 3: "1000 control pulses per degree" on each of the six motors.
    "hses.pulses_per_rad": [1000.0 * 180.0 / math.pi] * 6,
    **{f"queue.{f.name}": f.default for f in dataclasses.fields(GoalQueueParams)},
}
PARAMETERS = {**DEFAULTS, **E_STOP_DEFAULTS}  # all that the node declares (the e-stop's: subscribe_e_stop)


def _box(p: dict) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = np.asarray(p["workspace.min"], float), np.asarray(p["workspace.max"], float)
    if lo.shape != (3,) or hi.shape != (3,) or not np.all(np.isfinite(lo) & np.isfinite(hi)) or np.any(lo >= hi):
        raise ValueError(f"workspace.min/max must be [x, y, z] with min < max, got {p['workspace.min']} "
                         f"and {p['workspace.max']}")
    return lo, hi


class Nxc100Driver(Node):
    def __init__(self) -> None:
        super().__init__("nxc100_driver")
        self.p = declare_params(self, DEFAULTS)
        if not 0.0 < self.p["speed_fraction"] <= 1.0:
            raise ValueError(f"speed_fraction must be in (0, 1], got {self.p['speed_fraction']}")
        self.arm = Hp3jc(qlim=np.column_stack([self.p["joint_limits.lower"], self.p["joint_limits.upper"]]))
        self.speeds = self.p["speed_fraction"] * self.arm.qd_max
        self.box_min, self.box_max = _box(self.p)
        self.queue_params = GoalQueueParams(**{f.name: self.p[f"queue.{f.name}"]
                                               for f in dataclasses.fields(GoalQueueParams)})
        self.queue = GoalQueue(self.queue_params)
        self.dropped_before = 0  # goals dropped by the queues cleared so far
        self.newest_stamp_ns = -1  # of the newest goal queued: the queue takes goals in stamp order
        # when the last e-stop was released: a goal stamped before it was sent under the e-stop, and one
        # still in a reader's queue must not start a move after the release
        self.released_ns = -1
        self.max_age_ns = int(self.p["max_goal_age"] * 1e9)
        self.backend = self._make_backend(self.p["backend"])
        self.e_stopped = False
        self.backend_error: str | None = None
        self.moving: np.ndarray | None = None  # goal (3,) m of the move that runs
        self.counts = {"received": 0, "refused": 0, "moves_started": 0, "moves_done": 0, "e_stops": 0,
                       "backend_errors": 0, "held_at_start": 0}
        self.last_refusal = ""
        self.refused_since_report = 0
        self.last_logged: dict[str, int] = {}  # refusal kind -> when it was last logged, ns
        self._last_status: tuple | None = None
        self.joints_pub = self.create_publisher(JointState, "joint_states", 10)
        self.status_pub = self.create_publisher(DiagnosticStatus, "move_status", 10)
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        # deep enough for a burst between two spins: the driver prunes the goals itself, DDS must not drop them first
        self.create_subscription(PointStamped, "goal", self.on_goal, 100)
        self.e_stop_watch = subscribe_e_stop(self, self.on_e_stop)
        self.e_stop_watch.log_hold()
        self.create_timer(1.0 / self.p["control_rate"], self.tick)
        self.create_timer(1.0 / self.p["status_rate"], lambda: self.publish_status(force=True))
        self.create_timer(1.0, self.report)
        self.get_logger().info(f"backend {self.p['backend']}, speed {self.p['speed_fraction']:.2f} of qd_max, "
                               f"workspace {self.box_min.tolist()} .. {self.box_max.tolist()} m")

    def _make_backend(self, kind: str) -> HardwareInterface[Nxc100Command, Nxc100State]:
        if kind == "sim":
            return SimBackend(self, self.p["sim.position_tolerance"], self.p["sim.velocity_tolerance"])
        if kind == "hardware":
            from vs_drivers.nxc100_backends import HardwareBackend

            return HardwareBackend(self.p, self.get_logger(), self.arm.qd_max)
        raise ValueError(f"backend must be 'sim' or 'hardware', got {kind!r}")

    # -- goals ------------------------------------------------------------------------------------

    def on_goal(self, msg: PointStamped) -> None:
        self.e_stop_watch.start.commanded()
        self._forget_other_timeline()
        self.counts["received"] += 1
        if not self.e_stop_watch.known() or self.get_clock().now().nanoseconds == 0:
            # a (re)started driver starts no move before a latched e-stop has had the time to arrive, nor
            # before its clock runs (on simulated time, no /clock yet: every goal would look stamped in the
            # future): the goal is not refused (nothing is wrong with it), only not taken; perception sends
            # the next one
            self.counts["held_at_start"] += 1
            self.publish_status()
            return
        xyz = np.array([msg.point.x, msg.point.y, msg.point.z])
        refusal = self._check(msg, xyz)
        if refusal is not None:
            self._refuse(*refusal)
            return
        self.newest_stamp_ns = _stamp_ns(msg.header.stamp)  # valid: _check read it
        self.queue.push(xyz, self.newest_stamp_ns * 1e-9)
        self.publish_status()

    def _check(self, msg: PointStamped, xyz: np.ndarray) -> tuple[str, str] | None:
        """(kind, reason) why the goal must not be queued, or None if it may."""
        where = np.round(xyz, 4).tolist()
        if self.e_stopped:
            return "e-stop", f"goal {where} m: emergency stop"
        if self.backend_error is not None:
            return "backend", f"goal {where} m: backend: {self.backend_error}"
        if not np.all(np.isfinite(xyz)):
            return "not finite", f"goal {where} m is not finite"
        if msg.header.frame_id != self.p["goal_frame"]:
            return "frame", f"goal {where} m is in frame {msg.header.frame_id!r}, expected {self.p['goal_frame']!r}"
        try:
            stamp_ns = _stamp_ns(msg.header.stamp)
        except ValueError as exc:
            return "stamp", f"goal {where} m has a malformed stamp: {exc}"
        age = self.get_clock().now().nanoseconds - stamp_ns
        if age > self.max_age_ns:
            return "stale", f"goal {where} m is {age / 1e9:.3f} s old (limit {self.p['max_goal_age']} s)"
        if -age > self.max_age_ns:
            return "future", f"goal {where} m is stamped {-age / 1e9:.3f} s in the future: clocks disagree"
        if stamp_ns < self.released_ns:
            return "e-stop", f"goal {where} m was sent before the emergency stop was released"
        if stamp_ns < self.newest_stamp_ns:
            return "order", f"goal {where} m is older than the goal queued before it"
        if np.any(xyz < self.box_min) or np.any(xyz > self.box_max):
            return "workspace", (f"goal {where} m is outside the workspace {self.box_min.tolist()} .. "
                                 f"{self.box_max.tolist()} m")
        try:
            self.arm.ikine(xyz)  # also checks the joint limits
        except UnreachableError as exc:
            return "unreachable", str(exc)
        return None

    def _refuse(self, kind: str, reason: str) -> None:
        self.counts["refused"] += 1
        self.refused_since_report += 1
        self.last_refusal = reason
        # Perception may send a bad goal at camera rate: one line per kind of refusal and second.
        now = self.get_clock().now().nanoseconds
        if now - self.last_logged.get(kind, -(10**18)) >= 10**9:
            self.last_logged[kind] = now
            self.get_logger().warning(f"refused: {reason}")
        self.publish_status(message=f"refused: {reason}", level=WARN)

    # -- moves ------------------------------------------------------------------------------------

    def _forget_other_timeline(self) -> None:
        """When the clock has gone back behind the queued goals (a restarted simulator, a replayed /clock), they
        belong to another timeline: drop them, and take fresh goals again, instead of moving to old ones or
        refusing new ones as older than the queue."""
        now = self.get_clock().now().nanoseconds
        if self.newest_stamp_ns - now > self.max_age_ns:
            self.get_logger().warning(f"the clock went back {(self.newest_stamp_ns - now) / 1e9:.3f} s behind the "
                                      "queued goals: queue cleared")
            self._clear_queue()
            self.newest_stamp_ns = -1
        if self.released_ns - now > self.max_age_ns:
            self.released_ns = -1  # a release on the other timeline

    def tick(self) -> None:
        self._forget_other_timeline()
        state = self.backend.read()  # once per tick: a refused move is reported once
        if state is not None and state.fault:
            self._backend_failed(state.fault)
        elif self.backend_error is not None:
            self.get_logger().warning(f"backend is back: taking goals again (was: {self.backend_error})")
            self.backend_error = None
        # never move an arm whose position is unknown (no state yet)
        if state is not None and not state.fault and not state.moving:
            if self.moving is not None:
                self.counts["moves_done"] += 1
                self.moving = None
            if not self.e_stopped and self.backend_error is None:
                self._start_next()
        self._publish_joints(state)
        self.publish_status()

    def _start_next(self) -> None:
        goal = self.queue.pop()
        if goal is None:
            return
        # Validated when queued; the joint limits and the box have not changed since.
        q = self.arm.ikine(goal.xyz)
        try:
            self.backend.write(JointMove(q, self.speeds), self.get_clock().now().to_msg())
        except RuntimeError as exc:
            self._backend_failed(str(exc))
            return
        self.moving = goal.xyz
        self.counts["moves_started"] += 1

    def _backend_failed(self, reason: str) -> None:
        if reason != self.backend_error:
            self.counts["backend_errors"] += 1
            self.get_logger().error(f"backend: {reason}; goals refused until it answers again")
        self.backend_error = reason
        self.moving = None
        self._clear_queue()

    def _clear_queue(self) -> None:
        # A new queue, not pops: the cleared goals count as dropped, and the next path starts afresh.
        self.dropped_before += self.queue.dropped + len(self.queue)
        self.queue = GoalQueue(self.queue_params)

    def on_e_stop(self, msg: Bool) -> None:
        if msg.data and not self.e_stopped:
            self.e_stopped = True
            self.counts["e_stops"] += 1
            self.moving = None
            self._clear_queue()
            self.get_logger().error("EMERGENCY STOP: arm held, queue cleared, goals refused until e_stop is released")
            self._hold(True)
        elif not msg.data and self.e_stopped:
            self.e_stopped = False
            self.released_ns = self.get_clock().now().nanoseconds
            self.get_logger().warning("emergency stop released: taking goals again")
            self._hold(False)
        self.publish_status()

    def _hold(self, on: bool) -> None:
        stamp = self.get_clock().now().to_msg()
        try:
            if on:
                self.backend.stop(stamp)
            else:
                self.backend.write(Release(), stamp)
        except RuntimeError as exc:
            self._backend_failed(f"hold {'on' if on else 'off'} not delivered yet: {exc}")

    # -- reports ----------------------------------------------------------------------------------

    def _publish_joints(self, state: Nxc100State | None) -> None:
        if state is None:
            return
        msg = JointState(name=list(JOINT_NAMES), position=[float(v) for v in state.position], velocity=[], effort=[])
        # joint coordinates have no frame; the header names the arm they belong to
        msg.header.stamp, msg.header.frame_id = self.get_clock().now().to_msg(), "base_link"
        self.joints_pub.publish(msg)

    def _state(self) -> tuple[int, str]:
        if self.e_stopped:
            return ERROR, "e-stop"
        if not self.e_stop_watch.start.known:
            return WARN, "waiting to hear e_stop"
        if self.backend_error is not None:
            return ERROR, f"refused: backend: {self.backend_error}"
        return OK, "moving" if self.moving is not None else "idle"

    def _values(self) -> dict:
        goal = self.moving if self.moving is not None else [math.nan] * 3
        return {"queue_length": len(self.queue), "received": self.counts["received"],
                "dropped": self.dropped_before + self.queue.dropped,
                "refused": self.counts["refused"], "held_at_start": self.counts["held_at_start"],
                "moves_done": self.counts["moves_done"],
                "goal_x": f"{goal[0]:.4f}", "goal_y": f"{goal[1]:.4f}", "goal_z": f"{goal[2]:.4f}"}

    def publish_status(self, force: bool = False, message: str | None = None, level: int | None = None) -> None:
        """move_status when something changed (or ``force``); ``message`` overrides the state's, for events."""
        state_level, state_message = self._state()
        level = state_level if level is None else level
        message = state_message if message is None else message
        values = self._values()
        key = (level, message, tuple(values.items()))
        if not force and key == self._last_status:
            return
        self._last_status = key
        status = diagnostic_array(self.get_clock().now().to_msg(), f"{self.get_name()}: move", level, message,
                                  values, hardware_id=self.p["backend"]).status[0]
        self.status_pub.publish(status)

    def report(self) -> None:
        level, message = self._state()
        if level == OK and self.refused_since_report:
            level, message = WARN, f"{message}; {self.refused_since_report} goals refused, last: {self.last_refusal}"
        self.refused_since_report = 0
        values = {**self._values(), **self.counts, **self.backend.faults()}
        self.diag_pub.publish(diagnostic_array(self.get_clock().now().to_msg(), f"{self.get_name()}: nxc100",
                                               level, message, values, hardware_id=self.p["backend"]))

    def destroy_node(self) -> None:
        backend = getattr(self, "backend", None)  # absent when the backend could not be opened
        if backend is not None:
            try:
                backend.close()
            except RuntimeError as exc:
                self.get_logger().error(f"could not leave the arm stopped on exit: {exc}")
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run_node(Nxc100Driver, args)


if __name__ == "__main__":
    raise SystemExit(main())
