"""The safety a velocity driver owns whatever it drives: invalid and stale commands, limits, watchdog, e-stop.

Plain Python with no middleware, so that every driver node shares it and it is tested alone. Times
are nanoseconds of the node's ROS clock (sim time in simulation), passed in by the node: the age of
a command is judged against the clock the controller stamped it with. ``logger`` is logger-like
(rclpy's, or anything with ``error`` and ``warning`` taking ``throttle_duration_sec``).

A driver calls, per command, ``accept`` (or ``refuse`` for a reason of its own) and ``limit``; per
control tick ``tick``, which says whether the robot must be held stopped; ``e_stop`` on the e_stop
topic; ``call`` around every backend action; ``hold`` when the robot below has fallen silent (a backend's
:class:`SilenceWatch` says so, on a steady clock). ``counts``, ``last_error`` and ``status`` feed
/diagnostics.

A driver that has just started does not know the e-stop yet: a latched ``true`` published before
it started reaches it only once discovery has matched its reader with that writer, while commands
may already be streaming in. :class:`vs_common.e_stop.EStopStart` says when it knows; a guard given one
(``await_e_stop``) holds the robot as under the e-stop until then (vs_drivers.guarded_driver wires
it to the e_stop readers).
"""
from __future__ import annotations

import math
import time
from typing import Callable, Sequence

from vs_common.diagnostics import ERROR, OK, WARN
from vs_common.e_stop import EStopStart
from vs_common.stamps import age_problem, stamp_ns as _stamp_ns
from vs_drivers.hardware_interface import HardwareInterface, Stamp

LOG_PERIOD = 2.0  # s between two log lines of one kind of failure: a 50 Hz stream of them says nothing more


class SilenceWatch:
    """Whether a device still reports (``silence()``: "" while it does), judged on a steady clock.

    The ROS clock cannot tell: a simulator that is stopped or dies stops /clock with its robot's
    reports, so that on simulated time no time passes while it is silent and no watchdog on it fires.
    A robot's hardware link is judged by its reports in wall time (vs_drivers.pioneer_hardware: no
    SIP for SIP_SILENCE_S loses the link); so is a simulated one, by its reports and its /clock (see
    vs_drivers.guarded_driver.hear_clock). ``what`` names the device for the reason; ``clock`` gives nanoseconds of a
    steady clock.
    """

    def __init__(self, timeout_s: float, what: str, clock: Callable[[], int] = time.monotonic_ns) -> None:
        if not (math.isfinite(timeout_s) and timeout_s > 0):
            raise ValueError(f"backend_timeout must be a positive number of seconds, got {timeout_s}")
        self.timeout_s = timeout_s
        self._timeout_ns = int(timeout_s * 1e9)
        self._what = what
        self._clock = clock
        self._last_ns: int | None = None

    def heard(self) -> None:
        """The device reported."""
        self._last_ns = self._clock()

    @property
    def reported(self) -> bool:
        """Whether the device has reported at all."""
        return self._last_ns is not None

    def silence(self) -> str:
        """"" if the device reported within the time-out, else why it counts as silent."""
        if self._last_ns is None:
            return f"{self._what} has not reported yet"
        quiet = self._clock() - self._last_ns
        if quiet <= self._timeout_ns:
            return ""
        return f"{self._what} has not reported for {quiet / 1e9:.2f} s of wall time (backend_timeout {self.timeout_s} s)"


MAX_OVERSPEED = 10.0  # a command over this many times its speed limit is refused, not clamped or scaled

class CommandGuard:
    """The safety state of one driver. ``held`` names what an emergency stop holds ("base and neck")."""

    def __init__(self, watchdog_timeout: float, max_command_age: float, logger, held: str,
                 extra_counts: Sequence[str] = ()) -> None:
        for name, value in (("watchdog_timeout", watchdog_timeout), ("max_command_age", max_command_age)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number of seconds, got {value}")
        self.watchdog_timeout = watchdog_timeout
        self._watchdog_ns = int(watchdog_timeout * 1e9)
        self._max_age_ns = int(max_command_age * 1e9)
        self._log = logger
        self._held = held
        self._last_cmd_ns: int | None = None
        self._last_stamp_ns = 0
        self.e_stopped = False
        self.e_stop_start: EStopStart | None = None  # set by await_e_stop: None means never in doubt
        self.tripped = True  # nothing commanded yet: stopped
        self.counts = {"commands": 0, "refused": 0, "clamped": 0, "watchdog_trips": 0, "e_stops": 0,
                       "backend_errors": 0, **{name: 0 for name in extra_counts}}
        self.last_error = ""

    # -- commands -----------------------------------------------------------------------------
    def accept(self, now_ns: int, stamp, values: Sequence[float], what: str,
               limits: Sequence[float] | None = None) -> bool:
        """True if the command may move the robot; False: it was refused or the e-stop holds, send zeros.

        ``limits``: the values' speed limits; a value beyond ``MAX_OVERSPEED`` times its limit is refused.
        ``stamp`` is the command's header stamp (builtin_interfaces/Time, or nanoseconds). It must lie
        within ``max_command_age`` of now, either way: a command stamped in the future is no fresher
        than one from the past (a wrong clock, a replay, a hostile sender). A valid command feeds the
        watchdog even under the e-stop, so that motion can resume at the release only through the
        check of a fresh one.
        """
        if self.e_stop_start is not None:
            self.e_stop_start.commanded()
        try:
            stamp_ns = stamp if isinstance(stamp, int) else _stamp_ns(stamp)
        except (ValueError, TypeError, AttributeError) as exc:
            return self.refuse(f"{what} has a malformed stamp: {exc}")
        if not all(math.isfinite(v) for v in values):
            return self.refuse(f"{what} is not finite: {list(values)}")
        if limits is not None and any(abs(v) > MAX_OVERSPEED * lim for v, lim in zip(values, limits)):
            # clamped or scaled, 1e308 would drive the robot at full speed: no controller asks for that,
            # a fault (a unit mix-up, a corrupt field) does
            return self.refuse(f"{what} asks more than {MAX_OVERSPEED:g} times its limits {list(limits)}: "
                               f"{list(values)}")
        stale = age_problem(now_ns - stamp_ns, self._max_age_ns, f"{what} is")
        if stale:
            return self.refuse(stale)
        self.counts["commands"] += 1
        self._last_cmd_ns = now_ns
        self._last_stamp_ns = stamp_ns
        self.tripped = False
        return not self.e_stopped and self.e_stop_known

    def hold_stamp_ns(self) -> int:
        """The stamp of a stop the driver sends of its own accord (watchdog, e-stop): the last accepted
        command's (0 before any). Stamped with the clock's now, such a stop could pass for the answer
        to the camera frame a lockstep simulator is waiting on, and let it step without the controller.
        """
        return self._last_stamp_ns

    def refuse(self, reason: str) -> bool:
        """Count and log a refused command; always False, to be returned by the check that refused."""
        self.counts["refused"] += 1
        self.last_error = reason
        self._log.error(f"refused command: {reason}", throttle_duration_sec=LOG_PERIOD)
        return False

    def limit(self, values: Sequence[float], limits: Sequence[float]) -> list[float]:
        """``values`` scaled by one factor so that none exceeds its limit (counted once if needed).

        One factor keeps the direction of the commanded motion; for a single value it is a clamp.
        """
        if len(values) != len(limits):
            raise ValueError(f"{len(values)} values for {len(limits)} limits")
        ratios = [abs(v) / lim for v, lim in zip(values, limits)]
        worst = max(range(len(ratios)), key=ratios.__getitem__, default=None)
        if worst is None or ratios[worst] <= 1.0:
            return list(values)
        self.counts["clamped"] += 1
        scale = 1.0 / ratios[worst]
        # min(): rounding must not leave a value an ulp over its limit; the worst one lands on it exactly
        out = [math.copysign(min(abs(v) * scale, lim), v) for v, lim in zip(values, limits)]
        out[worst] = math.copysign(limits[worst], values[worst])
        return out

    # -- e-stop --------------------------------------------------------------------------------
    @property
    def e_stop_known(self) -> bool:
        return self.e_stop_start is None or self.e_stop_start.known

    def await_e_stop(self, start: EStopStart) -> EStopStart:
        """Hold the robot, as under the e-stop, until ``start`` knows the e-stop state; returns it.

        Valid commands still feed the watchdog meanwhile (as under the e-stop), so the first one
        after the state is known as released moves the robot only if it is fresh.
        """
        self.e_stop_start = start
        return start

    def e_stop_unknown(self, latched_publishers: int) -> bool:
        """Poll the start-up hold (see EStopStart); True while the e-stop is still unknown."""
        start = self.e_stop_start
        if start is None or start.known:
            return False
        said = start.waiting
        if start.poll(latched_publishers):
            self._log.warning(f"e_stop taken as released: {start.reason}")
            return False
        if start.waiting != said:  # once per reason: why the robot does not move although commanded
            self._log.warning(f"e_stop not known yet: {start.waiting}")
        return True

    def e_stop(self, active: bool) -> bool:
        """Latch (True) or release (False) the emergency stop; True when it has just latched: stop now."""
        if self.e_stop_start is not None:
            self.e_stop_start.heard()
        if active and not self.e_stopped:
            self.e_stopped = True
            self.counts["e_stops"] += 1
            self._log.error(f"EMERGENCY STOP: {self._held} held stopped until e_stop is released")
            return True
        if not active and self.e_stopped:
            self.e_stopped = False
            self.tripped = True  # resume only on a fresh command
            self._log.warning("emergency stop released")
        return False

    # -- periodic -----------------------------------------------------------------------------
    def tick(self, now_ns: int) -> bool:
        """Run the watchdog; True while the robot must be held stopped (tripped, nothing yet, e-stop, or
        the e-stop not known yet).

        A clock that went back behind the last command (a restarted simulator, a jump of /clock) trips
        it too: how long ago that command came can no longer be told.
        """
        if not self.tripped:
            since = None if self._last_cmd_ns is None else now_ns - self._last_cmd_ns
            if since is None or since > self._watchdog_ns:
                self._trip(f"watchdog: no command for {self.watchdog_timeout} s: stopping")
            elif since < 0:
                self._trip(f"watchdog: the clock went back {-since / 1e9:.3f} s behind the last command: stopping")
        return self.tripped or self.e_stopped or not self.e_stop_known

    def hold(self, why: str) -> bool:
        """Stop as the watchdog does, for a reason of the driver's (its robot fell silent): a fresh
        command resumes. True if it has just tripped: send a stop now."""
        if self.tripped:
            return False
        self._trip(why)
        return True

    def _trip(self, why: str) -> None:
        self.tripped = True
        self.counts["watchdog_trips"] += 1
        self._log.error(why)

    def call(self, action: Callable[[], None]) -> None:
        """Run a backend action; a device failure (RuntimeError) is counted and logged, never raised."""
        try:
            action()
        except RuntimeError as exc:
            self.counts["backend_errors"] += 1
            self.last_error = str(exc)
            self._log.error(f"backend: {exc}", throttle_duration_sec=LOG_PERIOD)

    def status(self) -> tuple[int, str]:
        """(diagnostic level, message): an e-stop or a backend failure is an ERROR, being held a WARN."""
        if self.e_stopped:
            return ERROR, "emergency stop"
        if not self.e_stop_known:
            return WARN, "waiting to hear e_stop"
        if self.counts["backend_errors"] and self.last_error:
            return ERROR, self.last_error
        if self.tripped:
            return WARN, "stopped: no fresh command"
        return OK, "driving"


def stop_on_exit(backend: HardwareInterface | None, stamp: Stamp, logger, what: str) -> None:
    """Leave the robot stopped and its device released as the node goes; a device that fails is logged.

    ``backend`` may be None: the node failed before it had one.
    """
    if backend is None:
        return
    try:
        backend.stop(stamp)
        backend.close()
    except RuntimeError as exc:
        logger.error(f"could not stop {what} on exit: {exc}")
