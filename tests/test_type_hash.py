"""The embedded runtime announces each endpoint's RIHS01 type hash as rmw does, so Jazzy peers see it."""
from __future__ import annotations

import subprocess
import sys

import pytest

from graph_helpers import end_process, spin_until

# std_msgs/msg/String's RIHS01 hash in Jazzy (REP 2011), as `ros2 topic info -v` prints it
STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
EMBEDDED_PUBLISHER = """
from vs_runtime.interfaces import String
from vs_runtime.ros import Node, init, spin
init(args=[])
node = Node("typehash_probe")
pub = node.create_publisher(String, "typehash_probe", 10)
node.create_subscription(String, "typehash_probe_in", lambda m: None, 10)
print("ready", flush=True)
spin(node)
"""


def test_rclpy_sees_the_embedded_endpoints_type_hash_as_its_own(start_node):
    pytest.importorskip("rclpy")
    from vs_runtime.interfaces import String, type_hash
    from vs_runtime.ros import RUNTIME, Node, init, try_shutdown

    if RUNTIME != "rclpy":
        pytest.skip("the peer that reads the hash is rclpy")
    assert type_hash("std_msgs/msg/String") == STRING_HASH
    env = dict(start_node.env, VS_RUNTIME="dds")
    proc = subprocess.Popen([sys.executable, "-c", EMBEDDED_PUBLISHER], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    init(args=[])
    node = Node("typehash_reader")
    try:
        mine = node.create_publisher(String, "typehash_probe", 10)  # rclpy's own endpoint, for its hash
        theirs = lambda: [i for i in node.get_publishers_info_by_topic("/typehash_probe")  # noqa: E731
                          if i.node_name == "typehash_probe"]
        readers = lambda: [i for i in node.get_subscriptions_info_by_topic("/typehash_probe_in")  # noqa: E731
                           if i.node_name == "typehash_probe"]
        spin_until(node, lambda: theirs() and readers(), 30.0, "the embedded publisher and reader discovered")
        own = next(i for i in node.get_publishers_info_by_topic("/typehash_probe") if i.node_name == "typehash_reader")
        assert str(own.topic_type_hash) == STRING_HASH
        assert str(theirs()[0].topic_type_hash) == STRING_HASH and str(readers()[0].topic_type_hash) == STRING_HASH
        node.destroy_publisher(mine)
    finally:
        node.destroy_node()
        try_shutdown()
        end_process(proc)
