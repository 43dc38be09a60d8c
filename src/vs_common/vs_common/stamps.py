"""builtin_interfaces/Time -> nanoseconds, refusing what cannot be a ROS time.

rclpy's ``Time.from_msg`` raises on a negative ``sec`` (and the embedded runtime's does as ours), and
neither says that ``nanosec`` beyond a second is malformed: a hostile stamp must become a clear refusal
in the node that reads it, never an exception out of its callback.
"""
from __future__ import annotations

import struct

NS_PER_S = 1_000_000_000
_CDR_STAMP = {True: struct.Struct("<iI"), False: struct.Struct(">iI")}  # by the encapsulation's little-endian bit


def stamp_ns(stamp) -> int:
    """Nanoseconds of a builtin_interfaces/Time; ValueError naming the fault if it is not a valid time."""
    return _checked_ns(int(stamp.sec), int(stamp.nanosec))


def serialized_stamp_ns(data: bytes) -> int:
    """:func:`stamp_ns` of the header of a serialised message that begins with a std_msgs/Header, as a raw
    subscription hands it over (CDR: a 4-byte encapsulation header, whose second byte gives the byte order,
    then stamp.sec and stamp.nanosec), without deserialising the rest (an image's megabytes)."""
    if len(data) < 12:
        raise ValueError(f"{len(data)} bytes hold no serialised header stamp (12 needed)")
    sec, nanosec = _CDR_STAMP[bool(data[1] & 1)].unpack_from(data, 4)
    return _checked_ns(sec, nanosec)


def _checked_ns(sec: int, nanosec: int) -> int:
    if sec < 0:
        raise ValueError(f"stamp sec {sec} is negative")
    if not 0 <= nanosec < NS_PER_S:
        raise ValueError(f"stamp nanosec {nanosec} is outside [0, 1e9)")
    return sec * NS_PER_S + nanosec


def age_problem(age_ns: int, max_age_ns: int, subject: str) -> str | None:
    """Why data ``age_ns`` old (negative: stamped ahead) is not fresh, with ``subject`` ("cmd is", "features
    are") starting the sentence; None within ``max_age_ns`` either way. A stamp from the future is no fresher
    than an old one: a wrong clock, a replay or a hostile sender."""
    limit = f"(limit {max_age_ns / NS_PER_S} s)"
    if age_ns > max_age_ns:
        return f"{subject} {age_ns / NS_PER_S:.3f} s old {limit}"
    if -age_ns > max_age_ns:
        return f"{subject} stamped {-age_ns / NS_PER_S:.3f} s in the future {limit}"
    return None


def ahead_problem(stamp_ns_: int, now_ns: int, max_ahead_ns: int, subject: str) -> str | None:
    """Why data stamped ``stamp_ns_`` is refused at ``now_ns`` for being further ahead of the clock than
    ``max_ahead_ns`` (None otherwise; old data is for the reader to judge). A reader that takes samples in
    their order, each once the clock reaches it, would otherwise hold back every later one until then, and
    one that judges freshness by age would count it fresh as long (a year, for a wrong or hostile stamp)."""
    return age_problem(now_ns - stamp_ns_, max_ahead_ns, subject) if stamp_ns_ - now_ns > max_ahead_ns else None
