"""What the per-node cost accounting (vs_runtime.cost) costs, and the cost table of the MARCO graph.

1. Overhead, ABBA (bench/abba.py) on each runtime in a process of its own: a subject node takes
   200 small messages (std_msgs/String, reliable) from a publisher node of the same process, through
   DDS, into a callback that does nothing; the same subject with the accounting off (VS_NODE_COST=off
   when it is built) is the baseline. Also the wrapper alone, called directly: ns per call.
2. The MARCO graph (vs_tools.demo.graph_run: sim, blob_detector, marco_kinematics, pioneer_driver, a
   recorder) at real_time_factor 1.0 for --seconds of sim time: the table `vs top` prints, live (the
   last --every s) and from the run's recording (`vs top --bag`, the whole run).

    python bench/bench_node_cost.py [--rounds 9] [--seconds 20] [--skip-graph]
"""
from __future__ import annotations

import argparse
import os
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
for package in ("vs_runtime", "vs_common", "vs_perception", "vs_control", "vs_drivers", "vs_sim", "vs_tools"):
    sys.path.insert(0, str(ROOT / "src" / package))
sys.path.insert(0, str(ROOT / "bench"))

MESSAGES = 200


def private_domain() -> None:
    os.environ.update(ROS_DOMAIN_ID=str(random.SystemRandom().randint(100, 230)),
                      ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")


def overhead(rounds: int) -> None:
    """Part 1 on the runtime of this process."""
    from abba import abba, load_line, spread
    from vs_runtime import cost
    from vs_runtime.interfaces import String
    from vs_runtime.ros import RUNTIME, Node, init, spin_once, try_shutdown

    private_domain()
    init(args=[])
    sender = Node("cost_bench_sender")
    subjects, pubs, got = {}, {}, {}
    for name, switch in (("off", "off"), ("on", "on")):
        os.environ[cost.ENV_VAR] = switch  # read when the node is built
        subjects[name] = Node(f"cost_bench_{name}")
        got[name] = [0]
        subjects[name].create_subscription(String, f"/cost_bench/{name}",
                                           lambda msg, n=got[name]: n.__setitem__(0, n[0] + 1), 1000)
        pubs[name] = sender.create_publisher(String, f"/cost_bench/{name}", 1000)
    os.environ.pop(cost.ENV_VAR)
    end = time.monotonic() + 30
    while not all(p.get_subscription_count() for p in pubs.values()):
        if time.monotonic() > end:
            raise RuntimeError("the subjects did not match their publishers within 30 s")
        for node in (sender, *subjects.values()):
            spin_once(node, timeout_sec=0.01)
    msg = String(data="x" * 32)

    def burst(name: str):
        def run() -> None:
            target = got[name][0] + MESSAGES
            for _ in range(MESSAGES):
                pubs[name].publish(msg)
            deadline = time.monotonic() + 30
            while got[name][0] < target:
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{name}: {target - got[name][0]} of {MESSAGES} messages never came")
                spin_once(subjects[name], timeout_sec=0.05)
        return run

    timings = abba({"accounting off": burst("off"), "accounting on": burst("on")}, rounds)
    off, on = timings["accounting off"], timings["accounting on"]
    per_msg_us = (on.seconds - off.seconds) / MESSAGES * 1e6
    print(f"[{RUNTIME}] {MESSAGES} messages per burst, {rounds} rounds; {load_line()}")
    print(f"[{RUNTIME}]   accounting off: {spread(off.seconds / MESSAGES, 1e6, 1)} us/message (baseline)")
    print(f"[{RUNTIME}]   accounting on:  {spread(on.seconds / MESSAGES, 1e6, 1)} us/message, "
          f"ratio {spread(on.ratio, 1, 3)}, difference {spread(per_msg_us, 1, 2)} us/message")
    for node in (sender, *subjects.values()):
        node.destroy_node()
    try_shutdown()

    # the wrapper alone, on a callback that does nothing
    def bare(_msg: object) -> None:
        pass

    wrapped = cost.timed(cost.CallbackCost("bench"), bare)
    calls = 200_000
    best = {}
    for name, fn in (("bare", bare), ("wrapped", wrapped)):
        runs = []
        for _ in range(5):
            start = time.perf_counter_ns()
            for _ in range(calls):
                fn(msg)
            runs.append((time.perf_counter_ns() - start) / calls)
        best[name] = np.median(runs)
    print(f"[{RUNTIME}]   the wrapper alone: {best['wrapped'] - best['bare']:.0f} ns per call "
          f"({best['bare']:.0f} ns bare, {best['wrapped']:.0f} ns wrapped; median of 5 x {calls})")


def graph_table(seconds: float, every: float) -> None:
    """Part 2: the MARCO graph's cost table, live and from its recording."""
    private_domain()
    from vs_runtime.interfaces import DiagnosticArray
    from vs_tools import top
    from vs_tools.demo import graph_run, wait_sim_time

    reports: dict = {}
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="bench_node_cost_") as tmp:
        bag = Path(tmp) / "bag"
        with graph_run("marco_sim", bag, Path(tmp) / "launch.log", {"real_time_factor": "1.0"},
                       max_duration=4 * seconds + 120) as (launcher, node):
            node.create_subscription(DiagnosticArray, "/diagnostics",
                                     lambda m: top.collect(m.status, reports, node.get_fully_qualified_name()), 100)
            wait_sim_time(node, seconds - every, timeout=4 * seconds + 90)
            reports = {name: r[-1:] for name, r in reports.items()}  # the live table: the last `every` s
            wait_sim_time(node, seconds, timeout=4 * seconds + 90)
        if launcher.failed or launcher.exit_code not in (0, None):
            print(launcher.log_text[-4000:], file=sys.stderr)
            raise RuntimeError(f"the MARCO graph failed (exit code {launcher.exit_code}); its log is above")
        print(f"MARCO graph, real_time_factor 1.0, {seconds:g} s of sim time in {time.monotonic() - started:.0f} s")
        print(f"live, the last {every:g} s (as `vs top` shows it):")
        print(top.table([top.summarize(r) for r in reports.values()]))
        print("from the recording, the whole run (`vs top --bag`):")
        top.main(["--bag", str(bag)])


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=9)
    parser.add_argument("--seconds", type=float, default=20.0, help="MARCO graph: sim seconds")
    parser.add_argument("--every", type=float, default=5.0, help="MARCO graph: the live table's seconds")
    parser.add_argument("--skip-graph", action="store_true")
    parser.add_argument("--overhead-only", action="store_true", help=argparse.SUPPRESS)  # the per-runtime child
    ns = parser.parse_args(argv)
    if ns.overhead_only:
        overhead(ns.rounds)
        return 0
    for runtime in ("rclpy", "dds"):
        # each runtime in a process of its own: one process cannot hold both as vs_runtime.ros
        child = subprocess.run([sys.executable, __file__, "--overhead-only", "--rounds", str(ns.rounds)],
                               env=dict(os.environ, VS_RUNTIME=runtime))
        if child.returncode != 0:
            return child.returncode
    if not ns.skip_graph:
        graph_table(ns.seconds, ns.every)
    return 0


if __name__ == "__main__":
    # `vs bench` runs this file with runpy, leaving its own command line in sys.argv: defaults then
    sys.exit(main([] if "vs_tools.cli" in sys.modules else sys.argv[1:]))
