"""Hostile ROS messages for the fuzz harness (tests/test_fuzz_nodes.py): plain functions of a good message and a seed.

Each generator takes a factory of a *good* message (one the node under test would act on) and yields
``(case, what, message)``: the case family (``float``, ``stamp``, ``array``, ``image``, ``camera_info``,
``cdr``), a one-line description that names the field and value, and the message (for ``cdr``, the
serialised bytes a publisher sends as they are). Everything random comes from
the ``random.Random`` passed in, so a seed reproduces a failing input exactly (``VS_FUZZ_SEED``).

The field walker works on both runtimes' message classes (rclpy's generated ones, the embedded
runtime's dataclasses) without knowing the types: a float-valued attribute, or a float element of a
sequence, is a float field.
"""
from __future__ import annotations

import dataclasses
import math
import os
import random
import struct
from typing import Callable, Iterator

NS_PER_S = 1_000_000_000
INT32_MIN, INT32_MAX, UINT32_MAX = -2 ** 31, 2 ** 31 - 1, 2 ** 32 - 1
FLOAT32_MAX = 3.4028234663852886e38

# The values a faulty sensor, a bad cast or an attacker puts in a float: not numbers, infinite, and
# finite ones far beyond any physical quantity (float64's largest does not fit a float32 field: such a
# field gets float32's largest instead, see set_field).
BAD_FLOATS = (math.nan, math.inf, -math.inf, 1.7976931348623157e308, -1e308, 1e30, -FLOAT32_MAX)

Hostile = tuple[str, str, object]  # (case, what, message)


def seed() -> int:
    """The seed of this run: ``VS_FUZZ_SEED`` if set (to replay a failure), else a fixed one."""
    return int(os.environ.get("VS_FUZZ_SEED", "7"))


# --------------------------------------------------------------------------- fields of any message


def _field_names(msg) -> list[str]:
    if hasattr(msg, "get_fields_and_field_types"):  # rclpy
        return list(msg.get_fields_and_field_types())
    if dataclasses.is_dataclass(msg):  # the embedded runtime
        return [f.name for f in dataclasses.fields(msg)]
    return []


def float_fields(msg, prefix: tuple = ()) -> list[tuple]:
    """Paths (tuples of attribute names and sequence indices) of every float in ``msg``, nested ones too."""
    paths: list[tuple] = []
    for name in _field_names(msg):
        value = getattr(msg, name)
        if isinstance(value, float):
            paths.append(prefix + (name,))
        elif isinstance(value, (str, bytes, bytearray, int, bool)):
            continue
        elif hasattr(value, "__len__") and hasattr(value, "__getitem__"):
            for i in range(len(value)):
                item = value[i]
                if isinstance(item, float) or type(item).__name__ in ("float64", "float32"):
                    paths.append(prefix + (name, i))
                elif _field_names(item):
                    paths.extend(float_fields(item, prefix + (name, i)))
        elif _field_names(value):
            paths.extend(float_fields(value, prefix + (name,)))
    return paths


def _parent(msg, path: tuple):
    obj = msg
    for key in path[:-1]:
        obj = obj[key] if isinstance(key, int) else getattr(obj, key)
    return obj


def _float32(parent, key) -> bool:
    """Whether the attribute ``key`` of an embedded-runtime message is a float32: its dataclass takes any float and
    fails only when published (rclpy's generated classes assert the range as it is set)."""
    if isinstance(key, int) or not dataclasses.is_dataclass(parent):
        return False
    field = {f.name: f for f in dataclasses.fields(parent)}.get(key)
    return field is not None and "float32" in getattr(field.type, "__metadata__", ())


def set_field(msg, path: tuple, value: float) -> float:
    """Set the float at ``path``; returns the value set (float32's largest, signed, where ``value`` does not fit)."""
    parent, key = _parent(msg, path), path[-1]
    for candidate in (value, math.copysign(FLOAT32_MAX, value)):
        if _float32(parent, key) and math.isfinite(candidate) and abs(candidate) > FLOAT32_MAX:
            continue
        try:
            if isinstance(key, int):
                parent[key] = candidate
            else:
                setattr(parent, key, candidate)
            return candidate
        except (AssertionError, ValueError, OverflowError, struct.error):
            continue  # rclpy asserts a float32 field's range
    raise ValueError(f"cannot set {path} to {value}")


def path_name(path: tuple) -> str:
    return "".join(f"[{k}]" if isinstance(k, int) else (f".{k}" if i else k) for i, k in enumerate(path))


HUGE = 1e6  # a finite value at least this large is no pixel, angle, speed or distance a robot has


def _random_float32_bits(rng: random.Random) -> float:
    """A random float32 bit pattern that cannot be a real quantity: NaNs with payloads, infinities, or finite
    but at least HUGE (a small one drawn at random can be a valid value, and the input would not be hostile)."""
    while True:
        value = struct.unpack("<f", struct.pack("<I", rng.getrandbits(32)))[0]
        if not math.isfinite(value) or abs(value) >= HUGE:
            return value


# --------------------------------------------------------------------------- generators


def bad_floats(good: Callable[[], object], rng: random.Random, skip: Callable[[tuple], bool] = lambda p: False,
               random_combinations: int = 20) -> Iterator[Hostile]:
    """Every float field at every one of BAD_FLOATS, then several fields at once at random bit patterns."""
    paths = [p for p in float_fields(good()) if not skip(p)]
    for path in paths:
        for value in BAD_FLOATS:
            msg = good()
            set_value = set_field(msg, path, value)
            yield "float", f"{path_name(path)} = {set_value!r}", msg
    for _ in range(random_combinations if paths else 0):
        msg = good()
        chosen = rng.sample(paths, rng.randint(1, min(3, len(paths))))
        what = []
        for path in chosen:
            value = rng.choice((_random_float32_bits(rng), rng.choice(BAD_FLOATS)))
            what.append(f"{path_name(path)} = {set_field(msg, path, value)!r}")
        yield "float", ", ".join(what), msg


def bad_stamps(now_ns: int) -> list[tuple[str, int, int]]:
    """(what, sec, nanosec) of stamps no fresh message carries: negative, zero, far past, future, malformed."""
    sec = now_ns // NS_PER_S
    return [
        ("sec = -1", -1, 0),
        ("sec = INT32_MIN", INT32_MIN, 0),
        ("sec = -1, nanosec = 999999999", -1, NS_PER_S - 1),
        ("zero", 0, 0),
        ("1 ns after the epoch", 0, 1),
        ("a day ago", sec - 86400, 0),
        ("one second ago", sec - 1, now_ns % NS_PER_S),
        ("10 s ahead", sec + 10, 0),
        ("a year ahead", sec + 365 * 86400, 0),
        ("sec = INT32_MAX", INT32_MAX, 0),
        ("sec = INT32_MAX, nanosec = 999999999", INT32_MAX, NS_PER_S - 1),
        ("nanosec = 2^32-1", sec, UINT32_MAX),
        ("nanosec = 1e9", sec, NS_PER_S),
    ]


def with_stamps(good: Callable[[], object], now_ns: Callable[[], int]) -> Iterator[Hostile]:
    """The good message under each of bad_stamps (the clock read when each is made)."""
    for what, sec, nanosec in bad_stamps(now_ns()):
        msg = good()
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
        yield "stamp", f"stamp {what} ({sec}, {nanosec})", msg


def polygons(good: Callable[[], object], rng: random.Random) -> Iterator[Hostile]:
    """PolygonStamped with no, one, odd and too many points, and the right number repeated or on one pixel."""
    from vs_runtime.interfaces import Point32

    n = len(good().polygon.points)
    for count in sorted({0, 1, 2, 3, n - 1, n + 1, 2 * n + 1, 64} - {n}):
        msg = good()
        pts = list(msg.polygon.points)
        msg.polygon.points = [pts[i % n] if i < n else Point32(x=rng.uniform(0, 200), y=rng.uniform(0, 200), z=0.0)
                              for i in range(count)]
        yield "array", f"{count} points (expected {n})", msg
    msg = good()
    first = msg.polygon.points[0]
    msg.polygon.points = [Point32(x=first.x, y=first.y, z=0.0) for _ in range(n)]
    yield "array", f"all {n} points on one pixel", msg
    msg = good()
    a, b = msg.polygon.points[0], msg.polygon.points[1]
    msg.polygon.points = [Point32(x=a.x + t * (b.x - a.x), y=a.y + t * (b.y - a.y), z=0.0)
                          for t in [i / (n - 1) for i in range(n)]]
    yield "array", f"all {n} points on one line", msg
    for scale in (1e30, -1e30, 1e-30):
        msg = good()
        msg.polygon.points = [Point32(x=p.x * scale, y=p.y * scale, z=0.0) for p in msg.polygon.points]
        yield "array", f"every point scaled by {scale:g}", msg


def joint_states(good: Callable[[], object], rng: random.Random) -> Iterator[Hostile]:
    """JointState whose arrays are empty, of odd or unequal lengths, with names missing, repeated or unknown
    (each of position, velocity and effort that the good message fills is cut or grown with the names)."""
    base = good()
    names, n = list(base.name), len(base.name)
    if n == 0:
        return
    arrays = {field: [float(v) for v in getattr(base, field)] for field in ("position", "velocity", "effort")}

    def each(change: Callable[[list], list]) -> dict:
        return {field: change(values) if values else [] for field, values in arrays.items()}

    variants = [
        ("no names, no values", [], each(lambda v: [])),
        ("names, no values", names, each(lambda v: [])),
        ("one value short", names, each(lambda v: v[:-1])),
        ("one value too many", names, each(lambda v: v + [0.1])),
        ("one name missing", names[:-1], each(lambda v: v[:-1])),
        ("a name repeated", names + [names[0]], each(lambda v: v + [0.3])),
        ("an unknown name instead of one", names[:-1] + ["no_such_joint"], arrays),
        ("an empty name", names[:-1] + [""], arrays),
        (f"{2 * n + 1} names", [f"j{i}" for i in range(2 * n + 1)], each(lambda v: [0.1] * (2 * n + 1))),
    ]
    for what, name, values in variants:
        msg = good()
        msg.name = list(name)
        for field, v in values.items():
            setattr(msg, field, list(v))
        yield "array", what, msg


def images(good: Callable[[], object], rng: random.Random) -> Iterator[Hostile]:
    """Images whose encoding, step or size disagree with their data, truncated, zero-sized, or of encodings
    a consumer may not handle (valid mono16 and 32FC1 among them)."""
    base = good()
    h, w, step, data = int(base.height), int(base.width), int(base.step), bytes(base.data)

    def image(what: str, **fields) -> Hostile:
        msg = good()
        for key, value in fields.items():
            setattr(msg, key, value)
        return "image", what, msg

    yield image("mono16 of the same bytes", encoding="mono16")
    yield image("mono16, valid", encoding="mono16", step=2 * w, data=bytes(2 * w * h))
    yield image("32FC1, valid, NaN pixels", encoding="32FC1", step=4 * w,
                data=struct.pack("<f", math.nan) * (w * h))
    yield image("16UC3, unknown to the project", encoding="16UC3")
    yield image("empty encoding", encoding="")
    yield image("encoding of 1 KiB", encoding="x" * 1024)
    for other in ("mono8", "rgb8", "bgr8"):
        if other != base.encoding:
            yield image(f"labelled {other}, data of {base.encoding}", encoding=other)
    yield image("truncated to half", data=data[: len(data) // 2])
    yield image("one byte short", data=data[:-1])
    yield image("one byte too many", data=data + b"\0")
    yield image("no data", data=b"")
    yield image("zero-sized with its data", height=0, width=0)
    yield image("zero-sized, no data", height=0, width=0, step=0, data=b"")
    yield image("zero width", width=0)
    yield image("zero height", height=0)
    yield image("step 0", step=0)
    yield image("step one byte short of a row", step=step - 1)
    yield image("step odd, data to match", step=step + 1, data=bytes((step + 1) * h))
    yield image("step larger than the data", step=10 * step)
    yield image("height twice the data", height=2 * h)
    yield image("width twice the step", width=2 * w)
    yield image("height and width swapped", height=w, width=h)
    yield image("claims 2^32-1 rows", height=UINT32_MAX)
    yield image("claims 2^32-1 columns", width=UINT32_MAX)
    yield image("step 2^32-1", step=UINT32_MAX)
    yield image("big-endian flag on 8-bit data", is_bigendian=1)
    cut = rng.randrange(1, len(data))
    yield image(f"truncated at a random {cut} of {len(data)} bytes", data=data[:cut])
    yield image("random bytes", data=bytes(rng.getrandbits(8) for _ in range(len(data))))


def camera_infos(good: Callable[[], object], rng: random.Random, odd_but_valid: bool = True) -> Iterator[Hostile]:
    """CameraInfo with zero, negative or non-finite focal lengths or principal point, no size, corrupt arrays;
    then (``odd_but_valid``) ones that are still a camera: no, or three, distortion coefficients, a model
    no one knows. A consumer must refuse the first kind and may take the second."""
    def info(what: str, k: dict | None = None, **fields) -> Hostile:
        msg = good()
        kk = [float(v) for v in msg.k]
        for index, value in (k or {}).items():
            kk[index] = value
        msg.k = kk
        for key, value in fields.items():
            setattr(msg, key, value)
        return "camera_info", what, msg

    fx, fy = float(good().k[0]), float(good().k[4])
    for value in (0.0, -fx, -1e-9, 5e-324, math.nan, math.inf, -math.inf, 1e308):
        yield info(f"fx = {value!r}", {0: value})
        yield info(f"fy = {value!r}", {4: value})
    yield info("fx = fy = 0", {0: 0.0, 4: 0.0})
    yield info("fx = fy = negative", {0: -fx, 4: -fy})
    yield info("K all zero", dict.fromkeys(range(9), 0.0))
    yield info("K[2][2] = 0", {8: 0.0})
    yield info("K[2][2] = NaN", {8: math.nan})
    for index, name in ((2, "cx"), (5, "cy")):
        for value in (math.nan, math.inf, 1e308, -1e308):
            yield info(f"{name} = {value!r}", {index: value})
    yield info("skew = NaN", {1: math.nan})
    yield info("zero width", width=0)
    yield info("zero height", height=0)
    yield info("no size", width=0, height=0)
    yield info("width 2^32-1", width=UINT32_MAX)
    yield info("NaN distortion", d=[math.nan] * 5)
    yield info("random K", {i: rng.uniform(-1e4, 1e4) for i in range(9)})
    if odd_but_valid:
        yield info("no distortion coefficients", d=[])
        yield info("3 distortion coefficients", d=[0.1, -0.2, 0.0])
        yield info("unknown distortion model", distortion_model="fisheye_of_doom")


def malformed_cdr(rng: random.Random) -> Iterator[Hostile]:
    """Bytes that no message serialises to, for a reader of raw bytes: a CDR header alone, one cut short, a
    string (a header's frame_id) claiming 2 GiB, random bytes."""
    header = b"\x00\x01\x00\x00"  # classic CDR, little-endian
    yield "cdr", "the CDR header alone", header
    yield "cdr", "a header and 3 bytes", header + b"\x01\x02\x03"
    yield "cdr", "a frame_id of 2^31 bytes", header + bytes(8) + (2 ** 31).to_bytes(4, "little") + b"ab\0\0"
    yield "cdr", "random bytes", header + bytes(rng.getrandbits(8) for _ in range(rng.randrange(4, 200)))


def burst(messages: list[object], count: int = 10_000) -> Iterator[object]:
    """``count`` messages cycling through ``messages`` (the hostile inputs of a node, as fast as sent)."""
    for i in range(count):
        yield messages[i % len(messages)]
