"""ROS 2 message classes: the real ones under rclpy, generated ones on the embedded DDS runtime.

Node code writes ``from vs_runtime.interfaces import Image, PolygonStamped`` and gets, under ROS 2,
``sensor_msgs.msg.Image`` itself. Without ROS 2 the classes are built at import time from the
Jazzy message definitions that the ``rosbags`` library maintains (never typed in by hand), as
Cyclone DDS ``IdlStruct`` types named exactly as rmw_cyclonedds names them
(``sensor_msgs::msg::dds_::Image_``), keyless and final, so they serialise as classic CDR (XCDR1)
byte-identical to a ROS 2 peer. ``uint8[]``/``byte[]`` fields are Python ``bytes``: same wire
layout as ``sequence<uint8>``, about 20x faster to serialise.
"""
from __future__ import annotations

import dataclasses
import importlib
from functools import lru_cache
from typing import Any

from vs_runtime.backend import use_rclpy

# Short name -> full ROS type name of every message the graph uses (module attributes).
MESSAGES: dict[str, str] = {
    name.rsplit("/", 1)[1]: name
    for name in (
        "builtin_interfaces/msg/Time",
        "builtin_interfaces/msg/Duration",
        "std_msgs/msg/Header",
        "std_msgs/msg/String",
        "std_msgs/msg/Bool",
        "std_msgs/msg/Empty",
        "std_msgs/msg/Float64",
        "std_msgs/msg/Float64MultiArray",
        "std_msgs/msg/MultiArrayLayout",
        "std_msgs/msg/MultiArrayDimension",
        "geometry_msgs/msg/Point",
        "geometry_msgs/msg/Point32",
        "geometry_msgs/msg/PointStamped",
        "geometry_msgs/msg/Polygon",
        "geometry_msgs/msg/PolygonStamped",
        "geometry_msgs/msg/Pose",
        "geometry_msgs/msg/PoseStamped",
        "geometry_msgs/msg/Quaternion",
        "geometry_msgs/msg/Vector3",
        "geometry_msgs/msg/Twist",
        "geometry_msgs/msg/TwistStamped",
        "geometry_msgs/msg/Transform",
        "geometry_msgs/msg/TransformStamped",
        "sensor_msgs/msg/Image",
        "sensor_msgs/msg/CameraInfo",
        "sensor_msgs/msg/RegionOfInterest",
        "sensor_msgs/msg/JointState",
        "stereo_msgs/msg/DisparityImage",
        "nav_msgs/msg/Odometry",
        "tf2_msgs/msg/TFMessage",
        "rosgraph_msgs/msg/Clock",
        "diagnostic_msgs/msg/DiagnosticArray",
        "diagnostic_msgs/msg/DiagnosticStatus",
        "diagnostic_msgs/msg/KeyValue",
        "trajectory_msgs/msg/JointTrajectory",
        "trajectory_msgs/msg/JointTrajectoryPoint",
        "rcl_interfaces/msg/Log",
    )
}


def get_message(type_name: str) -> type:
    """Message class for ``pkg/msg/Name`` (``pkg/Name`` accepted too), as rosidl_runtime_py does."""
    parts = type_name.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or parts[1] != "msg" or not all(parts):
        raise ValueError(f"not a message type name: {type_name!r} (expected pkg/msg/Name)")
    full = "/".join(parts)
    if use_rclpy():
        module = importlib.import_module(f"{parts[0]}.msg")
        return getattr(module, parts[2])
    return _dds_type(full)


def type_name_of(msg_or_type: Any) -> str:
    """``pkg/msg/Name`` of a message instance or class, in either world."""
    cls = msg_or_type if isinstance(msg_or_type, type) else type(msg_or_type)
    ros_name = getattr(cls, "__ros_type__", None)
    if ros_name:
        return ros_name
    module = cls.__module__.split(".")  # rclpy: sensor_msgs.msg._image
    return f"{module[0]}/msg/{cls.__name__}"


def dds_type_name(ros_type: str) -> str:
    """DDS type name of a ROS type, as rmw_cyclonedds and rmw_fastrtps spell it."""
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def typestore():
    """The rosbags typestore of ROS 2 Jazzy: the definitions every generated class comes from."""
    return _typestore()


@lru_cache(maxsize=1)
def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


@lru_cache(maxsize=None)
def _dds_type(full_name: str) -> type:
    from cyclonedds.idl import make_idl_struct
    from cyclonedds.idl import types as t

    from vs_runtime import _cyclone_bytes  # noqa: F401  (teaches Cyclone's type builder about bytes)

    store = _typestore()
    if full_name not in store.fielddefs:
        raise ValueError(f"unknown message type {full_name!r}: not in the ROS 2 Jazzy definitions")
    consts, fields = store.fielddefs[full_name]

    base_types = {
        "bool": bool, "byte": t.uint8, "char": t.uint8,
        "int8": t.int8, "uint8": t.uint8, "int16": t.int16, "uint16": t.uint16,
        "int32": t.int32, "uint32": t.uint32, "int64": t.int64, "uint64": t.uint64,
        "float32": t.float32, "float64": t.float64,
    }
    base_defaults = {"bool": False, "float32": 0.0, "float64": 0.0, "string": ""}

    def resolve(desc) -> tuple[Any, Any]:
        """(annotation, default factory) of one field descriptor."""
        kind, arg = desc
        kind = int(kind)
        if kind == 1:  # BASE
            name, bound = arg
            default = base_defaults.get(name, 0)
            if name == "string":
                return (t.bounded_str[bound] if bound else str), (lambda: "")
            if name not in base_types:
                raise ValueError(f"{full_name}: field type {name} is not supported")
            return base_types[name], (lambda d=default: d)
        if kind == 2:  # NAME
            sub = _dds_type(arg)
            return sub, sub
        inner_desc, length = arg
        if int(inner_desc[0]) == 1 and inner_desc[1][0] in ("uint8", "byte", "char") and kind == 4 and not length:
            return bytes, bytes
        inner, inner_factory = resolve(inner_desc)
        if kind == 3:  # ARRAY
            return t.array[inner, length], (lambda f=inner_factory, n=length: [f() for _ in range(n)])
        if kind == 4:  # SEQUENCE
            return (t.sequence[inner, length] if length else t.sequence[inner]), list
        raise ValueError(f"{full_name}: unsupported field kind {desc!r}")

    annotations = {}
    factories = {}
    for fname, desc in fields:
        annotations[fname], factories[fname] = resolve(desc)

    pkg, _, name = full_name.split("/")
    cls = make_idl_struct(name, dds_type_name(full_name), annotations, dataclassify=False)
    for fname in annotations:
        setattr(cls, fname, dataclasses.field(default_factory=factories[fname]))
    cls = dataclasses.dataclass(cls)
    cls.__ros_type__ = full_name
    cls.__module__ = f"{pkg}.msg"
    for cname, _ctype, value in consts:
        setattr(cls, cname, value)
    return cls


def __getattr__(name: str) -> type:
    if name in MESSAGES:
        cls = get_message(MESSAGES[name])
        globals()[name] = cls
        return cls
    raise AttributeError(f"module 'vs_runtime.interfaces' has no message {name!r}")
