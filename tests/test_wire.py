"""Wire compatibility with ROS 2: what the embedded runtime puts on DDS is what a ROS 2 peer reads, and back.

These test the embedded Cyclone DDS runtime (``vs_runtime.embedded``, with the message classes of
``vs_runtime.embedded.messages``) whichever runtime ``vs_runtime.ros`` gives. The other side is not
our runtime: a Cyclone DDS participant of its own takes the serialized samples undecoded, and the
``rosbags`` library (an independent CDR implementation of the Jazzy message definitions) decodes and
encodes them.
"""
from __future__ import annotations

import dataclasses
import signal
import time

import numpy as np
import pytest
from cyclonedds._clayer import ddspy_take
from cyclonedds.builtin import BuiltinDataReader, BuiltinTopicDcpsPublication
from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet
from cyclonedds.domain import DomainParticipant
from cyclonedds.qos import Policy, Qos
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration
from graph_helpers import fresh_domain
from rosbags.typesys.base import Nodetype

from vs_runtime import embedded
from vs_runtime.embedded.executor import SingleThreadedExecutor
from vs_runtime.embedded.messages import (
    CameraInfo,
    Image,
    Point32,
    PolygonStamped,
    TwistStamped,
    get_message,
)
from vs_runtime.interfaces import typestore

ANY = SampleState.Any | ViewState.Any | InstanceState.Any
CDR_LE_HEADER = b"\x00\x01\x00\x00"  # CDR little-endian (XCDR1), options 0
RNG = np.random.default_rng()


@pytest.fixture
def runtime(monkeypatch):
    """The embedded runtime, initialised on a private loopback domain; yields the domain id."""
    domain = fresh_domain()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    sigterm = signal.getsignal(signal.SIGTERM)  # init() installs its own handler: give pytest's back after
    embedded.init(args=[])
    try:
        yield domain
    finally:
        embedded.shutdown()
        signal.signal(signal.SIGTERM, sigterm)


class RawReader:
    """A reader on a participant of its own that takes serialized samples and never decodes them."""

    def __init__(self, domain: int, dds_topic: str, msg_type: type) -> None:
        self.participant = DomainParticipant(domain)
        qos = Qos(Policy.DataRepresentation(use_cdrv0_representation=True),
                  Policy.Reliability.Reliable(duration(seconds=1)), Policy.History.KeepLast(10))
        self.reader = DataReader(self.participant, Topic(self.participant, dds_topic, msg_type), qos=qos)
        self.waitset = WaitSet(self.participant)
        self.waitset.attach(ReadCondition(self.reader, ANY))

    def take_one(self, timeout: float = 5.0) -> bytes:
        deadline = time.monotonic() + timeout
        while True:
            samples = [bytes(data) for data, info in ddspy_take(self.reader._ref, ANY, 1) if info.valid_data]
            if samples:
                return samples[0]
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"nothing arrived within {timeout} s")
            self.waitset.wait(duration(seconds=min(left, 0.5)))

    def publications(self) -> list:
        return [s for s in BuiltinDataReader(self.participant, BuiltinTopicDcpsPublication).take(N=100)
                if s.participant_key != self.participant.guid]


# -- messages with random content ---------------------------------------------------------------------

def f32() -> float:
    return float(np.float32(RNG.normal(0, 300)))  # exactly representable in a float32 field


def stamped(msg, frame: str):
    msg.header.stamp.sec = int(RNG.integers(0, 2**31 - 1))
    msg.header.stamp.nanosec = int(RNG.integers(0, 10**9))
    msg.header.frame_id = frame
    return msg


def image() -> Image:
    pixels = RNG.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    return stamped(Image(height=480, width=640, encoding="rgb8", is_bigendian=0, step=1920, data=pixels.tobytes()),
                   "camera_optical_frame")


def camera_info() -> CameraInfo:
    msg = stamped(CameraInfo(height=480, width=640, distortion_model="plumb_bob"), "camera_optical_frame")
    msg.d = RNG.normal(size=5).tolist()
    msg.k, msg.r, msg.p = RNG.normal(size=9).tolist(), RNG.normal(size=9).tolist(), RNG.normal(size=12).tolist()
    msg.binning_x, msg.binning_y = 2, 3
    msg.roi.x_offset, msg.roi.y_offset, msg.roi.height, msg.roi.width, msg.roi.do_rectify = 10, 20, 100, 200, True
    return msg


def polygon() -> PolygonStamped:
    msg = stamped(PolygonStamped(), "cam")
    msg.polygon.points = [Point32(x=f32(), y=f32(), z=f32()) for _ in range(4)]
    return msg


def twist() -> TwistStamped:
    msg = stamped(TwistStamped(), "camera_optical_frame")
    for v in (msg.twist.linear, msg.twist.angular):
        v.x, v.y, v.z = RNG.normal(size=3).tolist()
    return msg


CASES = [
    pytest.param("sensor_msgs/msg/Image", "camera/image_raw", image, id="Image"),
    pytest.param("sensor_msgs/msg/CameraInfo", "camera/camera_info", camera_info, id="CameraInfo"),
    pytest.param("geometry_msgs/msg/PolygonStamped", "features", polygon, id="PolygonStamped"),
    pytest.param("geometry_msgs/msg/TwistStamped", "camera_twist", twist, id="TwistStamped"),
]


# -- our messages <-> rosbags messages, field by field -------------------------------------------------

def assert_same(ours, theirs, where: str) -> None:
    """Every field of our message equals the rosbags message's (and both have the same fields)."""
    names = [f.name for f in dataclasses.fields(ours)]
    assert names == [f.name for f in dataclasses.fields(theirs) if not f.name.startswith("__")], where
    for name in names:
        a, b, at = getattr(ours, name), getattr(theirs, name), f"{where}.{name}"
        if dataclasses.is_dataclass(a):
            assert_same(a, b, at)
        elif isinstance(a, bytes):
            assert isinstance(b, np.ndarray) and b.tobytes() == a, at
        elif isinstance(a, list) and a and dataclasses.is_dataclass(a[0]):
            assert len(a) == len(b), at
            for i, (x, y) in enumerate(zip(a, b)):
                assert_same(x, y, f"{at}[{i}]")
        elif isinstance(a, list):
            assert len(a) == len(b), at
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=at)
        else:
            assert a == b and not isinstance(b, (list, np.ndarray)), f"{at}: {a!r} != {b!r}"


def to_rosbags(ours, type_name: str):
    """The same message built with rosbags' own classes (copied field by field, no serialization)."""
    store = typestore()
    kwargs = {}
    for name, (kind, arg) in store.fielddefs[type_name][1]:
        value = getattr(ours, name)
        if kind == Nodetype.NAME:
            kwargs[name] = to_rosbags(value, arg)
        elif kind == Nodetype.BASE:
            kwargs[name] = value
        else:
            (inner_kind, inner_arg), _ = arg
            if inner_kind == Nodetype.NAME:
                kwargs[name] = [to_rosbags(v, inner_arg) for v in value]
            elif inner_arg[0] == "string":
                kwargs[name] = list(value)
            elif isinstance(value, bytes):
                kwargs[name] = np.frombuffer(value, np.uint8)
            else:
                kwargs[name] = np.asarray(value, dtype=np.dtype(inner_arg[0]))
    return store.types[type_name](**kwargs)


def spin_until(executor: SingleThreadedExecutor, predicate, timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"condition not met within {timeout} s")
        executor.spin_once(timeout_sec=0.05)


# -- tests ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("type_name, topic, make", CASES)
def test_what_we_publish_decodes_with_rosbags_field_for_field(runtime, type_name, topic, make):
    msg_type = get_message(type_name)
    node = embedded.Node("wire_pub")
    pub = node.create_publisher(msg_type, f"wire/{topic}", 10)
    raw_reader = RawReader(runtime, f"rt/wire/{topic}", msg_type)
    assert pub.get_subscription_count() == 1

    sent = make()
    pub.publish(sent)
    raw = raw_reader.take_one()

    assert raw[:4] == CDR_LE_HEADER
    decoded = typestore().deserialize_cdr(raw, type_name)
    assert_same(sent, decoded, type_name)
    # byte for byte what rosbags writes, up to the zero padding of the payload to 4 bytes
    reference = bytes(typestore().serialize_cdr(decoded, type_name))
    assert raw[:len(reference)] == reference
    assert len(raw) - len(reference) < 4 and not raw[len(reference):].strip(b"\0")


@pytest.mark.parametrize("type_name, topic, make", CASES)
def test_rosbags_bytes_published_raw_arrive_as_the_same_fields(runtime, type_name, topic, make):
    msg_type = get_message(type_name)
    pub_node, sub_node = embedded.Node("wire_pub"), embedded.Node("wire_sub")
    received, received_raw = [], []
    sub_node.create_subscription(msg_type, f"wire/{topic}", received.append, 10)
    sub_node.create_subscription(msg_type, f"wire/{topic}", received_raw.append, 10, raw=True)
    pub = pub_node.create_publisher(msg_type, f"wire/{topic}", 10)
    assert pub.get_subscription_count() == 2

    theirs = to_rosbags(make(), type_name)
    data = typestore().serialize_cdr(theirs, type_name)
    assert bytes(data[:4]) == CDR_LE_HEADER
    pub.publish(data)

    executor = SingleThreadedExecutor()
    executor.add_node(sub_node)
    try:
        spin_until(executor, lambda: received and received_raw)
    finally:
        executor.shutdown()
    [got] = received
    assert isinstance(got, msg_type)
    assert_same(got, theirs, type_name)
    assert received_raw[0][:len(data)] == bytes(data)


def test_dds_names_and_qos_are_ros_2s(runtime):
    node = embedded.Node("wire_pub", namespace="/marco")
    image_pub = node.create_publisher(Image, "camera/image_raw", embedded.qos_profile_sensor_data)
    twist_pub = node.create_publisher(TwistStamped, "/marco/camera_twist", 10)
    assert (image_pub._topic.name, image_pub._topic.typename) == \
        ("rt/marco/camera/image_raw", "sensor_msgs::msg::dds_::Image_")
    assert (twist_pub._topic.name, twist_pub._topic.typename) == \
        ("rt/marco/camera_twist", "geometry_msgs::msg::dds_::TwistStamped_")

    # what another participant discovers: names, and the classic representation only
    observer = RawReader(runtime, "rt/unrelated", Image)
    found = {}
    deadline = time.monotonic() + 5.0
    while not {"rt/marco/camera/image_raw", "rt/marco/camera_twist"} <= found.keys():
        assert time.monotonic() < deadline, f"publications not discovered, saw {sorted(found)}"
        found.update({p.topic_name: p for p in observer.publications()})
    for topic, type_name, reliable, depth in (("rt/marco/camera/image_raw", "sensor_msgs::msg::dds_::Image_", False, 5),
                                               ("rt/marco/camera_twist", "geometry_msgs::msg::dds_::TwistStamped_",
                                                True, 10)):
        qos = found[topic].qos
        assert found[topic].type_name == type_name
        rep = qos[Policy.DataRepresentation]
        assert rep.use_cdrv0_representation and not rep.use_xcdrv2_representation
        assert isinstance(qos[Policy.Reliability], Policy.Reliability.Reliable) is reliable
        assert qos[Policy.Durability] == Policy.Durability.Volatile
        assert qos[Policy.History] == Policy.History.KeepLast(depth)


def test_garbage_and_wrong_types_are_refused_and_never_sent(runtime):
    node = embedded.Node("wire_pub")
    pub = node.create_publisher(Image, "wire/image", 10)
    raw_reader = RawReader(runtime, "rt/wire/image", Image)
    assert pub.get_subscription_count() == 1
    store = typestore()
    twist_bytes = store.serialize_cdr(to_rosbags(twist(), "geometry_msgs/msg/TwistStamped"),
                                      "geometry_msgs/msg/TwistStamped")

    for garbage, problem in ((b"hello world", "not a classic CDR buffer"),
                             (b"\x00\x01", "not a classic CDR buffer"),
                             (CDR_LE_HEADER + b"\x05\x00\x00\x00", "not a sensor_msgs/msg/Image"),
                             (CDR_LE_HEADER + bytes(RNG.integers(0, 256, 64, dtype=np.uint8)),
                              "not a sensor_msgs/msg/Image"),
                             (twist_bytes, "not a sensor_msgs/msg/Image")):
        with pytest.raises(ValueError) as info:
            pub.publish(garbage)
        assert problem in str(info.value) and "wire/image" in str(info.value)
    with pytest.raises(TypeError, match="expects sensor_msgs/msg/Image, got TwistStamped"):
        pub.publish(TwistStamped())
    with pytest.raises(TypeError, match="expects sensor_msgs/msg/Image"):
        pub.publish(to_rosbags(image(), "sensor_msgs/msg/Image"))  # a rosbags object is not our message

    # nothing of the above went out: the first sample the reader gets is the good one
    good = image()
    pub.publish(good)
    assert_same(good, store.deserialize_cdr(raw_reader.take_one(), "sensor_msgs/msg/Image"), "Image")


# -- the runtime's lifecycle around the wire ---------------------------------------------------------

@pytest.fixture
def private_context(monkeypatch):
    """A context of its own (not the process default one), on a private loopback domain."""
    from vs_runtime.embedded.context import Context

    monkeypatch.setenv("ROS_DOMAIN_ID", str(fresh_domain()))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    ctx = Context()
    ctx.init(["prog"])
    return ctx


def subscribed_node(ctx):
    from vs_runtime.embedded.messages import String
    from vs_runtime.embedded.node import Node

    node = Node("lifecycle", context=ctx, enable_rosout=False)
    node.create_subscription(String, "chatter", lambda msg: None, 10)
    return node


def test_the_context_can_be_initialised_again_after_spinning(private_context):
    ctx = private_context
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(subscribed_node(ctx))
    executor.spin_once(timeout_sec=0)
    ctx.shutdown()  # as rclpy allows: the executor is simply dropped
    ctx.init(["prog"])
    try:
        subscribed_node(ctx)
    finally:
        ctx._guards.clear()  # so that this context's own shutdown cannot fail the same way
        ctx.shutdown()


def test_spin_once_in_a_loop_does_not_pile_up_dds_entities(private_context):
    from vs_runtime.embedded import spin_once

    ctx = private_context
    node = subscribed_node(ctx)
    try:
        for _ in range(5):
            spin_once(node, timeout_sec=0)
        assert len(ctx._guards) <= 1
    finally:
        ctx._guards.clear()
        ctx.shutdown()
