"""The safety a velocity driver owns whatever it drives: invalid and stale commands, limits, watchdog, e-stop.

Plain Python with no middleware, so that every driver node shares it and it is tested alone. Times
are nanoseconds of the node's ROS clock (sim time in simulation), passed in by the node: the age of
a command is judged against the clock the controller stamped it with. ``logger`` is logger-like
(rclpy's, or anything with ``error`` and ``warning`` taking ``throttle_duration_sec``).

A driver calls, per command, ``accept`` (or ``refuse`` for a reason of its own) and ``limit``; per
control tick ``tick``, which says whether the robot must be held stopped; ``e_stop`` on the e_stop
topic; ``call`` around every backend action. ``counts``, ``last_error`` and ``status`` feed
/diagnostics.
"""
from __future__ import annotations

import math
from typing import Callable, Sequence

from vs_common.diagnostics import ERROR, OK, WARN
from vs_common.stamps import stamp_ns as _stamp_ns

LOG_PERIOD = 2.0  # s between two log lines of one kind of failure: a 50 Hz stream of them says nothing more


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
        self.tripped = True  # nothing commanded yet: stopped
        self.counts = {"commands": 0, "refused": 0, "clamped": 0, "watchdog_trips": 0, "e_stops": 0,
                       "backend_errors": 0, **{name: 0 for name in extra_counts}}
        self.last_error = ""

    # -- commands -----------------------------------------------------------------------------
    def accept(self, now_ns: int, stamp, values: Sequence[float], what: str) -> bool:
        """True if the command may move the robot; False: it was refused or the e-stop holds, send zeros.

        ``stamp`` is the command's header stamp (builtin_interfaces/Time, or nanoseconds). It must lie
        within ``max_command_age`` of now, either way: a command stamped in the future is no fresher
        than one from the past (a wrong clock, a replay, a hostile sender). A valid command feeds the
        watchdog even under the e-stop, so that motion can resume at the release only through the
        check of a fresh one.
        """
        try:
            stamp_ns = stamp if isinstance(stamp, int) else _stamp_ns(stamp)
        except (ValueError, TypeError, AttributeError) as exc:
            return self.refuse(f"{what} has a malformed stamp: {exc}")
        if not all(math.isfinite(v) for v in values):
            return self.refuse(f"{what} is not finite: {list(values)}")
        age = now_ns - stamp_ns
        if age > self._max_age_ns:
            return self.refuse(f"{what} is {age / 1e9:.3f} s old (limit {self._max_age_ns / 1e9} s)")
        if -age > self._max_age_ns:
            return self.refuse(f"{what} is stamped {-age / 1e9:.3f} s in the future (limit {self._max_age_ns / 1e9} s)")
        self.counts["commands"] += 1
        self._last_cmd_ns = now_ns
        self._last_stamp_ns = stamp_ns
        self.tripped = False
        return not self.e_stopped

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

    def e_stop(self, active: bool) -> bool:
        """Latch (True) or release (False) the emergency stop; True when it has just latched: stop now."""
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
        """Run the watchdog; True while the robot must be held stopped (tripped, nothing yet, or e-stop).

        A clock that went back behind the last command (a restarted simulator, a jump of /clock) trips
        it too: how long ago that command came can no longer be told.
        """
        if not self.tripped:
            since = None if self._last_cmd_ns is None else now_ns - self._last_cmd_ns
            if since is None or since > self._watchdog_ns:
                self._trip(f"watchdog: no command for {self.watchdog_timeout} s: stopping")
            elif since < 0:
                self._trip(f"watchdog: the clock went back {-since / 1e9:.3f} s behind the last command: stopping")
        return self.tripped or self.e_stopped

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
        """(diagnostic level, message): an e-stop or a backend failure is an ERROR, being stopped a WARN."""
        if self.e_stopped:
            return ERROR, "emergency stop"
        if self.counts["backend_errors"] and self.last_error:
            return ERROR, self.last_error
        if self.tripped:
            return WARN, "stopped: no fresh command"
        return OK, "driving"


def stop_on_exit(backend, stamp, logger, what: str) -> None:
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
