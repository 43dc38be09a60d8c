"""ROS 2 message classes: the real ones under rclpy, the embedded runtime's generated ones otherwise.

Node code writes ``from vs_runtime.interfaces import Image, PolygonStamped`` and gets, under ROS 2,
``sensor_msgs.msg.Image`` itself. On the embedded Cyclone DDS runtime it gets the class that
:mod:`vs_runtime.embedded.messages` generates from the Jazzy message definitions, wire-compatible
with the ROS 2 one. That module is imported only when the embedded runtime is in force, so a ROS 2
process never loads Cyclone DDS's Python binding through here.
"""
from __future__ import annotations

import importlib
from functools import lru_cache
from typing import TYPE_CHECKING, Any

from vs_runtime.backend import use_rclpy

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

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
        "sensor_msgs/msg/TimeReference",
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


def full_type_name(type_name: str) -> str:
    """``pkg/msg/Name`` of ``pkg/msg/Name`` or ``pkg/Name``, as rosidl_runtime_py accepts them."""
    parts = type_name.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or parts[1] != "msg" or not all(parts):
        raise ValueError(f"not a message type name: {type_name!r} (expected pkg/msg/Name)")
    return "/".join(parts)


def get_message(type_name: str) -> type:
    """Message class for ``pkg/msg/Name`` (``pkg/Name`` accepted too) of the runtime in force."""
    if use_rclpy():
        return rclpy_message(type_name)
    from vs_runtime.embedded import messages

    return messages.get_message(full_type_name(type_name))


def rclpy_message(type_name: str) -> type:
    """The rclpy message class of ``pkg/msg/Name`` whatever runtime is in force (a process may hold both)."""
    pkg, _, name = full_type_name(type_name).split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def type_name_of(msg_or_type: Any) -> str:
    """``pkg/msg/Name`` of a message instance or class, in either world."""
    cls = msg_or_type if isinstance(msg_or_type, type) else type(msg_or_type)
    ros_name = getattr(cls, "__ros_type__", None)
    if ros_name:
        return ros_name
    module = cls.__module__.split(".")  # rclpy: sensor_msgs.msg._image
    return f"{module[0]}/msg/{cls.__name__}"


# The two below serve both runtimes (the recorder writes bags under rclpy too), so they live here
# rather than in vs_runtime.embedded, whose import would load Cyclone DDS into a ROS 2 process.
def dds_type_name(ros_type: str) -> str:
    """DDS type name of a ROS type, as rmw_cyclonedds and rmw_fastrtps spell it."""
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


@lru_cache(maxsize=None)
def type_hash(ros_type: str) -> str:
    """The RIHS01 type hash of ``pkg/msg/Name`` (REP 2011), as rmw announces it in an endpoint's user data."""
    return typestore().hash_rihs01(full_type_name(ros_type))


@lru_cache(maxsize=1)
def typestore() -> Typestore:
    """The rosbags typestore of ROS 2 Jazzy: the definitions every generated class comes from."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def __getattr__(name: str) -> type:
    if name in MESSAGES:
        cls = get_message(MESSAGES[name])
        globals()[name] = cls
        return cls
    raise AttributeError(f"module 'vs_runtime.interfaces' has no message {name!r}")
