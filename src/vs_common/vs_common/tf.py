"""Broadcasting TF as tf2_ros does (there is no tf2_ros for Python here): /tf and /tf_static, their QoS.

Conventions (REP 105): each frame has one parent; moving transforms go on ``/tf``, fixed ones on
``/tf_static``, which is latched (transient local, depth 1). A latched topic keeps only a writer's
last sample, so a node's static broadcaster, as tf2_ros's, publishes every static transform it has
sent so far in each message. Frame names are relative (no leading ``/``); a ``frame_prefix``
(robot_state_publisher's parameter) tells two robots' frames apart in one graph.

The simulator's ground truth goes under :data:`GROUND_TRUTH_PREFIX` (``ground_truth/base_link``):
published as ``base_link`` it would give that frame a second parent beside the driver's odometry.
"""
from __future__ import annotations

from typing import Iterable

from vs_runtime.interfaces import TFMessage
from vs_runtime.ros import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_latched

TF_TOPIC = "/tf"
TF_STATIC_TOPIC = "/tf_static"
# tf2_ros's DynamicBroadcasterQoS and StaticBroadcasterQoS
TF_QOS = QoSProfile(depth=100)
TF_STATIC_QOS = qos_profile_latched
# tf2_ros's StaticListenerQoS: each static broadcaster's latched sample is a writer's own, and several may
# arrive between two spins of the reader (the simulator's and robot_state's, at start): depth 1 would keep
# the last of them only
TF_STATIC_LISTENER_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                                    durability=DurabilityPolicy.TRANSIENT_LOCAL)
GROUND_TRUTH_PREFIX = "ground_truth/"


def prefixed(prefix: str, frame: str) -> str:
    """``frame`` under ``prefix`` ("marco/" + "base_link"); a prefix without its "/" gets one."""
    if not prefix:
        return frame
    return f"{prefix.strip('/')}/{frame}"


class TransformBroadcaster:
    """Moving transforms (geometry_msgs/TransformStamped) on /tf."""

    def __init__(self, node) -> None:
        self._pub = node.create_publisher(TFMessage, TF_TOPIC, TF_QOS)

    def send(self, transforms: Iterable) -> None:
        self._pub.publish(TFMessage(transforms=list(transforms)))


class StaticTransformBroadcaster:
    """Fixed transforms on /tf_static, latched; each message holds all this node has sent (by child frame)."""

    def __init__(self, node) -> None:
        self._pub = node.create_publisher(TFMessage, TF_STATIC_TOPIC, TF_STATIC_QOS)
        self._by_child: dict[str, object] = {}

    def send(self, transforms: Iterable) -> None:
        for t in transforms:
            self._by_child[t.child_frame_id] = t
        self._pub.publish(TFMessage(transforms=list(self._by_child.values())))
