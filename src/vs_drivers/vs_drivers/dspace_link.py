"""UDP link between the I.Ca.Ro. torque driver and its real-time board (the seed's dSPACE DS1103).

Seed 002, section 2.1: the board drives the three linear modules, the motor brakes and the gripper's
solenoid valve. It gives no protocol, so this module defines one: the driver sends a command frame at a
fixed rate, the board applies it and answers each with a reply frame. The rule it serves: no torque
from a bad or stale frame, and brakes when either side falls silent.

All fields in network byte order (big-endian), the convention of UDP protocols; f32 is IEEE 754 single.

Command frame, driver to board (25 bytes)::

    offset size type    field
    0      2    u8[2]   magic "DS"
    2      1    u8      version 1
    3      1    u8      kind 1 (command)
    4      4    u32     seq: +1 every frame, 2**32 - 1 is followed by 0
    8      12   f32[3]  torque: carriage forces, N, joints in the model's order (vs_control.icaro.JOINT_NAMES)
    20     1    u8      flags: bit 0 brakes engaged (the board then applies no torque), bit 1 gripper
                        valve closed, bit 2 bit 1 is set (else the board leaves the valve as it is: a
                        restarted driver does not open a gripper that holds a part); the other bits 0
    21     4    u32     CRC-32 (zlib.crc32: IEEE 802.3, reflected, init and final XOR 0xFFFFFFFF) of bytes 0..20

Reply frame, board to driver, one per command frame applied (53 bytes)::

    0      4            magic, version 1, kind 2 (reply)
    4      4    u32     seq: the board's own, +1 every reply
    8      4    u32     echo: seq of the command frame this reply answers
    12     12   f32[3]  position of the carriages, m
    24     12   f32[3]  velocity, m/s
    36     12   f32[3]  torque applied (after the board's saturation and brakes), N
    48     1    u8      status: bit 0 brakes engaged, bit 1 valve closed, bit 2 the board's watchdog has
                        braked (no valid command frame for its time-out), bit 3 a torque was saturated;
                        the other bits 0
    49     4    u32     CRC-32 of bytes 0..48

CRC-32 rather than the CVS link's CRC-16: a UDP frame already passed the Ethernet FCS, so what the CRC
must catch is a wrong writer or a bug, and 32 bits make an accepted wrong frame 65536 times rarer for
four bytes more. Check value: zlib.crc32(b"123456789") == 0xCBF43926.

Sequence rules. The board applies a command frame only if its seq is ahead of the last one applied
(``repeated``, ``reordered`` otherwise; serial-number arithmetic over 2**32, so wrapping is forward).
A board that has braked for silence, or just started, takes the first frame with the brakes engaged as
the start of a new session, whatever its seq (a restarted driver); one that would release the brakes
cannot open a session, so an old moving frame replayed after a pause never moves the robot. The driver
takes a reply only if it echoes a command newer than the last reply taken (``reordered``,
``repeated``), one it has sent (``unknown_echo``), and sent no longer than ``max_age`` ago
(``stale``): the state it carries is then recent.
"""
from __future__ import annotations

import math
import random
import select
import socket
import struct
import threading
import time
import zlib
from collections import Counter, deque
from dataclasses import dataclass
from typing import Callable

import numpy as np
from numpy.typing import ArrayLike

MAGIC = b"DS"
VERSION = 1
KIND_COMMAND, KIND_REPLY = 1, 2
SEQ_MODULO = 1 << 32

BRAKE, VALVE, VALVE_SET = 0x01, 0x02, 0x04  # command flags
BRAKED, VALVE_CLOSED, WATCHDOG, SATURATED = 0x01, 0x02, 0x04, 0x08  # reply status bits

_COMMAND = struct.Struct("!2sBBI3fB")
_REPLY = struct.Struct("!2sBBII3f3f3fB")
_CRC = struct.Struct("!I")
COMMAND_SIZE = _COMMAND.size + _CRC.size
REPLY_SIZE = _REPLY.size + _CRC.size

# Why a frame is refused, in the order counters list them.
FRAME_REASONS = ("short", "long", "bad_header", "bad_crc", "bad_values")
ORDER_REASONS = ("repeated", "reordered", "unknown_echo", "stale")


class FrameError(ValueError):
    """A frame that must not be used; ``reason`` is the counter it goes to (FRAME_REASONS, ORDER_REASONS)."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class Command:
    seq: int
    torque: np.ndarray  # (3,) N
    brake: bool
    valve: bool | None  # closed; None: left as it is


@dataclass(frozen=True)
class Reply:
    seq: int
    echo: int
    position: np.ndarray  # (3,) m
    velocity: np.ndarray  # (3,) m/s
    applied: np.ndarray  # (3,) N
    status: int

    @property
    def braked(self) -> bool:
        return bool(self.status & BRAKED)

    @property
    def valve_closed(self) -> bool:
        return bool(self.status & VALVE_CLOSED)


def _seq(value: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < SEQ_MODULO:
        raise ValueError(f"a sequence number must be an integer in 0..{SEQ_MODULO - 1}, got {value!r}")
    return value


def _vector(values: ArrayLike, name: str) -> np.ndarray:
    v = np.asarray(values, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be 3 finite numbers, got {np.asarray(values).tolist()}")
    if np.any(np.abs(v) > np.finfo(np.float32).max):
        raise ValueError(f"{name} does not fit a float32: {v.tolist()}")
    return v


def _seal(body: bytes) -> bytes:
    return body + _CRC.pack(zlib.crc32(body))


def _open(data: bytes, size: int, kind: int) -> bytes:
    """The body of a frame of ``kind`` after the checks every frame gets; FrameError if it fails one."""
    if len(data) < size:
        raise FrameError("short", f"{len(data)} bytes, a frame of kind {kind} has {size}")
    if len(data) > size:
        raise FrameError("long", f"{len(data)} bytes, a frame of kind {kind} has {size}")
    header = MAGIC + bytes((VERSION, kind))
    if data[:4] != header:
        raise FrameError("bad_header", f"header {data[:4].hex(' ')}, expected {header.hex(' ')}")
    body = data[: size - _CRC.size]
    if zlib.crc32(body) != _CRC.unpack_from(data, size - _CRC.size)[0]:
        raise FrameError("bad_crc", "CRC mismatch")
    return body


def encode_command(seq: int, torque: ArrayLike, brake: bool, valve: bool | None) -> bytes:
    """The command frame (``valve``: closed, None to leave it); ValueError for content the board would refuse."""
    tau = _vector(torque, "torque")
    flags = (BRAKE if brake else 0) | (0 if valve is None else VALVE_SET | (VALVE if valve else 0))
    return _seal(_COMMAND.pack(MAGIC, VERSION, KIND_COMMAND, _seq(seq), *tau, flags))


def decode_command(data: bytes) -> Command:
    """One command frame; FrameError (never another exception) for any bytes that are not a valid one."""
    body = _open(bytes(data), COMMAND_SIZE, KIND_COMMAND)
    _, _, _, seq, t1, t2, t3, flags = _COMMAND.unpack(body)
    tau = np.array([t1, t2, t3])
    if not np.all(np.isfinite(tau)):
        raise FrameError("bad_values", f"torque is not finite: {tau.tolist()}")
    if flags & ~(BRAKE | VALVE | VALVE_SET) or (flags & VALVE and not flags & VALVE_SET):
        raise FrameError("bad_values", f"flag bits 0x{flags:02x}: unknown, or a valve bit without VALVE_SET")
    return Command(seq, tau, bool(flags & BRAKE), bool(flags & VALVE) if flags & VALVE_SET else None)


def encode_reply(seq: int, echo: int, position: ArrayLike, velocity: ArrayLike, applied: ArrayLike,
                 status: int) -> bytes:
    """The reply frame; ValueError for content the driver would refuse."""
    if isinstance(status, bool) or not isinstance(status, int) or status & ~0x0F or status < 0:
        raise ValueError(f"status must hold only the bits 0x0F, got {status!r}")
    fields = [x for v, name in ((position, "position"), (velocity, "velocity"), (applied, "applied"))
              for x in _vector(v, name)]
    return _seal(_REPLY.pack(MAGIC, VERSION, KIND_REPLY, _seq(seq), _seq(echo), *fields, status))


def decode_reply(data: bytes) -> Reply:
    """One reply frame; FrameError (never another exception) for any bytes that are not a valid one."""
    body = _open(bytes(data), REPLY_SIZE, KIND_REPLY)
    values = _REPLY.unpack(body)
    seq, echo, status = values[3], values[4], values[-1]
    arrays = np.array(values[5:14]).reshape(3, 3)
    if not np.all(np.isfinite(arrays)):
        raise FrameError("bad_values", f"state is not finite: {arrays.tolist()}")
    if status & ~0x0F:
        raise FrameError("bad_values", f"unknown status bits 0x{status:02x}")
    return Reply(seq, echo, arrays[0], arrays[1], arrays[2], status)


def seq_gap(seq: int, last: int) -> int:
    """How far ``seq`` is ahead of ``last`` (1 the next one); 0 equal; negative behind, by serial-number
    arithmetic (a gap of 2**31 or more forward is behind)."""
    gap = (seq - last) % SEQ_MODULO
    return gap if gap < SEQ_MODULO // 2 else gap - SEQ_MODULO


def order_problem(seq: int, last: int | None, what: str) -> FrameError | None:
    """None if ``seq`` may follow ``last`` (None: nothing taken yet), else the refusal."""
    if last is None:
        return None
    gap = seq_gap(seq, last)
    if gap == 0:
        return FrameError("repeated", f"{what} {seq} again")
    if gap < 0:
        return FrameError("reordered", f"{what} {seq} is {-gap} behind {last}")
    return None


# --------------------------------------------------------------------------- the driver's end


@dataclass(frozen=True)
class BoardState:
    """What the board last said, in the model's joint order."""

    position: np.ndarray
    velocity: np.ndarray
    applied: np.ndarray
    braked: bool
    valve_closed: bool
    board_watchdog: bool


class BoardLink:
    """The driver's end of the link: a thread sends a command frame every 1/``rate_hz`` s of wall time
    (to a connected UDP socket) and takes the board's replies in between.

    What each frame carries is the last :meth:`set_torque`, until :meth:`brake`, or until
    ``hold_after_s`` has passed since it was set (the node's executor may stall: the board must not
    keep a torque nobody renews), or while the board is silent: then zero torque and the brakes. A
    board silent for ``timeout_s`` (no reply taken) also forgets the set point, so the robot moves
    again only on a fresh :meth:`set_torque`; :meth:`state` is None meanwhile. The valve bit is
    :meth:`set_valve`'s, in every frame, brakes or not (a gripper holding a part keeps it); before
    the first, frames leave the valve as it is.

    ``missed`` counts the periods the thread was too late to send in (a loaded host). Replies are
    judged as the module docstring says; each refusal is counted by reason
    (:meth:`counts`) and the last one kept in ``last_error``. A socket error (the board's host
    unreachable) is counted in ``socket_errors`` and the thread carries on.
    """

    def __init__(self, host: str, port: int, *, rate_hz: float, timeout_s: float, hold_after_s: float,
                 max_age_s: float, clock: Callable[[], float] = time.monotonic) -> None:
        for name, value in (("rate_hz", rate_hz), ("timeout_s", timeout_s), ("hold_after_s", hold_after_s),
                            ("max_age_s", max_age_s)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        self.period_s, self.timeout_s = 1.0 / rate_hz, timeout_s
        self.hold_after_s, self.max_age_s = hold_after_s, max_age_s
        self._clock = clock
        self._lock = threading.Lock()
        self._torque: np.ndarray | None = None  # the set point, None: brakes
        self._torque_until = 0.0
        self._valve: bool | None = None  # the board's valve is left as it is until told
        self._state: BoardState | None = None
        self._heard: float | None = None
        self._counts: Counter = Counter({name: 0 for name in ("sent", "missed", "replies", "socket_errors",
                                                              "silences", *FRAME_REASONS, *ORDER_REASONS)})
        self.last_error = ""
        # (seq, time sent) of the frames a reply may still answer; more are too old whatever the rate
        self._sent: deque[tuple[int, float]] = deque(maxlen=max(8, int(max_age_s * rate_hz) + 8))
        self._next_seq = random.getrandbits(32)  # a restarted driver starts a new session, not an old one's seq
        self._last_echo: int | None = None
        try:
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._sock.connect((host, int(port)))
        except OSError as exc:
            raise RuntimeError(f"cannot reach the board at {host}:{port}: {exc}") from exc
        self._sock.setblocking(False)
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = threading.Thread(target=self._run, name="dspace_link", daemon=True)
        self._thread.start()

    # -- the node's side
    def set_torque(self, torque: ArrayLike) -> None:
        """Apply ``torque`` (N, 3) with the brakes released, for at most ``hold_after_s``."""
        tau = _vector(torque, "torque")
        with self._lock:
            self._torque, self._torque_until = tau, self._clock() + self.hold_after_s

    def brake(self) -> None:
        """Zero torque and the brakes, from the next frame on."""
        with self._lock:
            self._torque = None

    def set_valve(self, closed: bool) -> None:
        with self._lock:
            self._valve = bool(closed)

    def state(self) -> BoardState | None:
        """The board's last state, or None while it has not answered for ``timeout_s`` (or not yet)."""
        with self._lock:
            return None if self._silence_locked(self._clock()) else self._state

    def silence(self) -> str:
        """"" while the board answers, else why it counts as silent."""
        with self._lock:
            return self._silence_locked(self._clock())

    def counts(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counts)

    def close(self) -> None:
        """Send one last braked frame, stop the thread, close the socket; RuntimeError if the thread hangs."""
        thread, self._thread = self._thread, None
        if thread is None:
            return
        self.brake()
        self._stopping.set()
        thread.join(timeout=2.0)
        self._send()
        self._sock.close()
        if thread.is_alive():
            raise RuntimeError("the dSPACE link thread did not stop")

    # -- the thread
    def _silence_locked(self, now: float) -> str:
        if self._heard is None:
            return "the board has not answered yet"
        quiet = now - self._heard
        return "" if quiet <= self.timeout_s else \
            f"the board has not answered for {quiet:.3f} s (time-out {self.timeout_s} s)"

    def _run(self) -> None:
        next_send = self._clock()
        while not self._stopping.is_set():
            now = self._clock()
            if now >= next_send:
                self._send()
                # the next slot of the grid after now: a late thread does not burst to catch up, the board
                # wants the newest set point, not many
                slots = int((now - next_send) / self.period_s) + 1
                next_send += slots * self.period_s
                if slots > 1:
                    with self._lock:
                        self._counts["missed"] += slots - 1
            ready, _, _ = select.select([self._sock], [], [], max(0.0, next_send - self._clock()))
            if ready:
                self._receive()

    def _send(self) -> None:
        with self._lock:
            now = self._clock()
            silent = self._silence_locked(now)
            if silent and self._torque is not None:
                if self._heard is not None:
                    self._counts["silences"] += 1
                    self.last_error = silent
                self._torque = None  # the robot moves again only on a fresh set point
            moving = self._torque is not None and now <= self._torque_until
            frame = encode_command(self._next_seq, self._torque if moving else np.zeros(3), not moving, self._valve)
            self._sent.append((self._next_seq, now))
            self._next_seq = (self._next_seq + 1) % SEQ_MODULO
        try:
            self._sock.send(frame)
        except OSError as exc:
            with self._lock:
                self._counts["socket_errors"] += 1
                self.last_error = f"sending to the board: {exc}"
            return
        with self._lock:
            self._counts["sent"] += 1

    def _receive(self) -> None:
        while True:
            try:
                data = self._sock.recv(2048)
            except BlockingIOError:
                return
            except OSError as exc:  # ICMP port unreachable: no board listening yet
                with self._lock:
                    self._counts["socket_errors"] += 1
                    self.last_error = f"receiving from the board: {exc}"
                return
            with self._lock:
                try:
                    self._take(decode_reply(data), self._clock())
                except FrameError as exc:
                    self._counts[exc.reason] += 1
                    self.last_error = f"reply refused: {exc}"

    def _take(self, reply: Reply, now: float) -> None:
        problem = order_problem(reply.echo, self._last_echo, "reply echoes command")
        if problem is not None:
            raise problem
        newest = self._sent[-1][0] if self._sent else None
        if newest is None or seq_gap(newest, reply.echo) < 0:
            raise FrameError("unknown_echo", f"reply echoes command {reply.echo}, never sent (newest {newest})")
        sent = next((t for seq, t in self._sent if seq == reply.echo), None)
        if sent is None:  # ours, but sent before the oldest kept: older than max_age whatever the rate
            raise FrameError("stale", f"reply to command {reply.echo}, {seq_gap(newest, reply.echo)} frames ago")
        if now - sent > self.max_age_s:
            raise FrameError("stale", f"reply to a command sent {now - sent:.4f} s ago (max_age {self.max_age_s} s)")
        self._last_echo, self._heard = reply.echo, now
        self._counts["replies"] += 1
        self._state = BoardState(reply.position, reply.velocity, reply.applied, reply.braked, reply.valve_closed,
                                 bool(reply.status & WATCHDOG))

