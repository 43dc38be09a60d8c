"""What the NXC-100 driver node tells the arm below it and hears from it, and the two arms: the pybullet model and
the real cabinet.

The NXC-100 is a point-to-point controller (seed 001, chapter 3): it is given one joint target, goes
there, and cannot be pre-empted. Through the drivers' one contract (vs_drivers.hardware_interface) a
backend therefore takes a :class:`JointMove` (one move) or a :class:`Release` (of the hold ``stop`` put
on: the controller's hold stops the arm and keeps it stopped, refusing moves, until released), and
reads an :class:`Nxc100State`: where the joints are, whether a move still runs, and why the arm cannot
move. The driver node above it owns the queue and every safety check; a backend only refuses what the
arm itself would refuse.

Joint order everywhere is (S, L, U, R, B, T), angles in radians in the DH convention of
vs_control.hp3jc, speeds in rad/s.

Errors: every method returns promptly. A lost link, a controller fault (alarm, servo off, a hold the
driver did not ask for) or a refused move is ``read().fault`` (a refused move once, the others for as
long as they last): the joints are still reported meanwhile. ``write`` and ``stop`` raise
RuntimeError while the link is down.
"""
from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np

from vs_drivers import hses
from vs_drivers.hardware_interface import HardwareInterface, Stamp

JOINT_NAMES = ("s", "l", "u", "r", "b", "t")


def _joint_vector(value: np.ndarray, name: str) -> np.ndarray:
    v = np.asarray(value, dtype=float)
    if v.shape != (6,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be 6 finite numbers (S, L, U, R, B, T), got {value!r}")
    return v


def _move_args(q_target: np.ndarray, speeds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    q = _joint_vector(q_target, "q_target (rad)")
    qd = _joint_vector(speeds, "speeds (rad/s)")
    if np.any(qd <= 0):
        raise ValueError(f"speeds must be > 0 rad/s, got {qd}")
    return q, qd


class JointMove(NamedTuple):
    """A joint-interpolated move to ``q_target`` (6,) rad, each joint at most at its ``speeds`` (6,) rad/s.

    Written only while the arm is not moving: the controller cannot take a second move while one runs.
    """

    q_target: np.ndarray
    speeds: np.ndarray


@dataclass(frozen=True)
class Release:
    """Lift the hold that ``stop`` put on: the arm takes moves again (the e-stop's release)."""


Nxc100Command = JointMove | Release


class Nxc100State(NamedTuple):
    """What the arm reports: its newest measured joint angles (6,) rad, whether a move still runs (from the
    ``JointMove`` written until the arm has arrived, or was held), and why it cannot move ("" if it can)."""

    position: np.ndarray
    moving: bool
    fault: str = ""


class SimBackend(HardwareInterface[Nxc100Command, Nxc100State]):
    """The pybullet HP3JC behind topics: ``sim/joint_command`` out, ``sim/joint_states`` in.

    The sim moves all joints so that they arrive together at the given speeds. A move is done when
    every joint is within ``position_tolerance`` (rad) of the target and slower than
    ``velocity_tolerance`` (rad/s). A move that has not arrived ``timeout_factor`` times its nominal
    duration plus ``timeout_margin`` seconds after it started is reported as failed: the sim is stuck
    or gone, and the driver must not wait forever. Time is the node's clock (sim time under /clock).
    """

    def __init__(self, node, position_tolerance: float = 2e-3, velocity_tolerance: float = 1e-2,
                 timeout_factor: float = 3.0, timeout_margin: float = 2.0) -> None:
        from vs_runtime.interfaces import JointState

        for name, value in (("position_tolerance", position_tolerance), ("velocity_tolerance", velocity_tolerance),
                            ("timeout_factor", timeout_factor), ("timeout_margin", timeout_margin)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive, got {value}")
        self._msg_type = JointState
        self._clock = node.get_clock()
        self._pub = node.create_publisher(JointState, "sim/joint_command", 10)
        node.create_subscription(JointState, "sim/joint_states", self._on_joint_states, 10)
        self._pos_tol, self._vel_tol = position_tolerance, velocity_tolerance
        self._timeout_factor, self._timeout_margin = timeout_factor, timeout_margin
        self._q: np.ndarray | None = None
        self._qd = np.zeros(6)
        self._speeds: np.ndarray | None = None
        self._target: np.ndarray | None = None
        self._deadline_ns = 0
        self._held = False
        self._counts = {"sim_joint_states": 0, "sim_move_timeouts": 0}

    def _on_joint_states(self, msg) -> None:
        pos, vel = dict(zip(msg.name, msg.position)), dict(zip(msg.name, msg.velocity))
        if all(n in pos for n in JOINT_NAMES):
            self._q = np.array([pos[n] for n in JOINT_NAMES], dtype=float)
            self._qd = np.array([vel.get(n, 0.0) for n in JOINT_NAMES], dtype=float)
            self._counts["sim_joint_states"] += 1

    def _command(self, q: np.ndarray, speeds: np.ndarray, stamp: Stamp) -> None:
        msg = self._msg_type(name=list(JOINT_NAMES), position=[float(v) for v in q],
                             velocity=[float(v) for v in speeds], effort=[])
        msg.header.stamp, msg.header.frame_id = stamp, "base_link"  # the arm's joints
        self._pub.publish(msg)

    def write(self, command: Nxc100Command, stamp: Stamp) -> None:
        if isinstance(command, Release):
            self._held = False
            return
        q, qd = _move_args(command.q_target, command.speeds)
        if self._held:
            raise RuntimeError("move refused: the arm is held")
        start = self._q if self._q is not None else q
        duration = float(np.max(np.abs(q - start) / qd))
        self._deadline_ns = self._clock.now().nanoseconds + int((self._timeout_factor * duration
                                                                 + self._timeout_margin) * 1e9)
        self._target, self._speeds = q, qd
        self._command(q, qd, stamp)

    def read(self) -> Nxc100State | None:
        """None until the first joint state; the move ends as the joints arrive, or fails at its deadline."""
        if self._q is None:
            return None
        fault = ""
        if self._target is not None:
            if np.all(np.abs(self._q - self._target) <= self._pos_tol) and np.all(np.abs(self._qd) <= self._vel_tol):
                self._target = None
            elif self._clock.now().nanoseconds > self._deadline_ns:
                target, self._target = self._target, None
                self._counts["sim_move_timeouts"] += 1
                fault = (f"sim move to {np.round(target, 4).tolist()} rad did not arrive in time "
                         f"(joints at {np.round(self._q, 4).tolist()} rad)")
        return Nxc100State(self._q.copy(), self._target is not None, fault)

    def silence(self) -> str:
        # not from read(): that ends a move that has arrived or timed out, which is the node's tick to see
        return "" if self._q is not None else "the simulator has not sent sim/joint_states yet"

    def stop(self, stamp: Stamp) -> None:
        self._held = True
        if self._q is not None:
            # The sim replaces a running move's target: commanding where the arm is stops it there.
            self._command(self._q, self._speeds if self._speeds is not None else np.ones(6), stamp)
            self._target = None

    def faults(self) -> dict:
        return dict(self._counts)

    def close(self) -> None:
        self.stop(self._clock.now().to_msg())


class HardwareBackend(HardwareInterface[Nxc100Command, Nxc100State]):
    """The NXC-100 cabinet over HSES (vs_drivers.hses): pulse moves (0x8B), status and position polls.

    One background thread owns the UDP client. Each cycle it sends the commands the node queued
    (moves, holds) in order, then reads the status (0x72) and the pulse position (0x75), then waits
    ``hses.poll_period`` or until the node queues a command. The node's calls only swap data under a lock, so they never wait on UDP.
    ``read().moving`` stays True from the ``JointMove`` written until a status read that followed the
    controller's acceptance of the move shows the running flag down.

    The command hold (0x83 instance 1) is kept equal to what the node last asked for: every status
    read that shows it different re-sends it, so a hold asked for while the link was down reaches the
    cabinet when the link is back. Servo power is switched on at start and off at close; a servo that
    drops meanwhile (an alarm) is reported, never switched back on from here.

    A transaction that gets no valid answer after its retransmissions (``hses.timeout`` x
    (``hses.retries`` + 1)) marks the link lost: queued moves are dropped, the error is reported, and
    the thread keeps polling the status until it answers again. A move refused because the robot is
    running, in answer to a retransmission, is the earlier transmission running (its answer was lost),
    so it counts as accepted.

    Pulses: ``hses.pulses_per_rad`` per axis, signed; the seed gives 1000 pulses per degree for every
    axis. ASSUMED: pulse 0 is the DH zero of vs_control.hp3jc (the home pose of the seed's Figure 3.1)
    and the signs agree; check both on the cabinet (read_position at home) before the first move.
    """

    def __init__(self, params: dict, logger, qd_max: Sequence[float]) -> None:
        self._log = logger
        self._ppr = np.asarray(params["hses.pulses_per_rad"], dtype=float)
        if self._ppr.shape != (6,) or not np.all(np.isfinite(self._ppr)) or np.any(self._ppr == 0):
            raise ValueError(f"hses.pulses_per_rad must be 6 finite non-zero numbers, got {params['hses.pulses_per_rad']}")
        self._qd_max = _joint_vector(qd_max, "qd_max (rad/s)")
        self._poll_s = float(params["hses.poll_period"])
        if not (np.isfinite(self._poll_s) and self._poll_s > 0):
            raise ValueError(f"hses.poll_period must be positive, got {self._poll_s}")
        host, port = params["hses.host"], int(params["hses.port"])
        self._where = f"NXC-100 at {host}:{port}"
        try:
            self._client = hses.HsesClient(host, port, timeout_s=float(params["hses.timeout"]),
                                           retries=int(params["hses.retries"]))
        except OSError as exc:
            raise RuntimeError(f"cannot open a UDP socket to the {self._where}: {exc}") from exc
        try:
            status = self._client.status()
            if status.alarm or status.error:
                raise RuntimeError(f"{self._where} has an alarm or error: reset it at the pendant, then restart")
            self._client.servo(True)
            pulses = self._client.read_position("pulse")
        except hses.HsesError as exc:
            self._client.close()
            raise RuntimeError(f"{self._where} did not start: {exc}") from exc
        self._lock = threading.Lock()
        self._commands: deque[tuple] = deque()
        self._pending_moves = 0  # queued, in flight, or accepted without a status read since
        self._running = False
        self._q = pulses / self._ppr
        self._hold_wanted = False
        self._link_error: str | None = None
        self._controller_fault: str | None = None
        self._move_error: str | None = None
        self._counts = {"hses_moves": 0, "hses_move_refusals": 0, "hses_link_losses": 0, "hses_reconnects": 0}
        self._closed = False
        self._stop = threading.Event()
        self._wake = threading.Event()  # a command is waiting: do not sit out the poll period
        self._thread = threading.Thread(target=self._loop, name="nxc100-hses", daemon=True)
        self._thread.start()
        logger.info(f"hardware: {self._where}, servo on, joints at {np.round(self._q, 4).tolist()} rad")

    # -- the node's side -------------------------------------------------------------------------

    def write(self, command: Nxc100Command, stamp: Stamp) -> None:
        if isinstance(command, Release):
            self._hold(False)
            return
        q, qd = _move_args(command.q_target, command.speeds)
        pulses = hses.radians_to_pulses(q, self._ppr)
        # One speed for all axes, in % of each axis's maximum: the largest that exceeds no requested speed.
        percent = float(min(100.0, 100.0 * np.min(qd / self._qd_max)))
        with self._lock:
            self._raise_if_down()
            self._commands.append(("move", pulses, percent))
            self._pending_moves += 1
        self._wake.set()

    def read(self) -> Nxc100State:
        with self._lock:
            fault = self._down() or ""
            if not fault and self._move_error is not None:
                fault, self._move_error = self._move_error, None  # a refused move is reported once
            elif not fault and self._controller_fault is not None:
                fault = self._controller_fault
            return Nxc100State(self._q.copy(), self._pending_moves > 0 or self._running, fault)

    def silence(self) -> str:
        # not from read(): that reports a refused move once, which is the node's tick to see
        with self._lock:
            return self._down() or ""

    def stop(self, stamp: Stamp) -> None:
        self._hold(True)

    def _hold(self, on: bool) -> None:
        with self._lock:
            self._hold_wanted = bool(on)
            if on:  # moves not yet sent never will be
                self._drop_queued_moves()
            self._commands.append(("hold", bool(on)))
            self._wake.set()
            self._raise_if_down()  # after recording it: the thread re-sends it once the link is back

    def faults(self) -> dict:
        with self._lock:
            return {**self._counts, "hses_link": self._link_error or "ok", **vars(self._client.stats)}

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._wake.set()
        self._thread.join()
        try:
            if self._client.status().running:
                self._client.hold(True)
            self._client.servo(False)
        except hses.HsesError as exc:
            raise RuntimeError(f"{self._where}: could not stop and switch the servo off: {exc}") from exc
        finally:
            self._client.close()

    def _down(self) -> str | None:
        """Why the link cannot carry a command, or None; under the lock."""
        if self._closed:
            return f"{self._where}: backend closed"
        return self._link_error

    def _raise_if_down(self) -> None:
        down = self._down()
        if down is not None:
            raise RuntimeError(down)

    def _drop_queued_moves(self) -> None:
        kept = deque(c for c in self._commands if c[0] != "move")
        self._pending_moves -= len(self._commands) - len(kept)
        self._commands = kept

    # -- the I/O thread ------------------------------------------------------------------------

    def _loop(self) -> None:
        while not self._stop.is_set():
            self._wake.clear()  # before the cycle: a command queued during it triggers the next one at once
            try:
                self._cycle()
            except hses.HsesError as exc:  # timeouts and malformed data: the link is not usable
                self._lost(str(exc))
            except Exception as exc:  # noqa: BLE001 - a bug here must not silently freeze the arm's reports
                self._lost(f"HSES I/O thread error: {exc!r}")
            self._wake.wait(self._poll_s)

    def _cycle(self) -> None:
        accepted = 0
        while True:
            with self._lock:
                if not self._commands or self._link_error is not None:
                    break
                command = self._commands.popleft()
            if command[0] == "hold":
                self._client.hold(command[1])
            else:
                accepted += self._send_move(*command[1:])
        status = self._client.status()
        pulses = self._client.read_position("pulse")
        with self._lock:
            if self._link_error is not None:
                self._counts["hses_reconnects"] += 1
                self._log.warning(f"{self._where}: link is back")
                self._link_error = None
            self._running = status.running
            self._pending_moves -= accepted
            self._q = pulses / self._ppr
            self._controller_fault = self._fault_of(status)
            resend_hold = status.hold_command != self._hold_wanted and not any(c[0] == "hold" for c in self._commands)
            if resend_hold:
                self._commands.append(("hold", self._hold_wanted))

    def _send_move(self, pulses: np.ndarray, percent: float) -> int:
        """Send one move; 1 if the controller took it (the caller then owes a status read), else 0."""
        try:
            self._client.move_joints(pulses, percent)
        except hses.HsesCommandError as exc:
            with self._lock:
                if exc.retransmitted and exc.added_status == 0x2010:  # "manipulator operating": our own move
                    self._counts["hses_moves"] += 1
                    return 1
                self._counts["hses_move_refusals"] += 1
                self._pending_moves -= 1
                self._move_error = f"{self._where} refused the move to {pulses.tolist()} pulses: {exc}"
            return 0
        with self._lock:
            self._counts["hses_moves"] += 1
        return 1

    def _fault_of(self, status: hses.ControllerStatus) -> str | None:
        if status.alarm or status.error:
            return f"{self._where}: alarm/error on the controller (reset it at the pendant)"
        if not status.servo_on:
            return f"{self._where}: servo is off"
        if status.hold_pendant or status.hold_external:
            return f"{self._where}: held from the {'pendant' if status.hold_pendant else 'external input'}"
        return None

    def _lost(self, reason: str) -> None:
        with self._lock:
            first = self._link_error is None
            self._link_error = f"{self._where}: link lost: {reason}"
            # Queued moves are dropped; whether a move sent before the loss runs, the next status read says.
            self._commands = deque(c for c in self._commands if c[0] != "move")
            self._pending_moves = 0
            self._running = False
            if first:
                self._counts["hses_link_losses"] += 1
        if first:
            self._log.error(self._link_error)
