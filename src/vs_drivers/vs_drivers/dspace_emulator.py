"""Emulator of the I.Ca.Ro. real-time board on a UDP port, for tests and bench work (protocol:
vs_drivers.dspace_link).

A thread integrates vs_control.icaro's lumped model (semi-implicit Euler, ``rate_hz`` steps per
second of wall time, as vs_sim.icaro_loop does at the control rate), applies every valid command
frame it receives and answers it, to its sender, with a reply carrying the state. Frames that are
not valid, or out of order (dspace_link's sequence rules), are refused and counted by reason
(:meth:`BoardEmulator.counts`), and change nothing.

Model (ASSUMED where the seed is silent):

- The drives saturate each carriage force at ``robot.force_max`` (as the model does).
- A holding brake per carriage: engaged, the drive gets no torque and the brake opposes motion with up
  to ``brake_force`` N, so a moving carriage stops within a few steps and a still one stays, against
  gravity and any torque the modules could give (the default exceeds both).
- The board's watchdog: no valid command frame for ``watchdog_s`` engages the brakes and closes the
  session (``WATCHDOG`` in the replies until a new one opens).
- The strokes end in hard stops.

Faults of the replies, for the driver's tests: :meth:`inject` (``drop``, ``corrupt``, ``truncate``,
``repeat``: sent twice, ``reorder``: sent after the next one), :meth:`set_reply_delay` (every reply
late: stale at the driver), :meth:`set_silent` (no reply at all; commands are still applied).

Run standalone: ``python -m vs_drivers.dspace_emulator --port 9870`` (the model of config/icaro.yaml).
"""
from __future__ import annotations

import argparse
import math
import select
import socket
import threading
import time
from collections import Counter, deque
from typing import Callable, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from vs_control.icaro import IcaroRobot
from vs_drivers.dspace_link import (BRAKED, FRAME_REASONS, SATURATED, SEQ_MODULO, VALVE_CLOSED, WATCHDOG, Command,
                                    FrameError, decode_command, encode_reply, order_problem)

REPLY_FAULTS = ("drop", "corrupt", "truncate", "repeat", "reorder")
MAX_CATCH_UP_S = 0.05  # of wall time the model catches up at once after the thread was late; beyond, it skips


class Snapshot(NamedTuple):
    """The board at one instant."""

    q: np.ndarray
    q_dot: np.ndarray
    applied: np.ndarray  # N, what the drives give
    braked: bool
    valve: bool  # closed


class BoardEmulator:
    """The board: model, brakes, valve and watchdog behind a UDP socket on ``host``:``port`` (0: any free port)."""

    def __init__(self, robot: IcaroRobot, q0: ArrayLike, *, rate_hz: float = 1000.0, watchdog_s: float = 0.05,
                 brake_force: float = 1500.0, host: str = "127.0.0.1", port: int = 0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        for name, value in (("rate_hz", rate_hz), ("watchdog_s", watchdog_s), ("brake_force", brake_force)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        self.robot = robot
        self.dt, self.watchdog_s, self.brake_force = 1.0 / rate_hz, watchdog_s, brake_force
        self._clock = clock
        self._lock = threading.Lock()
        self.q = np.asarray(q0, float).copy()
        self.q_dot = np.zeros(3)
        self._mass = np.diag(robot.mass_matrix)
        self._command: Command | None = None  # the one applied; None: brakes (nothing yet, or the watchdog)
        self.valve = False  # closed; a frame that leaves it keeps it
        self._last_seq: int | None = None  # of the session; None: no session open
        self._last_valid = 0.0
        self.watchdog_tripped = False
        self.applied = np.zeros(3)
        self._commands: deque[Command] = deque(maxlen=10_000)
        self._counts: Counter = Counter({name: 0 for name in ("applied", "replies", "watchdog_trips", "no_session",
                                                              "repeated", "reordered", *FRAME_REASONS)})
        self._faults: deque[str] = deque()
        self._held_reply: tuple[bytes, tuple] | None = None  # a reply held back by "reorder"
        self._delayed: deque[tuple[float, bytes, tuple]] = deque()
        self._reply_delay = 0.0
        self._silent = False
        self._reply_seq = 0
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((host, port))
        self._sock.setblocking(False)
        self.address: tuple[str, int] = self._sock.getsockname()
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None

    # -- life cycle
    def start(self) -> "BoardEmulator":
        if self._thread is not None:
            raise RuntimeError("emulator already started")
        self._thread = threading.Thread(target=self._run, name="dspace_emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        thread, self._thread = self._thread, None
        if thread is not None:
            self._stopping.set()
            thread.join(timeout=2.0)
        self._sock.close()

    def __enter__(self) -> "BoardEmulator":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- what tests read and do
    def counts(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counts)

    def commands(self) -> list[Command]:
        """The last 10 000 command frames applied, oldest first."""
        with self._lock:
            return list(self._commands)

    def snapshot(self) -> Snapshot:
        with self._lock:
            command = self._command
            return Snapshot(self.q.copy(), self.q_dot.copy(), self.applied.copy(), command is None or command.brake,
                            self.valve)

    def inject(self, fault: str, n: int = 1) -> None:
        """Apply ``fault`` to each of the next ``n`` replies."""
        if fault not in REPLY_FAULTS:
            raise ValueError(f"fault must be one of {REPLY_FAULTS}, got {fault!r}")
        with self._lock:
            self._faults.extend([fault] * n)

    def set_reply_delay(self, seconds: float) -> None:
        with self._lock:
            self._reply_delay = float(seconds)

    def set_silent(self, silent: bool) -> None:
        with self._lock:
            self._silent = bool(silent)

    # -- the thread
    def _run(self) -> None:
        steps, t0 = 0, self._clock()
        while not self._stopping.is_set():
            now = self._clock()
            due = int((now - t0) / self.dt) - steps
            with self._lock:
                for _ in range(min(due, int(MAX_CATCH_UP_S / self.dt))):
                    self._step()
                self._watch(now)
                self._send_delayed(now)
            steps += due
            wait = t0 + (steps + 1) * self.dt - self._clock()
            ready, _, _ = select.select([self._sock], [], [], max(0.0, wait))
            if ready:
                self._receive()

    def _drive(self, command: Command | None) -> np.ndarray:
        """The forces the drives give for ``command``: none with the brakes, else saturated."""
        if command is None or command.brake:
            return np.zeros(3)
        return np.clip(command.torque, -self.robot.force_max, self.robot.force_max)

    def _step(self) -> None:
        braked = self._command is None or self._command.brake
        tau = self.applied = self._drive(self._command)
        q_dot = self.q_dot + self.robot.acceleration(self.q, self.q_dot, tau) * self.dt
        if braked:
            # Coulomb friction up to brake_force: it stops the carriage, never drives it backwards
            slow = self.brake_force / self._mass * self.dt
            q_dot = np.where(np.abs(q_dot) <= slow, 0.0, q_dot - np.sign(q_dot) * slow)
        q = self.q + q_dot * self.dt
        stopped = (q < self.robot.q_min) | (q > self.robot.q_max)
        self.q = np.clip(q, self.robot.q_min, self.robot.q_max)
        self.q_dot = np.where(stopped, 0.0, q_dot)

    def _watch(self, now: float) -> None:
        if self._last_seq is not None and now - self._last_valid > self.watchdog_s:
            self._command, self._last_seq = None, None
            self.watchdog_tripped = True
            self._counts["watchdog_trips"] += 1

    def _receive(self) -> None:
        while True:
            try:
                data, sender = self._sock.recvfrom(2048)
            except OSError:  # nothing more to read (BlockingIOError), or the socket is gone
                return
            with self._lock:
                try:
                    command = decode_command(data)
                    self._check_order(command)
                except FrameError as exc:
                    self._counts[exc.reason] += 1
                    continue
                self._command, self._last_seq, self._last_valid = command, command.seq, self._clock()
                if command.valve is not None:
                    self.valve = command.valve
                self.watchdog_tripped = self.watchdog_tripped and command.brake  # cleared once it drives again
                self._commands.append(command)
                self._counts["applied"] += 1
                self._reply(command, sender)

    def _check_order(self, command: Command) -> None:
        if self._last_seq is None:
            if not command.brake:
                raise FrameError("no_session", f"command {command.seq} releases the brakes with no session open: "
                                               "a session starts braked")
            return
        problem = order_problem(command.seq, self._last_seq, "command")
        if problem is not None:
            raise problem

    def _reply(self, command: Command, sender: tuple) -> None:
        status = ((BRAKED if command.brake else 0) | (VALVE_CLOSED if self.valve else 0)
                  | (WATCHDOG if self.watchdog_tripped else 0)
                  | (SATURATED if np.any(np.abs(command.torque) > self.robot.force_max) else 0))
        frame = encode_reply(self._reply_seq, command.seq, self.q, self.q_dot, self._drive(command), status)
        self._reply_seq = (self._reply_seq + 1) % SEQ_MODULO
        if self._silent:
            return
        if self._reply_delay > 0:
            self._delayed.append((self._clock() + self._reply_delay, frame, sender))
            return
        fault = self._faults.popleft() if self._faults else None
        if fault == "reorder":
            self._held_reply = (frame, sender)
            return
        if fault == "drop":
            return
        if fault == "corrupt":
            frame = frame[:20] + bytes([frame[20] ^ 0xFF]) + frame[21:]
        elif fault == "truncate":
            frame = frame[: len(frame) // 2]
        self._transmit(frame, sender)
        if fault == "repeat":
            self._transmit(frame, sender)
        if self._held_reply is not None and fault != "reorder":
            held, self._held_reply = self._held_reply, None
            self._transmit(*held)

    def _send_delayed(self, now: float) -> None:
        while self._delayed and self._delayed[0][0] <= now:
            _, frame, sender = self._delayed.popleft()
            self._transmit(frame, sender)

    def _transmit(self, frame: bytes, sender: tuple) -> None:
        try:
            self._sock.sendto(frame, sender)
            self._counts["replies"] += 1
        except OSError:
            pass  # the driver went away: the watchdog brakes


def main(argv: list[str] | None = None) -> int:
    from vs_common.config_files import config_dir
    from vs_runtime.rosargs import load_params_file

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=9870)
    parser.add_argument("--rate", type=float, default=1000.0, help="model steps per second (Hz)")
    args = parser.parse_args(argv)
    robot = IcaroRobot.from_params(load_params_file(config_dir() / "icaro.yaml", "/icaro/board"))
    # the carriages at mid-stroke, at rest, brakes on
    with BoardEmulator(robot, (robot.q_min + robot.q_max) / 2, rate_hz=args.rate, host=args.host,
                       port=args.port) as board:
        print(f"I.Ca.Ro. board emulator on {board.address[0]}:{board.address[1]}", flush=True)
        try:
            threading.Event().wait()
        except KeyboardInterrupt:
            pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
