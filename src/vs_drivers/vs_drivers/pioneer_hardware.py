"""The real MARCO below the Pioneer driver node: ARCOS to the Pioneer 2 base, VISCA to the EVI head.

One background thread owns both serial links. Each cycle it sends the newest base command
(VEL + RVEL) if it changed and the head command, keeps the P2OS watchdog fed, asks the head where
it is a few times a second, and waits up to ``POLL_S`` for the next SIP (the base streams one
every 100 ms), so the loop paces itself on the serial read timeouts.

The base stops by itself when this process dies (the P2OS watchdog, 2 s); a VISCA head given a
Pan-tiltDrive direction would pan on to the end of its range. So a head rate goes out as a
RelativePosition ``head.horizon`` seconds ahead at that speed (ViscaCamera.pan_tilt_ahead),
renewed every third of the horizon: the head moves on smoothly while the thread runs and stops
by itself within ``head.horizon`` of the last renewal when it does not (rate x horizon of drift
at most, 3 deg at 10 deg/s with the default 0.3 s). A stall of the thread longer than two thirds
of the horizon (a head that stops answering, a port that blocks) halts the head for a moment.

The node's executor thread only swaps commands and snapshots in and out under a lock, so every
public method returns at once.

A link is declared lost when the base sends no SIP for ``SIP_SILENCE_S`` or the head misses
``HEAD_TIMEOUTS_LOST`` replies in a row (or a port fails). The device is then told to stop anyway
(it may still hear), a ``write`` to that link and ``stop`` raise RuntimeError with the reason (also
in ``faults()["base_link"]`` / ``["head_link"]``), and the thread retries the handshake
every ``RETRY_S``; a successful retry counts in ``faults()["base_reconnects"]`` /
``["head_reconnects"]`` and the link resumes stopped, moving again only on a new command. After a
base reconnect odometry carries on from the robot's counters (it jumps if the robot reset them).

The price of one thread with synchronous clients: while the head is not answering, each VISCA
exchange holds the base's commands back by up to ``serial_timeout`` (three times before the head
is declared lost, then once per reconnection attempt). The P2OS watchdog (2 s) still bounds what
happens to the base if this thread stalls altogether.

Parameters (the node's): ``base.port``, ``base.baud``, ``head.port``, ``head.baud``,
``head.horizon`` (s, default ``HEAD_HORIZON_S``, at least ``MIN_HEAD_HORIZON_S``) and
``serial_timeout`` (s): the longest wait for one reply (SYNC echo, VISCA ACK / Completion / answer).
"""
from __future__ import annotations

import math
import threading
import time
import serial

from vs_drivers.arcos import ArcosClient, ArcosError, ArcosTimeout
from vs_drivers.hardware_interface import HardwareInterface, Stamp
from vs_drivers.pioneer_backend import BaseCommand, PioneerCommand, PioneerState
from vs_drivers.visca import (EVI_D30, PanTiltModel, ViscaCamera, ViscaError, ViscaProtocolError, ViscaTimeout,
                               speed_code)

READ_TIMEOUT_S = 0.02  # one serial read: the granularity of every wait in the I/O thread
POLL_S = 0.04  # longest wait for a SIP per cycle: bounds the latency of a new command
PULSE_S = 0.5  # keep-alive when nothing else went to the base (P2OS watchdog: 2 s)
REFRESH_S = 1.0  # re-send an unchanged base command: ARCOS has no ACK, a lost VEL 0 must not stick
HEAD_POLL_S = 0.2  # Pan-tiltPosInq period
HEAD_HORIZON_S = 0.3  # how far ahead a head rate is commanded, s: the drift if this process dies
MIN_HEAD_HORIZON_S = 0.15  # renewed every third of it, and a cycle takes up to POLL_S plus the VISCA exchanges
SIP_SILENCE_S = 1.0  # no SIP for this long: the base link is lost
HEAD_TIMEOUTS_LOST = 3  # VISCA timeouts in a row: the head link is lost
RETRY_S = 1.0  # between reconnection attempts
HANDSHAKE_ATTEMPTS = 3  # full SYNC0-2 cycles tried when starting

_IO_ERRORS = (ArcosError, ViscaError, ViscaTimeout, ViscaProtocolError, OSError)  # pyserial's errors are OSErrors


class _LinkLost(Exception):
    """The device behind a link stopped answering; the message says how."""


def _open_port(path: str, baud: int, what: str) -> serial.Serial:
    try:
        return serial.Serial(path, baudrate=baud, timeout=READ_TIMEOUT_S)
    except (OSError, ValueError) as exc:
        raise RuntimeError(f"cannot open the {what} serial port {path}: {exc}") from exc


def _reopen(port: serial.Serial) -> None:
    # A port that failed (unplugged USB adapter) must be reopened before it works again.
    port.close()
    port.open()


class _BaseLink:
    """The ARCOS session with the Pioneer base; used by one thread at a time."""

    what = "base"

    def __init__(self, path: str, baud: int, reply_timeout_s: float) -> None:
        self.path = path
        self.reply_timeout_s = reply_timeout_s
        self.port = _open_port(path, baud, "Pioneer base")
        self.client = ArcosClient(self.port, read_timeout_s=READ_TIMEOUT_S)
        self.sip = None  # newest StandardSip (odometry unwrapped)
        self.sip_losses = 0
        self.reconnects = 0
        self._sent: tuple[int, int] | None = None
        self._last_sent = self._last_write = self._last_sip = 0.0

    def handshake(self, attempts: int) -> None:
        """SYNC0-2, OPEN, ENABLE; then the first command sent is whatever is wanted (zero at first)."""
        self.client.connect(timeout_s=attempts * self.reply_timeout_s, step_timeout_s=self.reply_timeout_s)
        self.sip = self.client.open(timeout_s=SIP_SILENCE_S)
        self.sip = self.client.enable_motors(True, timeout_s=SIP_SILENCE_S)
        self._sent = None
        self._last_write = self._last_sip = time.monotonic()

    def reconnect(self) -> None:
        self.client.parser.reset()
        _reopen(self.port)
        self.handshake(2)  # two SYNC cycles: one may be spent closing the session the robot kept open

    def send(self, v_mps: float, w_radps: float) -> None:
        # Compare in the protocol's units (1 mm/s, 1 deg/s): a change below them sends nothing new.
        key = (round(v_mps * 1000.0), round(math.degrees(w_radps)))
        now = time.monotonic()
        if key != self._sent or now - self._last_sent > REFRESH_S:
            self.client.set_velocity(v_mps, w_radps)
            self._sent, self._last_sent, self._last_write = key, now, now
        elif now - self._last_write > PULSE_S:
            self.client.pulse()
            self._last_write = now

    def read(self) -> bool:
        """Wait up to POLL_S for SIPs; True if a new one arrived."""
        try:
            self.sip = self.client.poll(POLL_S)
        except ArcosTimeout:
            silence = time.monotonic() - self._last_sip
            if silence > SIP_SILENCE_S:
                self.sip_losses += 1
                raise _LinkLost(f"no SIP for {silence:.1f} s") from None
            return False
        self._last_sip = time.monotonic()
        return True

    def halt(self) -> list[str]:
        try:
            self.client.set_velocity(0.0, 0.0)
        except _IO_ERRORS as exc:
            return [f"base VEL 0 / RVEL 0: {exc}"]
        return []

    def release(self) -> list[str]:
        problems = []
        try:
            self.client.enable_motors(False, timeout_s=SIP_SILENCE_S)
        except _IO_ERRORS as exc:
            problems.append(f"base motors not confirmed disabled: {exc}")
        try:
            self.client.close()
        except _IO_ERRORS as exc:
            problems.append(f"base CLOSE: {exc}")
        self.port.close()
        return problems

    def faults(self) -> dict:
        c = self.client
        return {"base_bad_checksum": c.bad_checksum, "base_bad_length": c.bad_length, "base_truncated": c.truncated,
                "base_garbage_bytes": c.garbage_bytes, "base_unexpected_packets": c.unexpected_packets,
                "base_sips": c.sips_received, "base_sip_timeouts": self.sip_losses,
                "base_reconnects": self.reconnects}


class _HeadLink:
    """The VISCA link to the EVI pan/tilt head; used by one thread at a time."""

    what = "head"

    def __init__(self, path: str, baud: int, reply_timeout_s: float, horizon_s: float = HEAD_HORIZON_S,
                 model: PanTiltModel = EVI_D30) -> None:
        self.path = path
        self.horizon_s = horizon_s
        self.port = _open_port(path, baud, "EVI head")
        self.camera = ViscaCamera(self.port, model=model, reply_timeout_s=reply_timeout_s,
                                  read_timeout_s=READ_TIMEOUT_S)
        self.pan = self.tilt = self.pan_rate = self.tilt_rate = 0.0
        self.errors = 0
        self.timeouts = 0
        self.reconnects = 0
        self._timeouts_in_row = 0
        self._sent: tuple[int, int] | None = None
        self._renew_at = 0.0  # when the move ahead must be sent again
        self._next_poll = 0.0
        self._last_fix: float | None = None  # time of the last position answer

    def handshake(self) -> None:
        self.camera.address_set()
        self.camera.if_clear()
        self._sent = None
        self._last_fix = None
        self._poll_position()

    def reconnect(self) -> None:
        _reopen(self.port)
        self.handshake()

    def step(self, pan_radps: float, tilt_radps: float) -> None:
        """Send the move ahead if its speed codes changed or it is due for renewal (a stop once);
        ask the position when due. Raises _LinkLost."""
        m = self.camera.model
        key = (_signed_code(pan_radps, m.pan_radps_per_code, m.pan_max_code),
               _signed_code(tilt_radps, m.tilt_radps_per_code, m.tilt_max_code))
        try:
            now = time.monotonic()
            if key != self._sent or (key != (0, 0) and now >= self._renew_at):
                self.camera.pan_tilt_ahead(pan_radps, tilt_radps, self.horizon_s)
                self._sent, self._renew_at = key, now + self.horizon_s / 3.0
            if time.monotonic() >= self._next_poll:
                self._poll_position()
        except ViscaTimeout as exc:
            self.timeouts += 1
            self._timeouts_in_row += 1
            if self._timeouts_in_row >= HEAD_TIMEOUTS_LOST:
                raise _LinkLost(f"{self._timeouts_in_row} VISCA timeouts in a row ({exc})") from exc
            return
        except ViscaError:
            self.errors += 1  # the drive stays unsent, so it is retried next cycle
        except ViscaProtocolError:
            pass  # counted by the camera as a bad answer
        self._timeouts_in_row = 0

    def _poll_position(self) -> None:
        asked = time.monotonic()
        self._next_poll = asked + HEAD_POLL_S
        pan, tilt = self.camera.position()
        # The answer describes the head somewhere between the question and the answer.
        fix = 0.5 * (asked + time.monotonic())
        if self._last_fix is not None and fix > self._last_fix:
            dt = fix - self._last_fix
            self.pan_rate, self.tilt_rate = (pan - self.pan) / dt, (tilt - self.tilt) / dt
        else:
            self.pan_rate = self.tilt_rate = 0.0
        self.pan, self.tilt, self._last_fix = pan, tilt, fix

    def halt(self) -> list[str]:
        try:
            self.camera.stop()
        except _IO_ERRORS as exc:
            return [f"head stop: {exc}"]
        return []

    def release(self) -> list[str]:
        self.port.close()
        return []

    def faults(self) -> dict:
        c = self.camera
        return {"head_truncated": c.truncated, "head_malformed": c.malformed, "head_bad_answers": c.bad_answers,
                "head_garbage_bytes": c.garbage_bytes, "head_stray_replies": c.stray_replies,
                "head_errors": self.errors, "head_timeouts": self.timeouts, "head_reconnects": self.reconnects}


def _signed_code(rate: float, radps_per_code: float, max_code: int) -> int:
    code = speed_code(rate, radps_per_code, max_code)
    return code if rate >= 0 else -code


def _finite(values: tuple[float, ...], what: str) -> None:
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"{what} must be finite, got {values}")


class HardwareBackend(HardwareInterface[PioneerCommand, PioneerState]):
    """The Pioneer over the two serial ports named in ``params`` (see the module docstring).

    Construction opens both ports and completes both handshakes (RuntimeError naming the port
    otherwise), leaving the base with motors enabled and both devices stopped.
    """

    def __init__(self, params: dict, logger) -> None:
        timeout = params["serial_timeout"]
        if not (isinstance(timeout, (int, float)) and math.isfinite(timeout) and timeout > 0):
            raise ValueError(f"serial_timeout must be a finite number > 0 (s), got {timeout!r}")
        for key in ("base.baud", "head.baud"):
            if isinstance(params[key], bool) or not isinstance(params[key], int) or params[key] <= 0:
                raise ValueError(f"{key} must be a positive integer, got {params[key]!r}")
        horizon = params.get("head.horizon", HEAD_HORIZON_S)
        if not (isinstance(horizon, (int, float)) and math.isfinite(horizon) and horizon >= MIN_HEAD_HORIZON_S):
            raise ValueError(f"head.horizon must be a finite number >= {MIN_HEAD_HORIZON_S} (s), got {horizon!r}")
        self._log = logger
        self._lock = threading.Lock()
        self._stopping = threading.Event()
        self._base_cmd = (0.0, 0.0)
        self._head_cmd = (0.0, 0.0)
        self._lost = {"base": "", "head": ""}  # why each link is down, "" while it is up
        self._state: PioneerState | None = None
        self._faults: dict = {}  # the links' counters, as of the newest snapshot
        self._close_problems: list[str] = []
        self._next_retry = {"base": 0.0, "head": 0.0}
        self._base = _BaseLink(params["base.port"], params["base.baud"], float(timeout))
        self._head = None
        try:
            try:
                self._base.handshake(HANDSHAKE_ATTEMPTS)
            except _IO_ERRORS as exc:
                raise RuntimeError(f"Pioneer base on {self._base.path}: handshake failed: {exc}") from exc
            self._head = _HeadLink(params["head.port"], params["head.baud"], float(timeout), float(horizon))
            try:
                self._head.handshake()
            except _IO_ERRORS as exc:
                raise RuntimeError(f"EVI head on {self._head.path}: handshake failed: {exc}") from exc
        except RuntimeError:
            self._shutdown()
            raise
        self._publish()
        robot = self._base.client.robot
        logger.info(f"hardware: {robot.name} ({robot.robot_class} {robot.subclass}) on {self._base.path}, "
                    f"EVI head on {self._head.path}")
        self._thread: threading.Thread | None = threading.Thread(target=self._run, name="pioneer_hardware",
                                                                 daemon=True)
        self._thread.start()

    # -- the executor thread's side ----------------------------------------------------------
    def write(self, command: PioneerCommand, stamp: Stamp) -> None:
        link = "base" if isinstance(command, BaseCommand) else "head"
        _finite(tuple(command), f"{link} command ({', '.join(command._fields)})")
        with self._lock:
            self._check_running()
            if self._lost[link]:
                raise RuntimeError(self._lost[link])
            if link == "base":
                self._base_cmd = (float(command.v), float(command.w))
            else:
                self._head_cmd = (float(command.pan_rate), float(command.tilt_rate))

    def stop(self, stamp: Stamp) -> None:
        # Both links are told to stop before either one's failure is reported.
        with self._lock:
            self._check_running()
            self._base_cmd = self._head_cmd = (0.0, 0.0)
            lost = [reason for reason in self._lost.values() if reason]
        if lost:
            raise RuntimeError("; ".join(lost))

    def read(self) -> PioneerState | None:
        with self._lock:
            return self._state

    def faults(self) -> dict:
        """The links' counters, and ``base_link`` / ``head_link``: "ok" or why not, as of the same snapshot."""
        with self._lock:
            return {**self._faults, "base_link": self._lost["base"] or "ok", "head_link": self._lost["head"] or "ok"}

    def close(self) -> None:
        """Stop both devices, disable the motors, end the ARCOS session, close the ports, join the thread.

        RuntimeError (after releasing everything) when a device did not confirm it stopped.
        """
        thread, self._thread = self._thread, None
        if thread is None:
            return
        self._stopping.set()
        # Long enough for a reconnection attempt in progress and the shutdown sequence after it.
        thread.join(timeout=3 * SIP_SILENCE_S + 4 * self._base.reply_timeout_s + 1.0)
        problems = list(self._close_problems)
        if thread.is_alive():
            problems.append("the serial I/O thread did not stop")
        if problems:
            raise RuntimeError("closing the Pioneer hardware: " + "; ".join(problems))

    def _check_running(self) -> None:
        if self._thread is None:
            raise RuntimeError("the Pioneer hardware backend is closed")

    # -- the I/O thread ----------------------------------------------------------------------
    def _run(self) -> None:
        try:
            while not self._stopping.is_set():
                self._cycle()
        except Exception as exc:  # a bug here must surface as a stopped, failing backend, not a silent one
            self._log.error(f"pioneer hardware I/O thread failed: {exc!r}")
            with self._lock:
                for link in ("base", "head"):
                    self._lost[link] = self._lost[link] or f"I/O thread failed: {exc!r}"
        finally:
            self._close_problems = self._shutdown()

    def _cycle(self) -> None:
        with self._lock:
            head_cmd = self._head_cmd
            base_up, head_up = not self._lost["base"], not self._lost["head"]
        if base_up:
            base_up = self._guard(self._base, self._send_base)
        if head_up:
            self._guard(self._head, lambda: self._head.step(*head_cmd))
        else:
            self._retry(self._head)
        if base_up:
            # Again: a command (a stop) that came in while the head was answering goes out now.
            base_up = self._guard(self._base, self._send_base) and self._guard(self._base, self._base.read)
        else:
            self._retry(self._base)
            self._stopping.wait(POLL_S)  # no SIP read to pace the loop on
        self._publish()

    def _send_base(self) -> None:
        with self._lock:
            v, w = self._base_cmd
        self._base.send(v, w)

    def _guard(self, link, action) -> bool:
        """Run one link's I/O; on failure mark the link lost. True while the link is up."""
        try:
            action()
            return True
        except _LinkLost as exc:
            reason = str(exc)
        except _IO_ERRORS as exc:
            reason = f"{type(exc).__name__}: {exc}"
        message = f"{link.what} link on {link.path} lost: {reason}"
        self._publish(link, message)
        # The device may still hear us (a broken receive line, a busy camera): tell it to stop anyway.
        link.halt()
        self._next_retry[link.what] = time.monotonic() + RETRY_S
        self._log.error(message)
        return False

    def _retry(self, link) -> None:
        if time.monotonic() < self._next_retry[link.what]:
            return
        try:
            link.reconnect()
        except _IO_ERRORS:
            self._next_retry[link.what] = time.monotonic() + RETRY_S
            return
        link.reconnects += 1
        self._publish(link, "")
        self._log.warning(f"{link.what} link on {link.path} reconnected")

    def _publish(self, link=None, lost: str = "") -> None:
        """Swap in a fresh snapshot; with ``link``, set its status too ("" = up), so both change together."""
        sip, head = self._base.sip, self._head
        state = PioneerState(x=sip.x_m, y=sip.y_m, theta=sip.theta_rad, v=sip.v_mps, w=sip.w_radps,
                             pan=head.pan, tilt=head.tilt, pan_rate=head.pan_rate, tilt_rate=head.tilt_rate)
        faults = {**self._base.faults(), **head.faults()}
        with self._lock:
            self._state, self._faults = state, faults
            if link is not None:
                self._lost[link.what] = lost
                if lost and link is self._base:  # a lost link resumes stopped, moving on a new command only
                    self._base_cmd = (0.0, 0.0)
                elif lost:
                    self._head_cmd = (0.0, 0.0)

    def _shutdown(self) -> list[str]:
        """Stop both devices first, then the slower motor disable and session close; release the ports."""
        links = [link for link in (self._base, self._head) if link is not None]
        problems = [p for link in links for p in link.halt()]
        problems += [p for link in links for p in link.release()]
        return problems
