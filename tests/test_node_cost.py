"""Each node's cost on /diagnostics (vs_runtime.cost), on both runtimes, and ``vs top`` live and on a recording.

A subject node (a subscription and a timer, nothing of its own about costs) runs in a process on one
runtime; the test sends it messages, hears its ``<fqn>: cost`` status and checks that the figures are
sane: the calls are the messages sent, CPU per call is positive and within the wall time. No timing
is asserted (bench/bench_node_cost.py measures the accounting's own cost).
"""
from __future__ import annotations

import os
import subprocess
import sys

import pytest
from graph_helpers import OutputWatcher, private_env, spin_until

TOPIC = "/cost_test/chat"
SENT = 20
SUBJECT = f"""
import sys
from vs_runtime.interfaces import String
from vs_runtime.ros import DurabilityPolicy, Node, QoSProfile, ReliabilityPolicy, run_node

class Subject(Node):
    def __init__(self):
        super().__init__("cost_subject")
        qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.create_subscription(String, "{TOPIC}", lambda msg: sum(range(20000)), qos)
        self.create_timer(0.02, self.tick)
        self.get_logger().info("subject up")

    def tick(self):
        sum(range(5000))

sys.exit(run_node(Subject))
"""


@pytest.mark.parametrize("runtime", ["rclpy", "dds"])
def test_a_node_reports_its_cost_and_vs_top_shows_it_live_and_from_a_recording(start_node, runtime, tmp_path,
                                                                               capsys):
    from vs_runtime.cost import parse_status
    from vs_runtime.interfaces import String, typestore
    from vs_runtime.ros import DurabilityPolicy, Node, QoSProfile, ReliabilityPolicy, init, try_shutdown
    from vs_tools import top
    from vs_tools.bag import BagWriter

    env = dict(start_node.env, VS_RUNTIME=runtime)
    proc = subprocess.Popen([sys.executable, "-c", SUBJECT], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env)
    start_node.procs.append(proc)
    watch = OutputWatcher(proc)
    assert watch.wait_for(lambda line: "subject up" in line, 30), watch.text()

    init(args=[])
    node = Node("cost_hand")
    heard: list[tuple[int, bytes]] = []  # /diagnostics as it came, for the recording
    latest: dict = {}
    store = typestore()

    def on_diagnostics(data: bytes) -> None:
        heard.append((len(heard) * 1_000_000_000, data))
        for status in store.deserialize_cdr(bytes(data), "diagnostic_msgs/msg/DiagnosticArray").status:
            cost = parse_status(status)
            if cost is not None and cost.node == "/cost_subject":
                latest["cost"] = cost

    try:
        from vs_runtime.interfaces import DiagnosticArray

        node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 100, raw=True)
        qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        pub = node.create_publisher(String, TOPIC, qos)  # latched: all SENT reach it even if it matches late
        for i in range(SENT):
            pub.publish(String(data=str(i)))

        def subscription():
            cost = latest.get("cost")
            return cost.callbacks.get(f"sub {TOPIC}") if cost else None

        spin_until(node, lambda: subscription() is not None and subscription().calls == SENT, 30.0,
                   f"the subject reports {SENT} calls", context=lambda: f"{latest}; {watch.text()}")
    finally:
        node.destroy_node()
        try_shutdown()

    cost = latest["cost"]
    sub = cost.callbacks[f"sub {TOPIC}"]
    assert 0 < sub.cpu_ms <= sub.wall_ms, sub
    if runtime == "rclpy":
        assert sub.drops == 0, sub  # one publisher, sequence numbers 1..SENT
    else:
        assert isinstance(sub.drops, str) and sub.drops.startswith("not reported"), sub  # said, not a 0
    (timer_label, timer), = [(k, v) for k, v in cost.callbacks.items() if k.startswith("timer 0.02 s tick")]
    assert timer.calls > 0 and 0 < timer.cpu_ms <= timer.wall_ms, (timer_label, timer)
    assert timer.drops is None  # a timer has no drops to report
    assert 0.0 <= cost.cpu_pct <= 100.0 * os.cpu_count() and cost.cpu_s > 0 and cost.uptime_s > 0, cost

    # vs top, live (on the default runtime, in a process of its own: a second participant of this
    # process would not be heard by the subject's at once): the subject, its CPU and costliest callback
    live = subprocess.run([sys.executable, "-m", "vs_tools.top", "--once", "--every", "2.5"], env=start_node.env,
                          capture_output=True, text=True, timeout=60)
    assert live.returncode == 0, live.stdout + live.stderr
    lines = live.stdout.splitlines()
    assert lines[0].split()[:3] == ["node", "cpu", "%"], lines
    row = next((line for line in lines if line.startswith("/cost_subject ")), None)
    assert row is not None and (f"sub {TOPIC}" in row or "timer 0.02 s tick" in row), lines

    # and from a recording of what was heard: the whole run's figures, the subscription's calls
    bag = tmp_path / "bag"
    writer = BagWriter(bag, flush_period=1e6, fsync=False)
    conn = writer.add_connection("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", store)
    for stamp, data in heard:
        writer.write(conn, stamp, bytes(data))
    writer.close()
    assert top.main(["--bag", str(bag)]) == 0
    out = capsys.readouterr().out
    assert "/cost_subject" in out, out
    assert top.main(["--bag", str(tmp_path / "missing")]) == 1


def test_drops_are_gaps_in_one_publishers_sequence_numbers_and_not_counted_for_several():
    from vs_runtime.cost import DROPS, SubscriptionCost

    publishers = [1]
    cost = SubscriptionCost("sub /t", lambda: publishers[0])
    for seq in (5, 6, 9, 10):  # first heard at 5: what went before is not a drop; 7 and 8 are
        cost.sequence(seq)
    assert cost.drops == 2 and cost.new_drops() == 2 and cost.new_drops() == 0
    cost.sequence(1)  # the one publisher restarted
    cost.sequence(3)
    assert cost.values()[f"sub /t: {DROPS}"] == "3"
    publishers[0] = 2
    cost.sequence(2)  # numbers going back with two publishers: theirs cannot be told apart
    assert cost.values()[f"sub /t: {DROPS}"].startswith("not reported")
    unsupported = SubscriptionCost("sub /u")
    unsupported.sequence(None)
    assert unsupported.values()[f"sub /u: {DROPS}"].startswith("not reported")


def test_vs_top_on_a_graph_that_reports_nothing_says_so_and_fails():
    # a private domain with nobody in it: the first report is waited for --wait s, then the reason
    live = subprocess.run([sys.executable, "-m", "vs_tools.top", "--once", "--wait", "1"], env=private_env(),
                          capture_output=True, text=True, timeout=60)
    assert live.returncode == 1 and "no cost report on /diagnostics within 1 s" in live.stderr, live.stderr
