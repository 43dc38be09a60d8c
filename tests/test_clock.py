"""Time, Duration and Clock of the embedded runtime, with rclpy's semantics, and its node's clock following /clock
under use_sim_time."""
from __future__ import annotations

import time

import pytest

from graph_helpers import fresh_domain
from vs_runtime.embedded.clock import Clock, ClockType, Duration, Time
from vs_runtime.embedded.messages import Duration as DurationMsg
from vs_runtime.embedded.messages import Time as TimeMsg

NS = 1_000_000_000


# -- Duration ---------------------------------------------------------------------------------------

def test_duration_adds_seconds_and_nanoseconds():
    assert Duration(seconds=1.5).nanoseconds == 1_500_000_000
    assert Duration(seconds=2, nanoseconds=7).nanoseconds == 2 * NS + 7
    assert Duration(seconds=0.1).nanoseconds == 100_000_000  # rounded, not truncated to 99_999_999
    assert Duration(seconds=-0.25).nanoseconds == -250_000_000


def test_durations_compare_and_hash_by_value():
    assert Duration(seconds=1) == Duration(nanoseconds=NS)
    assert Duration(seconds=1) < Duration(seconds=2) <= Duration(seconds=2)
    assert Duration(seconds=3) > Duration(seconds=2) >= Duration(seconds=2)
    assert len({Duration(seconds=1), Duration(nanoseconds=NS)}) == 1
    assert Duration(seconds=1) != 1


@pytest.mark.parametrize("ns, sec, nanosec", [
    (1_500_000_000, 1, 500_000_000),
    (0, 0, 0),
    (-500_000_000, -1, 500_000_000),  # builtin_interfaces/Duration: nanosec is always in [0, 1e9)
    (-2 * NS, -2, 0),
])
def test_duration_messages_keep_nanosec_non_negative(ns, sec, nanosec):
    msg = Duration(nanoseconds=ns).to_msg()
    assert isinstance(msg, DurationMsg)
    assert (msg.sec, msg.nanosec) == (sec, nanosec)
    assert Duration.from_msg(msg) == Duration(nanoseconds=ns)


# -- Time -------------------------------------------------------------------------------------------

def test_time_arithmetic_with_durations():
    t = Time(seconds=10, clock_type=ClockType.ROS_TIME)
    later = t + Duration(seconds=0.5)
    assert later.nanoseconds == 10_500_000_000 and later.clock_type == ClockType.ROS_TIME
    assert (Duration(seconds=0.5) + t) == later
    assert (later - Duration(seconds=0.5)) == t
    assert later - t == Duration(seconds=0.5)
    assert t - later == Duration(seconds=-0.5)  # a time difference may be negative


def test_time_cannot_be_negative():
    with pytest.raises(ValueError, match="negative"):
        Time(nanoseconds=-1)
    with pytest.raises(ValueError, match="negative"):
        Time(seconds=1) - Duration(seconds=2)


def test_times_order_within_one_clock_type_only():
    a, b = Time(seconds=1), Time(seconds=2)
    assert a < b and a <= b and b > a and b >= a and a != b
    assert a == Time(nanoseconds=NS)
    ros = Time(seconds=1, clock_type=ClockType.ROS_TIME)
    assert ros != a  # same instant, other clock: not the same time
    for compare in (lambda: ros < b, lambda: ros >= b, lambda: ros - b):
        with pytest.raises(TypeError, match="clock types"):
            compare()


def test_time_refuses_arithmetic_with_numbers():
    with pytest.raises(TypeError):
        Time(seconds=1) + 1
    with pytest.raises(TypeError):
        Time(seconds=1) - 1.0
    with pytest.raises(TypeError):
        Time(seconds=1) < 2


@pytest.mark.parametrize("ns", [0, 1, NS - 1, 1_712_345_678_123_456_789])
def test_time_messages_round_trip(ns):
    t = Time(nanoseconds=ns, clock_type=ClockType.ROS_TIME)
    msg = t.to_msg()
    assert isinstance(msg, TimeMsg)
    assert (msg.sec, msg.nanosec) == divmod(ns, NS) == t.seconds_nanoseconds()
    assert Time.from_msg(msg) == t
    assert Time.from_msg(msg, clock_type=ClockType.SYSTEM_TIME).clock_type == ClockType.SYSTEM_TIME


def test_times_hash_with_their_clock_type():
    assert len({Time(seconds=1), Time(nanoseconds=NS), Time(seconds=1, clock_type=ClockType.ROS_TIME)}) == 2


# -- Clock ------------------------------------------------------------------------------------------

def test_ros_clock_reads_system_time_until_overridden():
    clock = Clock(ClockType.ROS_TIME)
    before = time.time_ns()
    now = clock.now()
    after = time.time_ns()
    assert before <= now.nanoseconds <= after and now.clock_type == ClockType.ROS_TIME
    assert not clock.ros_time_is_active

    clock._set_ros_time_override(42 * NS)
    assert clock.ros_time_is_active
    assert clock.now() == Time(seconds=42, clock_type=ClockType.ROS_TIME)
    assert clock.now() == clock.now()  # simulated time stands still between /clock messages

    clock._set_ros_time_override(None)
    assert not clock.ros_time_is_active
    assert clock.now().nanoseconds >= after


def test_system_and_steady_clocks_ignore_the_override():
    system = Clock(ClockType.SYSTEM_TIME)
    system._set_ros_time_override(5)
    before = time.time_ns()
    assert system.now().nanoseconds >= before and system.now().clock_type == ClockType.SYSTEM_TIME
    steady = Clock(ClockType.STEADY_TIME)
    a, b = steady.now(), steady.now()
    assert a <= b and a.clock_type == ClockType.STEADY_TIME


def test_a_node_with_use_sim_time_follows_clock_messages(monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", str(fresh_domain()))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    from vs_runtime.embedded.context import Context
    from vs_runtime.embedded.executor import SingleThreadedExecutor
    from vs_runtime.embedded.messages import Clock as ClockMsg
    from vs_runtime.embedded.node import Node
    from vs_runtime.embedded.params import Parameter

    ctx = Context()
    ctx.init(["prog"])
    try:
        node = Node("follower", context=ctx, enable_rosout=False, cli_args=["-p", "use_sim_time:=true"])
        sim = Node("sim", context=ctx, enable_rosout=False)
        assert node.get_clock().now().nanoseconds == 0  # no /clock yet: time zero, as rclpy has it
        pub = sim.create_publisher(ClockMsg, "/clock", 10)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        msg = ClockMsg()
        msg.clock.sec, msg.clock.nanosec = 42, 5
        pub.publish(msg)
        deadline = time.monotonic() + 5.0
        while node.get_clock().now().nanoseconds == 0 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert node.get_clock().now() == Time(seconds=42, nanoseconds=5, clock_type=ClockType.ROS_TIME)

        [result] = node.set_parameters([Parameter("use_sim_time", value=False)])
        assert result.successful
        assert abs(node.get_clock().now().nanoseconds - time.time_ns()) < 10 * NS
    finally:
        ctx.shutdown()
