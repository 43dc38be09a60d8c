"""The I.Ca.Ro. board link's frame rate: the link alone in a process (the baseline) against the same link
inside the icaro_driver node's process, fed effort_cmd by this one; the board emulator in a process of its
own in both. Cases alternate A B B A, so that the machine's load falls on both alike.

Figures per case: command frames sent per second and slots missed (the link's thread too late to send),
replies taken, stale replies and silences (no reply taken for backend_timeout: the link brakes); the ratio
of the node's frame rate to the alone rate.
"""
from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
for manifest in sorted((ROOT / "src").glob("*/package.xml")):
    sys.path.insert(0, str(manifest.parent))
sys.path.insert(0, str(ROOT / "tests"))

KEYS = ("sent", "missed", "replies", "stale", "silences")


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_board(rate: float) -> tuple[subprocess.Popen, int]:
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "vs_drivers.dspace_emulator", "--port", str(port),
                             "--rate", str(rate)], stdout=subprocess.PIPE, text=True)
    proc.stdout.readline()  # it says where it listens once it does
    return proc, port


def alone(rate: float, seconds: float) -> dict[str, float]:
    from vs_drivers.dspace_link import BoardLink

    board, port = start_board(rate)
    link = BoardLink("127.0.0.1", port, rate_hz=rate, timeout_s=0.1, hold_after_s=0.1, max_age_s=0.02)
    try:
        deadline = time.monotonic() + 5.0
        while link.state() is None and time.monotonic() < deadline:
            time.sleep(0.01)  # a bench, not a test: waits for the first reply with a deadline
        before, t0 = link.counts(), time.monotonic()
        while time.monotonic() < t0 + seconds:
            state = link.state()
            link.set_torque(state.applied if state is not None and not state.braked else [102.0, 102.0, 102.0])
            time.sleep(0.005)  # a 200 Hz controller
        after, t1 = link.counts(), time.monotonic()
    finally:
        link.close()
        board.terminate()
        board.wait()
    return {k: (after[k] - before[k]) / (t1 - t0) if k in ("sent", "missed", "replies") else after[k] - before[k]
            for k in KEYS}


def in_node(rate: float, seconds: float) -> dict[str, float]:
    from graph_helpers import OutputWatcher, spin_until, vs_command
    from vs_runtime.interfaces import Bool, DiagnosticArray, JointState
    from vs_runtime.ros import Node, qos_profile_latched

    env = dict(os.environ)  # main's private domain, which this process joined
    board, port = start_board(rate)
    driver = subprocess.Popen(vs_command("run", "vs_drivers", "icaro_driver", "--ros-args", "-r", "__ns:=/bench",
                                         "-p", "backend:=hardware", "-p", "board.host:=127.0.0.1",
                                         "-p", f"board.port:={port}", "-p", f"board.rate:={float(rate)}"),
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env)
    watch = OutputWatcher(driver)
    node = Node("bench_dspace_link")
    try:
        if watch.wait_for(lambda line: "backend hardware" in line, 30.0) is None:
            raise RuntimeError(watch.text())
        pub = node.create_publisher(JointState, "/bench/effort_cmd", 10)
        e_stop = node.create_publisher(Bool, "/bench/e_stop", qos_profile_latched)
        e_stop.publish(Bool(data=False))
        reports: list[tuple[float, dict]] = []
        node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: reports.extend(
            (time.monotonic(), {kv.key: kv.value for kv in s.values}) for s in m.status
            if s.name.startswith("icaro_driver")), 10)

        def command() -> None:
            msg = JointState(name=["carriage_1", "carriage_2", "carriage_3"], effort=[102.0, 102.0, 102.0])
            msg.header.stamp = node.get_clock().now().to_msg()
            pub.publish(msg)

        spin_until(node, lambda: len(reports) >= 2, 20.0, "the driver reports", every=command, period=0.005)
        t0, before = reports[-1]
        n = len(reports)
        spin_until(node, lambda: len(reports) >= n + round(seconds), seconds + 5.0, "reports", every=command,
                   period=0.005)
        t1, after = reports[-1]
    finally:
        node.destroy_node()
        driver.terminate()
        driver.wait()
        board.terminate()
        board.wait()
    return {k: (int(after[k]) - int(before[k])) / (t1 - t0) if k in ("sent", "missed", "replies")
            else int(after[k]) - int(before[k]) for k in KEYS}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rate", type=float, default=1000.0, help="board.rate, Hz (default 1000, the seed's)")
    parser.add_argument("--seconds", type=float, default=4.0, help="per case")
    args = parser.parse_args(argv)
    from graph_helpers import private_env
    from vs_runtime.ros import init, try_shutdown

    env = private_env()
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")})
    init(args=[])
    results: dict[str, list[dict]] = {"alone": [], "node": []}
    try:
        for case in ("alone", "node", "node", "alone"):
            results[case].append((alone if case == "alone" else in_node)(args.rate, args.seconds))
    finally:
        try_shutdown()
    print(f"board.rate {args.rate:g} Hz, {args.seconds:g} s per case, load average {os.getloadavg()[0]:.1f}")
    mean = {}
    for case, runs in results.items():
        mean[case] = {k: sum(r[k] for r in runs) / len(runs) for k in KEYS}
        m = mean[case]
        print(f"  {case:6s} sent {m['sent']:6.0f}/s  missed {m['missed']:6.0f}/s  replies {m['replies']:6.0f}/s  "
              f"stale {m['stale']:5.1f}  silences {m['silences']:4.1f}  (per case)")
    print(f"  node / alone frame rate: {mean['node']['sent'] / max(mean['alone']['sent'], 1e-9):.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
