"""QoS profiles of the embedded runtime: rclpy's defaults, and the Cyclone DDS policies a ROS 2 peer matches."""
from __future__ import annotations

import dataclasses
import itertools

import pytest
from cyclonedds.qos import Policy

from vs_runtime.embedded.node import qos_from_cyclone
from vs_runtime.embedded.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    as_profile,
    qos_profile_parameters,
    qos_profile_rosout_default,
    qos_profile_sensor_data,
    qos_profile_system_default,
    to_cyclone,
)

NAMED = [qos_profile_system_default, qos_profile_sensor_data, qos_profile_parameters, qos_profile_rosout_default]
EVERY_COMBINATION = [
    QoSProfile(depth=3, reliability=r, durability=d, history=h)
    for r, d, h in itertools.product(
        (ReliabilityPolicy.RELIABLE, ReliabilityPolicy.BEST_EFFORT),
        (DurabilityPolicy.VOLATILE, DurabilityPolicy.TRANSIENT_LOCAL),
        (HistoryPolicy.KEEP_LAST, HistoryPolicy.KEEP_ALL))
]


def test_the_default_profile_is_ros_2s_reliable_volatile_keep_last_10():
    p = QoSProfile()
    assert (p.reliability, p.durability, p.history, p.depth, p.lifespan_ns) == \
        (ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE, HistoryPolicy.KEEP_LAST, 10, 0)
    assert qos_profile_system_default == p


def test_named_profiles_are_rclpys():
    assert (qos_profile_sensor_data.reliability, qos_profile_sensor_data.depth) == (ReliabilityPolicy.BEST_EFFORT, 5)
    assert qos_profile_sensor_data.durability == DurabilityPolicy.VOLATILE
    assert qos_profile_parameters.depth == 1000 and qos_profile_parameters.reliability == ReliabilityPolicy.RELIABLE
    rosout = qos_profile_rosout_default
    assert (rosout.depth, rosout.durability, rosout.lifespan_ns) == (1000, DurabilityPolicy.TRANSIENT_LOCAL, 10 * 10**9)


@pytest.mark.parametrize("depth", [0, -1])
def test_keep_last_needs_a_positive_depth(depth):
    with pytest.raises(ValueError, match=f"depth must be at least 1.*got {depth}"):
        QoSProfile(depth=depth)


def test_keep_all_ignores_the_depth():
    assert QoSProfile(depth=0, history=HistoryPolicy.KEEP_ALL).history == HistoryPolicy.KEEP_ALL


def test_profiles_are_immutable():
    with pytest.raises(dataclasses.FrozenInstanceError):
        qos_profile_sensor_data.depth = 50


def test_a_bare_int_is_a_keep_last_depth():
    p = as_profile(7)
    assert p == QoSProfile(depth=7)
    assert as_profile(qos_profile_sensor_data) is qos_profile_sensor_data
    with pytest.raises(ValueError):
        as_profile(0)


@pytest.mark.parametrize("bad", [True, 2.5, "10", None])
def test_as_profile_refuses_what_is_neither_a_profile_nor_a_depth(bad):
    with pytest.raises(TypeError, match="QoSProfile or a history depth"):
        as_profile(bad)


@pytest.mark.parametrize("profile", NAMED + EVERY_COMBINATION)
def test_every_endpoint_offers_xcdr1_only(profile):
    # XCDR2 never matches a ROS 2 peer: the classic representation must be the one offered
    rep = to_cyclone(profile)[Policy.DataRepresentation]
    assert rep.use_cdrv0_representation is True
    assert rep.use_xcdrv2_representation is False


@pytest.mark.parametrize("profile", EVERY_COMBINATION)
def test_reliability_durability_and_history_map_to_cyclone(profile):
    qos = to_cyclone(profile)
    reliable = profile.reliability == ReliabilityPolicy.RELIABLE
    assert isinstance(qos[Policy.Reliability], Policy.Reliability.Reliable) is reliable
    assert (qos[Policy.Reliability] == Policy.Reliability.BestEffort) is not reliable
    transient = profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert qos[Policy.Durability] == (Policy.Durability.TransientLocal if transient else Policy.Durability.Volatile)
    keep_all = profile.history == HistoryPolicy.KEEP_ALL
    assert qos[Policy.History] == (Policy.History.KeepAll if keep_all else Policy.History.KeepLast(profile.depth))


def test_lifespan_is_set_only_when_finite():
    assert to_cyclone(qos_profile_rosout_default)[Policy.Lifespan] == Policy.Lifespan(10 * 10**9)
    assert Policy.Lifespan not in [type(p) for p in to_cyclone(QoSProfile())]
    assert all(getattr(p, "__scope__", "") != "Lifespan" for p in to_cyclone(QoSProfile()))


def test_a_reliable_volatile_endpoint_reads_back_with_its_depth():
    back = qos_from_cyclone(to_cyclone(QoSProfile(depth=7)))
    assert (back.reliability, back.durability, back.history, back.depth) == \
        (ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE, HistoryPolicy.KEEP_LAST, 7)


@pytest.mark.parametrize("profile", [p for p in EVERY_COMBINATION if p != QoSProfile(depth=3)])
def test_a_discovered_endpoints_qos_reads_back_as_the_profile(profile):
    back = qos_from_cyclone(to_cyclone(profile))
    assert (back.reliability, back.durability, back.history) == \
        (profile.reliability, profile.durability, profile.history)
    if profile.history == HistoryPolicy.KEEP_LAST:
        assert back.depth == profile.depth


@pytest.mark.parametrize("call, option", [
    ("create_publisher", {"event_callbacks": object()}),
    ("create_subscription", {"qos_overriding_options": object()}),
    ("create_timer", {"autostart": False}),
])
def test_rclpy_options_the_embedded_runtime_lacks_are_refused_by_name(call, option, monkeypatch):
    from graph_helpers import fresh_domain
    from vs_runtime import embedded
    from vs_runtime.embedded.messages import Bool

    monkeypatch.setenv("ROS_DOMAIN_ID", str(fresh_domain()))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    ctx = embedded.Context()
    ctx.init(["prog"])
    try:
        node = embedded.Node("refuser", context=ctx, enable_rosout=False)
        args = {"create_publisher": (Bool, "x", 10), "create_subscription": (Bool, "x", lambda m: None, 10),
                "create_timer": (0.1, lambda: None)}[call]
        with pytest.raises(NotImplementedError, match=f"{next(iter(option))} not implemented by the embedded runtime"):
            getattr(node, call)(*args, **option)
        getattr(node, call)(*args)  # without the option it works
    finally:
        ctx.shutdown()


@pytest.mark.parametrize("user_uri", [
    '<CycloneDDS><Domain id="any"><General><Interfaces><NetworkInterface address="127.0.0.1"/></Interfaces>'
    '</General></Domain></CycloneDDS>',
    "file://{path}",
], ids=["inline", "file"])
def test_a_users_interface_choice_and_localhost_range_start_together(user_uri, tmp_path):
    """LOCALHOST selects lo; a CYCLONEDDS_URI selecting it too made Cyclone refuse to start (issue 7)."""
    import subprocess
    import time

    from graph_helpers import OutputWatcher, private_env, vs_command

    xml = tmp_path / "mine.xml"
    xml.write_text('<CycloneDDS><Domain id="any"><General><Interfaces><NetworkInterface address="127.0.0.1"/>'
                   '</Interfaces></General></Domain></CycloneDDS>')
    env = private_env(CYCLONEDDS_URI=user_uri.format(path=xml), VS_RUNTIME="dds")
    proc = subprocess.Popen(vs_command("run", "vs_perception", "blob_detector"), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, env=env)
    watch = OutputWatcher(proc)
    try:
        deadline, listed = time.monotonic() + 30, ""
        while "/blob_detector" not in listed.split() and time.monotonic() < deadline and proc.poll() is None:
            listed = subprocess.run(vs_command("node", "list", "--spin-time", "2"), capture_output=True, text=True,
                                    env=env, timeout=60).stdout
        assert "/blob_detector" in listed.split(), listed + watch.text()
        assert proc.poll() is None, watch.text()
    finally:
        proc.terminate()
        proc.wait(10)
    assert "DDSException" not in watch.text(), watch.text()
