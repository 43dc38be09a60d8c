"""vs_common.stamps: what a node makes of a message's stamp before it trusts it."""
from types import SimpleNamespace

import pytest

from vs_common.stamps import NS_PER_S, ahead_problem, age_problem, serialized_stamp_ns, stamp_ns


def test_a_stamp_is_nanoseconds_and_a_malformed_one_is_refused_by_its_fault():
    assert stamp_ns(SimpleNamespace(sec=3, nanosec=5)) == 3 * NS_PER_S + 5
    with pytest.raises(ValueError, match="negative"):
        stamp_ns(SimpleNamespace(sec=-1, nanosec=0))
    with pytest.raises(ValueError, match=r"outside \[0, 1e9\)"):
        stamp_ns(SimpleNamespace(sec=0, nanosec=NS_PER_S))


def _serialised_image(runtime: str, sec: int, nanosec: int) -> bytes:
    """An Image as each runtime's raw subscription hands it over: rclpy's CDR, and Cyclone's XCDR1."""
    if runtime == "rclpy":
        from rclpy.serialization import serialize_message
        from sensor_msgs.msg import Image

        msg = Image(height=2, width=3, encoding="mono8", step=3, data=bytes(range(6)))
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
        return serialize_message(msg)
    from vs_runtime.embedded import messages

    msg = messages.get_message("sensor_msgs/msg/Image")(height=2, width=3, encoding="mono8", step=3,
                                                         data=bytes(range(6)))
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    return msg.serialize()


@pytest.mark.parametrize("runtime", ["rclpy", "dds"])
def test_a_serialised_messages_stamp_is_read_from_its_header_in_either_byte_order_and_refused_alike(runtime):
    little = _serialised_image(runtime, 1_700_000_000, 123_456_789)
    assert little[1] & 1 and serialized_stamp_ns(little) == 1_700_000_000 * NS_PER_S + 123_456_789
    big = b"\x00\x00\x00\x00" + (1_700_000_000).to_bytes(4, "big") + (123_456_789).to_bytes(4, "big")
    assert serialized_stamp_ns(big) == 1_700_000_000 * NS_PER_S + 123_456_789
    with pytest.raises(ValueError, match="negative"):
        serialized_stamp_ns(b"\x00\x01\x00\x00" + (-1).to_bytes(4, "little", signed=True) + bytes(4))
    with pytest.raises(ValueError, match=r"outside \[0, 1e9\)"):
        serialized_stamp_ns(b"\x00\x01\x00\x00" + bytes(4) + NS_PER_S.to_bytes(4, "little"))
    with pytest.raises(ValueError, match="12 needed"):
        serialized_stamp_ns(little[:11])


def test_data_too_old_or_too_far_ahead_is_not_fresh_and_says_by_how_much():
    limit = NS_PER_S // 2
    assert age_problem(limit, limit, "cmd is") is None and age_problem(-limit, limit, "cmd is") is None
    assert age_problem(limit + 1, limit, "cmd is") == "cmd is 0.500 s old (limit 0.5 s)"
    assert age_problem(-2 * NS_PER_S, limit, "features are") == "features are stamped 2.000 s in the future (limit 0.5 s)"


def test_only_a_stamp_further_ahead_than_allowed_is_refused_as_ahead():
    now, limit = 100 * NS_PER_S, NS_PER_S // 10
    assert ahead_problem(now + limit, now, limit, "it is") is None
    assert ahead_problem(now - 50 * NS_PER_S, now, limit, "it is") is None  # old: for the reader to judge
    assert ahead_problem(now + 3 * NS_PER_S, now, limit, "it is") == "it is stamped 3.000 s in the future (limit 0.1 s)"
