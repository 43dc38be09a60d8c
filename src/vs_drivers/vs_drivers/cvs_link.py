"""Serial link from the I.Ca.Ro. vision unit (NI CVS-1456) to the controller (dSPACE DS1103).

Seed 002, sections 2.2 and 3.2: the CVS extracts the centroids of the target's four white circles
(blur, threshold, particle analysis) from every camera frame and "communicates with the dSPACE
control unit by a serial port, sending strings of binary data"; the controller runs at 1 kHz and
reads the newest vision data when it needs them. The seed gives no frame format, so this module
defines one. The rule it serves: the controller never acts on a corrupt or stale result.

Frame (one per processed camera frame; all multi-byte fields little-endian, n = number of points):

======== ===== ======== ==========================================================================
Offset   Size  Type     Field
======== ===== ======== ==========================================================================
0        2     u8[2]    sync: 0xA5 0x5A
2        1     u8       version/kind: 0x11 (high nibble version 1, low nibble kind 1 = centroids)
3        2     u16      seq: +1 for every frame sent, 65535 is followed by 0
5        4     u32      capture_us: capture time of the camera frame, microseconds since the CVS
                        started; wraps at 2**32 (71.6 min)
9        1     u8       status: 0 OK, target lost: 1 no particle, 2 wrong particle count,
                        3 a particle touches the image border, 4 camera / acquisition fault
10       1     u8       n: number of points, 0..8 (OK needs n >= 1; a lost frame may carry
                        whatever particles were found)
11 + 8i  4     f32      u of point i (i = 0..n-1): centroid column, pixels, origin at the top-left
                        image corner, u to the right
15 + 8i  4     f32      v of point i: centroid row, pixels, v downwards
11 + 8n  2     u16      crc: CRC-16/CCITT-FALSE of bytes 2 .. 10 + 8n (everything after the sync)
======== ===== ======== ==========================================================================

A frame is 13 + 8n bytes (45 with the target's four centroids, 77 at most). Frames go back to
back, each in one write; the receiver tolerates anything between them.

For the LabVIEW sender: build the bytes after the sync with Flatten To String set to
little-endian byte order (its default is big-endian; Type Cast is always big-endian, so do not use
it), without size prefixes, u and v as SGL. LabVIEW has no CRC-16 primitive; CRC-16/CCITT-FALSE
is, over the bytes in order::

    crc = 0xFFFF
    for each byte b:  crc = crc XOR (b << 8)
                      repeat 8 times: crc = ((crc << 1) XOR 0x1021) if crc AND 0x8000 else (crc << 1)
                      crc = crc AND 0xFFFF

Check value: CRC of the ASCII bytes "123456789" is 0x29B1. Example, seq 1, capture_us 33333, OK,
the centroids (512, 384), (542, 384), (542, 414), (512, 414)::

    a5 5a 11 01 00 35 82 00 00 00 04 00 00 00 44 00 00 c0 43 00 80 07 44 00 00 c0 43 00 80 07 44
    00 00 cf 43 00 00 00 44 00 00 cf 43 60 55

Serial settings are the sender's and :class:`VisionLink`'s arguments (8N1 assumed). Size the
baud rate for the frame rate: 45 bytes at 30 frames/s are 13.5 kbit/s with start and stop bits,
beyond 9600 baud; 115200 baud moves a frame in 3.9 ms.

The receiving side drops a frame whose sync, version/kind, length, CRC or content is invalid
(NaN or infinite coordinate, unknown status, OK without points, point outside the image when the
image size is given), and a frame that repeats the previous sequence number (a stuck sender must
not look alive). Freshness is judged by arrival time at the receiver: the CVS clock
(``capture_us``) is not synchronised with the controller's.
"""
from __future__ import annotations

import binascii
import math
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass, replace
from enum import IntEnum
from typing import Callable, Protocol, Sequence

import serial

SYNC = b"\xa5\x5a"
VERSION = 1
KIND_CENTROIDS = 1
KIND_BYTE = (VERSION << 4) | KIND_CENTROIDS
MAX_POINTS = 8
_HEADER = struct.Struct("<2sBHIBB")  # sync, version/kind, seq, capture_us, status, n
HEADER_SIZE = _HEADER.size
CRC_SIZE = 2
MIN_FRAME_SIZE = HEADER_SIZE + CRC_SIZE
SEQ_MODULO = 1 << 16
CAPTURE_MODULO = 1 << 32

# Receiver-side rejection and sequence counters, in the order diagnostics list them.
COUNTER_NAMES = ("frames", "garbage_bytes", "bad_kind", "bad_length", "bad_crc", "truncated", "bad_values",
                 "repeated", "out_of_order", "dropped", "seq_resets")


class Status(IntEnum):
    """The CVS's verdict on one camera frame."""

    OK = 0
    NO_PARTICLE = 1
    WRONG_COUNT = 2
    AT_BORDER = 3
    CAMERA_FAULT = 4


class FrameError(ValueError):
    """A frame that must not be used; ``reason`` is the receiver counter it goes to."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class VisionFrame:
    """One decoded vision result.

    ``received_s`` is the arrival time on the receiver's clock, set by :class:`VisionLink`
    (None from :func:`decode_frame` and :class:`FrameParser`, which do not know the time).
    """

    seq: int
    capture_us: int
    status: Status
    points: tuple[tuple[float, float], ...]
    received_s: float | None = None

    @property
    def ok(self) -> bool:
        return self.status is Status.OK


def crc16_ccitt_false(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, not reflected, no final XOR)."""
    # binascii.crc_hqx is exactly this polynomial, unreflected; the init value makes it CCITT-FALSE.
    return binascii.crc_hqx(data, 0xFFFF)


def seal(body: bytes) -> bytes:
    """Sync + ``body`` (version/kind .. last point) + its CRC: a frame, whatever the body holds.

    :func:`encode_frame` is the checked way to build one; this is for senders of deliberately
    invalid content (tests).
    """
    return SYNC + bytes(body) + struct.pack("<H", crc16_ccitt_false(body))


def _status(value: int) -> Status:
    try:
        return Status(value)
    except ValueError:
        raise FrameError("bad_values", f"unknown status code {value}") from None


def _check_points(status: Status, points: Sequence[tuple[float, float]],
                  image_size: tuple[int, int] | None) -> None:
    if status is Status.OK and not points:
        raise FrameError("bad_values", "status OK without any point")
    for i, (u, v) in enumerate(points):
        if not (math.isfinite(u) and math.isfinite(v)):
            raise FrameError("bad_values", f"point {i} is not finite: ({u}, {v})")
        # Either pixel convention (centres at integers or corners at integers) stays within [0, size].
        if image_size is not None and not (0.0 <= u <= image_size[0] and 0.0 <= v <= image_size[1]):
            width, height = image_size
            raise FrameError("bad_values", f"point {i} ({u}, {v}) is outside the {width}x{height} image")


def encode_frame(seq: int, capture_us: int, status: Status | int,
                 points: Sequence[tuple[float, float]]) -> bytes:
    """The frame carrying one result; ValueError for content a receiver would reject."""
    for name, value, modulo in (("seq", seq, SEQ_MODULO), ("capture_us", capture_us, CAPTURE_MODULO)):
        if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < modulo:
            raise ValueError(f"{name} must be an integer in 0..{modulo - 1}, got {value!r}")
    if len(points) > MAX_POINTS:
        raise ValueError(f"at most {MAX_POINTS} points fit a frame, got {len(points)}")
    pts = [(float(u), float(v)) for u, v in points]
    _check_points(_status(status), pts, None)
    try:
        coords = struct.pack(f"<{2 * len(pts)}f", *(c for p in pts for c in p))
    except OverflowError:
        raise ValueError(f"a coordinate does not fit a float32: {pts}") from None
    return seal(_HEADER.pack(SYNC, KIND_BYTE, seq, capture_us, status, len(pts))[len(SYNC):] + coords)


def frame_size(header: bytes) -> int:
    """Total size of the frame starting with ``header`` (at least HEADER_SIZE bytes, sync first).

    FrameError ``bad_kind`` / ``bad_length`` when the header cannot start a valid frame, decided
    before the rest arrives so a damaged header never holds valid frames back.
    """
    if header[2] != KIND_BYTE:
        raise FrameError("bad_kind", f"version/kind byte 0x{header[2]:02x}, expected 0x{KIND_BYTE:02x}")
    n = header[HEADER_SIZE - 1]
    if n > MAX_POINTS:
        raise FrameError("bad_length", f"{n} points declared, at most {MAX_POINTS}")
    return MIN_FRAME_SIZE + 8 * n


def decode_frame(data: bytes, image_size: tuple[int, int] | None = None) -> VisionFrame:
    """Decode exactly one frame; FrameError (its ``reason`` a receiver counter) if it is not valid.

    With ``image_size`` (width, height) points outside the image are rejected too.
    """
    data = bytes(data)
    if len(data) < HEADER_SIZE or data[: len(SYNC)] != SYNC:
        raise FrameError("bad_length", f"not a frame start: {data[:HEADER_SIZE].hex(' ')}")
    size = frame_size(data)
    if len(data) != size:
        raise FrameError("bad_length", f"frame declares {size} bytes, got {len(data)}")
    (crc,) = struct.unpack_from("<H", data, size - CRC_SIZE)
    if crc16_ccitt_false(data[len(SYNC) : size - CRC_SIZE]) != crc:
        raise FrameError("bad_crc", "CRC mismatch")
    _, _, seq, capture_us, status_code, n = _HEADER.unpack_from(data)
    coords = struct.unpack_from(f"<{2 * n}f", data, HEADER_SIZE)
    points = tuple(zip(coords[0::2], coords[1::2]))
    status = _status(status_code)
    _check_points(status, points, image_size)
    return VisionFrame(seq, capture_us, status, points)


def _image_size(image_size: tuple[int, int] | None) -> tuple[int, int] | None:
    if image_size is None:
        return None
    if (len(image_size) != 2
            or not all(isinstance(s, int) and not isinstance(s, bool) and s > 0 for s in image_size)):
        raise ValueError(f"image_size must be (width, height) in whole pixels > 0, got {image_size!r}")
    return tuple(image_size)


class FrameParser:
    """Streaming frame finder: feed arbitrary chunks, get every valid new frame, in order.

    Rejections are counted by reason (:data:`COUNTER_NAMES`, read with :meth:`counters`):
    ``bad_kind`` / ``bad_length`` for a header that cannot start a frame (decided at once),
    ``bad_crc``, or ``truncated`` when the failed frame's span holds another sync (a cut frame
    that ran into the next one), ``bad_values`` for a frame with a valid CRC but unusable content,
    ``repeated`` for a frame with the previous sequence number. After a header or CRC failure the
    search restarts one byte after the rejected sync, so a good frame inside the rejected span is
    still found. ``garbage_bytes`` counts bytes skipped outside any frame with a valid CRC.

    ``dropped`` counts sequence numbers missing between accepted frames, whatever lost them (the
    line, or a rejection here). A frame behind the last one (a forward gap of half the range or
    more) is either an old frame come again (a replay, a loop in the line) or the first of a CVS
    that restarted: sequence numbers alone cannot tell, so it is never served (``out_of_order``),
    and only a second frame that follows it in sequence confirms the restart (``seq_resets``):
    10, 11, 10, 12 serves 10, 11, 12; a restart 1200, 0, 1 serves 1200, 1. Two old frames come
    again in order (10, 11 after 12) look exactly like a restart and are served.
    """

    def __init__(self, image_size: tuple[int, int] | None = None) -> None:
        self.image_size = _image_size(image_size)
        self._buf = bytearray()
        self._counts = dict.fromkeys(COUNTER_NAMES, 0)
        self._last_seq: int | None = None
        self._behind: int | None = None  # the last frame seen behind _last_seq: a restart, if one follows it

    def counters(self) -> dict[str, int]:
        return dict(self._counts)

    @property
    def pending(self) -> int:
        """Bytes held back waiting for the rest of a frame."""
        return len(self._buf)

    def reset(self) -> None:
        """Start afresh after a reconnection: drop a partial frame (counted as garbage), whose rest
        will never come, and forget the last sequence number, as the sender may have restarted too."""
        self._discard(len(self._buf))
        self._last_seq = self._behind = None

    def feed(self, data: bytes) -> list[VisionFrame]:
        """Add received bytes; return the frames they completed that are valid and new."""
        buf = self._buf
        buf.extend(data)
        out: list[VisionFrame] = []
        while True:
            start = buf.find(SYNC)
            if start < 0:
                # A trailing first sync byte may be the start of the next frame.
                self._discard(len(buf) - (1 if buf.endswith(SYNC[:1]) else 0))
                return out
            self._discard(start)
            if len(buf) < HEADER_SIZE:
                return out
            try:
                size = frame_size(buf)
            except FrameError as exc:
                self._reject(exc.reason, 1)
                continue
            if len(buf) < size:
                return out
            try:
                frame = decode_frame(buf[:size], self.image_size)
            except FrameError as exc:
                if exc.reason == "bad_crc":
                    self._reject("truncated" if buf.find(SYNC, len(SYNC), size) >= 0 else "bad_crc", 1)
                else:  # a real frame (its CRC holds) with bad content: skip it whole
                    self._reject(exc.reason, 0)
                    del buf[:size]
                continue
            del buf[:size]
            if self._in_sequence(frame.seq):
                self._counts["frames"] += 1
                out.append(frame)

    def _in_sequence(self, seq: int) -> bool:
        if self._last_seq is not None:
            gap = (seq - self._last_seq) % SEQ_MODULO
            if gap == 0:
                self._counts["repeated"] += 1
                return False
            if gap < SEQ_MODULO // 2:
                self._counts["dropped"] += gap - 1
            elif self._behind is not None and seq == (self._behind + 1) % SEQ_MODULO:
                self._counts["seq_resets"] += 1
            else:
                self._behind = seq
                self._counts["out_of_order"] += 1
                return False
        self._last_seq, self._behind = seq, None
        return True

    def _reject(self, reason: str, skip: int) -> None:
        self._counts[reason] += 1
        self._discard(skip)

    def _discard(self, n: int) -> None:
        if n > 0:
            self._counts["garbage_bytes"] += n
            del self._buf[:n]


# --------------------------------------------------------------------------- receiving side


_RECENT_FRAMES = 4  # frames kept so latest() can skip one stamped after the caller read its clock


class VisionLink:
    """The controller's end of the CVS serial line.

    A background thread reads the port (pyserial, ``timeout_s`` per read: the longest it takes to
    notice :meth:`close`) and stamps each frame with ``clock()`` when its last byte arrives; the
    caller's :meth:`latest` only takes a lock, so a 1 kHz loop never waits for the line. A port
    failure (unplugged adapter) is counted in ``port_errors`` and kept in :attr:`last_error`; the
    thread reopens the same path every ``retry_s`` (a successful reopen counts in ``reconnects``),
    and until then no new frame arrives, so :meth:`latest` goes stale on its own.
    """

    def __init__(self, port: str, baud: int, timeout_s: float, *, clock: Callable[[], float] = time.monotonic,
                 image_size: tuple[int, int] | None = None, retry_s: float = 1.0) -> None:
        if isinstance(baud, bool) or not isinstance(baud, int) or baud <= 0:
            raise ValueError(f"baud must be a positive integer, got {baud!r}")
        for name, value in (("timeout_s", timeout_s), ("retry_s", retry_s)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0 (s), got {value!r}")
        self.path = port
        self._clock = clock
        self._timeout_s = float(timeout_s)
        self._retry_s = float(retry_s)
        self._parser = FrameParser(image_size)
        self._recent: deque[VisionFrame] = deque(maxlen=_RECENT_FRAMES)
        self._lock = threading.Lock()
        self._stopping = threading.Event()
        self._port_errors = 0
        self._reconnects = 0
        self._last_error = ""
        try:
            self._port = serial.Serial(port, baudrate=baud, timeout=self._timeout_s)
        except (OSError, ValueError) as exc:
            raise RuntimeError(f"cannot open the CVS serial port {port}: {exc}") from exc
        self._thread: threading.Thread | None = threading.Thread(target=self._run, name="cvs_link", daemon=True)
        self._thread.start()

    def latest(self, now_s: float, max_age_s: float) -> VisionFrame | None:
        """The newest valid frame that arrived at most ``max_age_s`` before ``now_s``, else None.

        ``now_s`` must come from the link's clock. Frames stamped after ``now_s`` (arrived while
        the caller was between reading its clock and this call) are skipped, not taken as fresh;
        a frame reporting a lost target is returned too: check ``ok``.
        """
        if not math.isfinite(now_s):
            raise ValueError(f"now_s must be finite, got {now_s!r}")
        if not (math.isfinite(max_age_s) and max_age_s > 0):
            raise ValueError(f"max_age_s must be finite and > 0, got {max_age_s!r}")
        with self._lock:
            recent = tuple(self._recent)
        for frame in reversed(recent):
            if frame.received_s <= now_s:
                return frame if now_s - frame.received_s <= max_age_s else None
        return None

    def counters(self) -> dict[str, int]:
        """The parser's counters plus ``port_errors`` and ``reconnects``."""
        with self._lock:
            return {**self._parser.counters(), "port_errors": self._port_errors, "reconnects": self._reconnects}

    @property
    def last_error(self) -> str:
        """The most recent port failure ("" if none yet)."""
        with self._lock:
            return self._last_error

    def close(self) -> None:
        """Stop the reader thread and close the port; RuntimeError if the thread does not stop."""
        thread, self._thread = self._thread, None
        if thread is None:
            return
        self._stopping.set()
        thread.join(timeout=self._timeout_s + 2.0)
        self._port.close()
        if thread.is_alive():
            raise RuntimeError(f"the CVS link reader on {self.path} did not stop")

    def __enter__(self) -> "VisionLink":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _run(self) -> None:
        try:
            while not self._stopping.is_set():
                self._read_once()
        except Exception as exc:  # a bug must leave a visibly failed, stale link, not a silent one
            with self._lock:
                self._last_error = f"reader thread failed: {exc!r}"

    def _read_once(self) -> None:
        try:
            if not self._port.is_open:
                self._port.open()
                with self._lock:
                    self._parser.reset()
                    self._reconnects += 1
            data = self._port.read(self._port.in_waiting or 1)
        except OSError as exc:  # pyserial's SerialException is an OSError
            with self._lock:
                if self._port.is_open:  # a failure of a working port, not of a reopen attempt
                    self._port_errors += 1
                self._last_error = f"{type(exc).__name__}: {exc}"
            self._port.close()
            self._stopping.wait(self._retry_s)
            return
        if not data:
            return
        now = self._clock()
        with self._lock:
            for frame in self._parser.feed(data):
                self._recent.append(replace(frame, received_s=now))


# --------------------------------------------------------------------------- sending side


class Writable(Protocol):
    def write(self, data: bytes) -> int | None: ...


class CvsEmulator:
    """The CVS's sending side, for tests and simulation: :meth:`send` writes one frame to ``port``.

    ``port`` is anything with ``write(bytes)``: a pyserial port, or the master end of a pty opened
    with ``os.fdopen(fd, "wb", buffering=0)``. ``capture_us`` defaults to microseconds of
    ``clock`` since construction, like the CVS's own counter. Faults apply to the next frames
    sent: :meth:`corrupt_next` (one byte flipped), :meth:`truncate_next`, :meth:`inject_garbage`,
    :meth:`repeat_next` (previous sequence number again), :meth:`skip_next` (sequence numbers
    left out, as if frames were lost). Not thread-safe: one sender thread.
    """

    def __init__(self, port: Writable, *, clock: Callable[[], float] = time.monotonic, first_seq: int = 0) -> None:
        if isinstance(first_seq, bool) or not isinstance(first_seq, int) or not 0 <= first_seq < SEQ_MODULO:
            raise ValueError(f"first_seq must be an integer in 0..{SEQ_MODULO - 1}, got {first_seq!r}")
        self._port = port
        self._clock = clock
        self._t0 = clock()
        self._next_seq = first_seq
        self._corrupt_left = 0
        self._corrupt_offset = -CRC_SIZE - 1
        self._truncate_left = 0
        self._truncate_keep: int | None = None
        self._garbage = bytearray()
        self._repeat_left = 0
        self._skip = 0

    def send(self, points: Sequence[tuple[float, float]], status: Status | int = Status.OK,
             capture_us: int | None = None) -> bytes:
        """Encode and write one frame (faults applied); returns the bytes written."""
        if capture_us is None:
            capture_us = round((self._clock() - self._t0) * 1e6) % CAPTURE_MODULO
        self._next_seq = (self._next_seq + self._skip) % SEQ_MODULO
        self._skip = 0
        if self._repeat_left:
            self._repeat_left -= 1
            seq = (self._next_seq - 1) % SEQ_MODULO
        else:
            seq = self._next_seq
            self._next_seq = (seq + 1) % SEQ_MODULO
        frame = bytearray(encode_frame(seq, capture_us, status, points))
        if self._corrupt_left:
            self._corrupt_left -= 1
            if not -len(frame) <= self._corrupt_offset < len(frame):
                raise ValueError(f"corrupt offset {self._corrupt_offset} is outside this {len(frame)}-byte frame")
            frame[self._corrupt_offset] ^= 0xFF
        elif self._truncate_left:
            self._truncate_left -= 1
            keep = len(frame) // 2 if self._truncate_keep is None else self._truncate_keep
            if keep >= len(frame):
                raise ValueError(f"truncating to {keep} bytes leaves this {len(frame)}-byte frame whole")
            del frame[keep:]
        out = bytes(self._garbage) + bytes(frame)
        self._garbage.clear()
        self._port.write(out)
        return out

    def corrupt_next(self, n: int = 1, offset: int = -CRC_SIZE - 1) -> None:
        """Flip (XOR 0xFF) the byte at ``offset`` (negative: from the end) of each of the next ``n`` frames.

        The default is the last byte before the CRC: a point's sign and exponent, or the count n.
        """
        if isinstance(offset, bool) or not isinstance(offset, int):
            raise ValueError(f"offset must be an integer, got {offset!r}")
        self._corrupt_left += _count(n)
        self._corrupt_offset = offset

    def truncate_next(self, n: int = 1, keep: int | None = None) -> None:
        """Send only the first ``keep`` bytes (default half) of each of the next ``n`` frames."""
        if keep is not None and (isinstance(keep, bool) or not isinstance(keep, int) or keep < 1):
            raise ValueError(f"keep must be an integer >= 1, got {keep!r}")
        self._truncate_left += _count(n)
        self._truncate_keep = keep

    def inject_garbage(self, data: bytes) -> None:
        """Send ``data`` just before the next frame."""
        self._garbage.extend(data)

    def repeat_next(self, n: int = 1) -> None:
        """Give the next ``n`` frames the sequence number of the frame sent before them."""
        self._repeat_left += _count(n)

    def skip_next(self, n: int = 1) -> None:
        """Leave out ``n`` sequence numbers before the next frame."""
        self._skip += _count(n)


def _count(n: int) -> int:
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"fault count must be an integer >= 1, got {n!r}")
    return n
