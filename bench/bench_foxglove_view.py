"""What the Foxglove live view (`vs view`) costs per camera image, and how late the image reaches Foxglove.

This process publishes 640x480 rgb8 images (the simulated camera's size) at 30 Hz on /bench_view/camera/image_raw
and plays the Foxglove app (tests/foxglove_client.py). Two processes receive the images side by side:

* **bare** (the baseline): a node that only takes each image from DDS as raw CDR bytes and drops it, the
  least any node can spend on receiving an image;
* **view**: `vs view -n /bench_view`, first with the client connected but subscribed to nothing (the view
  must not receive the camera at all then), then with the client subscribed to the camera.

For each phase: the CPU time (user + system, all threads, /proc/PID/stat) per published image of each
process, the ratio view / bare, and, when watched, the latency from the publisher's stamp (wall clock,
taken just before publish) to the client's receipt of the whole WebSocket message.

    python bench/bench_foxglove_view.py [--seconds 10] [--runtime rclpy|dds]
"""
from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
for package in ("vs_runtime", "vs_common", "vs_perception", "vs_control", "vs_drivers", "vs_sim", "vs_tools"):
    sys.path.insert(0, str(ROOT / "src" / package))
sys.path.insert(0, str(ROOT / "tests"))

NS = "/bench_view"
TOPIC = f"{NS}/camera/image_raw"
WIDTH, HEIGHT, RATE = 640, 480, 30.0
TICK = os.sysconf("SC_CLK_TCK")


def process_cpu(pid: int) -> float:
    """User + system CPU seconds of a running process, every thread (/proc/PID/stat utime, stime)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def bare_subscriber() -> int:
    from vs_runtime.interfaces import Image
    from vs_runtime.ros import Node, QoSProfile, run_node

    class Bare(Node):
        def __init__(self) -> None:
            super().__init__("bench_bare_subscriber")
            self.create_subscription(Image, TOPIC, lambda data: None, QoSProfile(depth=10), raw=True)
            self.get_logger().info("bare subscriber ready")

    return run_node(Bare, ["bare"])


def _start(args: list[str], ready: str, env: dict[str, str]) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, text=True)
    for line in proc.stdout:
        if ready in line:
            return proc, line
    raise RuntimeError(f"{args} ended before it was ready")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="length of each phase")
    ap.add_argument("--runtime", choices=("rclpy", "dds"), default=None, help="default: the project's default")
    ns = ap.parse_args()
    if ns.runtime:
        os.environ["VS_RUNTIME"] = ns.runtime
    from graph_helpers import private_env

    env = private_env()
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")})
    from foxglove_client import FoxgloveClient
    from vs_common.stamps import serialized_stamp_ns
    from vs_runtime.interfaces import Image
    from vs_runtime.ros import RUNTIME, Node, QoSProfile, init, spin_once, try_shutdown

    view, line = _start([sys.executable, "-m", "vs_tools.cli", "view", "-n", NS, "--port", "0", TOPIC],
                        "Foxglove WebSocket server on", env)
    bare, _ = _start([sys.executable, __file__, "--bare"], "bare subscriber ready", env)
    init(args=[])
    node = Node("bench_view_camera")
    pub = node.create_publisher(Image, TOPIC, QoSProfile(depth=5))
    client = FoxgloveClient("127.0.0.1", int(re.search(r"ws://[^:]+:(\d+)", line).group(1)))
    frames = [np.random.default_rng(i).integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8).tobytes()
              for i in range(4)]
    sent = 0
    latencies: list[float] = []

    def run_phase(seconds: float, watched: bool) -> tuple[int, float, float]:
        nonlocal sent
        cpu0 = (process_cpu(view.pid), process_cpu(bare.pid))
        start, first = time.monotonic(), sent
        while time.monotonic() - start < seconds:
            if sent - first < (time.monotonic() - start) * RATE:
                msg = Image(height=HEIGHT, width=WIDTH, encoding="rgb8", step=3 * WIDTH, data=frames[sent % 4])
                stamp = time.time_ns()
                msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
                pub.publish(msg)
                sent += 1
            for _, _, payload in client.poll(0.002):
                now = time.time_ns()
                if watched:
                    latencies.append((now - serialized_stamp_ns(payload)) / 1e6)
            spin_once(node, timeout_sec=0.0)
        n = sent - first
        return n, (process_cpu(view.pid) - cpu0[0]) / n * 1e3, (process_cpu(bare.pid) - cpu0[1]) / n * 1e3

    try:
        deadline = time.monotonic() + 30.0
        while TOPIC not in client.channels or pub.get_subscription_count() < 1:
            client.poll(0.05)
            spin_once(node, timeout_sec=0.01)
            if time.monotonic() > deadline:
                raise RuntimeError("the view did not advertise the camera, or the bare subscriber did not match")
        run_phase(2.0, watched=False)  # warm-up: discovery settles, first allocations
        idle = run_phase(ns.seconds, watched=False)
        client.subscribe(TOPIC)
        while pub.get_subscription_count() < 2:
            client.poll(0.05)
        run_phase(2.0, watched=False)
        watched = run_phase(ns.seconds, watched=True)
        print(f"runtime {RUNTIME}; {WIDTH}x{HEIGHT} rgb8 ({3 * WIDTH * HEIGHT / 1024:.0f} KiB) at {RATE:.0f} Hz, "
              f"{ns.seconds:.0f} s a phase")
        for name, (n, view_ms, bare_ms) in (("nobody watching", idle), ("client subscribed", watched)):
            print(f"  {name:18s} {n} images: view {view_ms:.2f} ms CPU/image, bare {bare_ms:.2f} ms, "
                  f"ratio {view_ms / bare_ms:.2f}")
        lat = np.array(latencies)
        print(f"  latency publish -> client ({len(lat)} of {watched[0]} images): median {np.median(lat):.2f} ms, "
              f"p95 {np.percentile(lat, 95):.2f} ms, max {lat.max():.2f} ms")
        return 0
    finally:
        client.close()
        node.destroy_node()
        try_shutdown()
        for proc in (view, bare):
            proc.terminate()
            proc.wait(timeout=20)


if __name__ == "__main__":
    raise SystemExit(bare_subscriber() if sys.argv[1:] == ["--bare"] else main())
