"""Time, Duration and Clock with rclpy's API (rclpy.time / rclpy.duration / rclpy.clock)."""
from __future__ import annotations

import threading
import time as _time
from enum import IntEnum

_NS = 1_000_000_000


class ClockType(IntEnum):
    UNINITIALIZED = 0
    ROS_TIME = 1
    SYSTEM_TIME = 2
    STEADY_TIME = 3


class Duration:
    def __init__(self, *, seconds: float = 0, nanoseconds: int = 0) -> None:
        self._ns = int(round(seconds * _NS)) + int(nanoseconds)

    @property
    def nanoseconds(self) -> int:
        return self._ns

    def to_msg(self):
        from vs_runtime.embedded.messages import Duration as DurationMsg

        sec, nsec = divmod(self._ns, _NS)
        return DurationMsg(sec=sec, nanosec=nsec)

    @classmethod
    def from_msg(cls, msg) -> "Duration":
        return cls(seconds=msg.sec, nanoseconds=msg.nanosec)

    def __eq__(self, other):
        return isinstance(other, Duration) and self._ns == other._ns

    def __lt__(self, other: "Duration") -> bool:
        return self._ns < other._ns

    def __le__(self, other: "Duration") -> bool:
        return self._ns <= other._ns

    def __gt__(self, other: "Duration") -> bool:
        return self._ns > other._ns

    def __ge__(self, other: "Duration") -> bool:
        return self._ns >= other._ns

    def __hash__(self):
        return hash(self._ns)

    def __repr__(self) -> str:
        return f"Duration(nanoseconds={self._ns})"


class Time:
    def __init__(self, *, seconds: float = 0, nanoseconds: int = 0,
                 clock_type: ClockType = ClockType.SYSTEM_TIME) -> None:
        self._ns = int(round(seconds * _NS)) + int(nanoseconds)
        if self._ns < 0:
            raise ValueError("Time cannot be negative")
        self.clock_type = clock_type

    @property
    def nanoseconds(self) -> int:
        return self._ns

    def seconds_nanoseconds(self) -> tuple[int, int]:
        return divmod(self._ns, _NS)

    def to_msg(self):
        from vs_runtime.embedded.messages import Time as TimeMsg

        sec, nsec = divmod(self._ns, _NS)
        return TimeMsg(sec=sec, nanosec=nsec)

    @classmethod
    def from_msg(cls, msg, clock_type: ClockType = ClockType.ROS_TIME) -> "Time":
        return cls(seconds=msg.sec, nanoseconds=msg.nanosec, clock_type=clock_type)

    def __add__(self, other: Duration) -> "Time":
        if not isinstance(other, Duration):
            return NotImplemented
        return Time(nanoseconds=self._ns + other.nanoseconds, clock_type=self.clock_type)

    __radd__ = __add__

    def __sub__(self, other):
        if isinstance(other, Time):
            if other.clock_type != self.clock_type:
                raise TypeError("cannot subtract times of different clock types")
            return Duration(nanoseconds=self._ns - other._ns)
        if isinstance(other, Duration):
            return Time(nanoseconds=self._ns - other.nanoseconds, clock_type=self.clock_type)
        return NotImplemented

    def _cmp(self, other) -> int:
        if not isinstance(other, Time):
            raise TypeError("can only compare Time with Time")
        if other.clock_type != self.clock_type:
            raise TypeError("cannot compare times of different clock types")
        return (self._ns > other._ns) - (self._ns < other._ns)

    def __eq__(self, other):
        return isinstance(other, Time) and self.clock_type == other.clock_type and self._ns == other._ns

    def __lt__(self, other):
        return self._cmp(other) < 0

    def __le__(self, other):
        return self._cmp(other) <= 0

    def __gt__(self, other):
        return self._cmp(other) > 0

    def __ge__(self, other):
        return self._cmp(other) >= 0

    def __hash__(self):
        return hash((self._ns, self.clock_type))

    def __repr__(self) -> str:
        return f"Time(nanoseconds={self._ns}, clock_type={self.clock_type.name})"


class Clock:
    """A ROS_TIME clock: system time until ``use_sim_time``, then the newest ``/clock`` message."""

    def __init__(self, clock_type: ClockType = ClockType.ROS_TIME) -> None:
        self.clock_type = clock_type
        self._sim_ns: int | None = None
        self._lock = threading.Lock()

    @property
    def ros_time_is_active(self) -> bool:
        return self._sim_ns is not None

    def _set_ros_time_override(self, nanoseconds: int | None) -> None:
        with self._lock:
            self._sim_ns = nanoseconds

    def now(self) -> Time:
        if self.clock_type == ClockType.STEADY_TIME:
            return Time(nanoseconds=_time.monotonic_ns(), clock_type=self.clock_type)
        with self._lock:
            if self._sim_ns is not None and self.clock_type == ClockType.ROS_TIME:
                return Time(nanoseconds=self._sim_ns, clock_type=self.clock_type)
        return Time(nanoseconds=_time.time_ns(), clock_type=self.clock_type)
