"""One-way latency and throughput between two processes: our runtime against bare Cyclone DDS.

Four cases: a 640x480 rgb8 sensor_msgs/Image and a geometry_msgs/TwistStamped, each sent through
vs_runtime.ros (Node, create_publisher/create_subscription, spin) and through bare cyclonedds
(DomainParticipant, Topic, DataWriter, DataReader on a WaitSet) with the same generated types and
the same QoS (reliable, keep-last 10, volatile, XCDR1). Every case runs in a fresh receiver process
and a fresh sender process, so neither runtime sees the other's participant.

Latency = receive time - header.stamp, both time.time_ns() on this machine, at a modest rate
(images 30 Hz, twists 200 Hz). Throughput = messages per second counted at the receiver while the
sender publishes as fast as it can. Ratios ours/bare come from the same run, since the machine is
shared and noisy, and each case is split into rounds run in ABBA order so that a load spike from a
neighbour is shared out between the two runtimes.

    python bench/bench_transport.py [--image-s 10] [--twist-s 5] [--throughput-s 3] [--rounds 2]
                                    [--profile] [--fixed-malloc]

``--profile`` also runs each receiver under cProfile and prints (to stderr) where its time goes.
``--fixed-malloc`` runs both sides with glibc's mmap and trim thresholds pinned high. By default
glibc serves a 900 KiB buffer by mmap, or trims the heap after freeing a few, so every image the
reader takes and deserialises is copied into freshly faulted, zeroed pages; how often that
happens depends on how many samples one take returns, which makes image throughput bimodal.
"""
from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
for package in ("vs_runtime", "vs_common"):
    sys.path.insert(0, str(ROOT / "src" / package))

TOPIC = "/bench/transport"
DEPTH = 10
WIDTH, HEIGHT = 640, 480
RATES_HZ = {"image": 30.0, "twist": 200.0}
WARMUP_S = 1.0  # samples sent before the measured window, discarded: discovery settles, caches warm
TARGET_MEDIAN_MS = {"image": 5.0, "twist": 1.0}
TARGET_OVERHEAD = 1.20  # ours may cost at most 20% more than bare Cyclone DDS


def message_type(kind: str) -> type:
    from vs_runtime import interfaces

    return {"image": interfaces.Image, "twist": interfaces.TwistStamped}[kind]


def make_message(kind: str):
    msg = message_type(kind)()
    if kind == "image":
        msg.height, msg.width, msg.encoding, msg.step = HEIGHT, WIDTH, "rgb8", 3 * WIDTH
        msg.data = random.Random(0).randbytes(HEIGHT * 3 * WIDTH)
    else:
        msg.twist.linear.x, msg.twist.angular.z = 0.1, -0.2
    return msg


def stamp(msg, phase: str) -> None:
    msg.header.frame_id = phase
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(time.time_ns(), 1_000_000_000)


# -- the two transports ----------------------------------------------------------------------------
def bare_qos():
    from cyclonedds.qos import Policy, Qos
    from cyclonedds.util import duration

    # what vs_runtime.embedded.qos gives QoSProfile(depth=10), spelled out by hand
    return Qos(Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)),
               Policy.History.KeepLast(DEPTH), Policy.Durability.Volatile,
               Policy.DataRepresentation(use_cdrv0_representation=True))


def bare_participant():
    from cyclonedds.domain import Domain, DomainParticipant

    from vs_runtime.embedded.context import cyclone_config, domain_id

    did = domain_id()
    domain = Domain(did, cyclone_config())  # the same configuration our runtime loads
    return domain, DomainParticipant(did)


def bare_topic(participant, kind: str):
    from cyclonedds.topic import Topic

    from vs_runtime import _cyclone_bytes  # noqa: F401  (a Topic of a type with a bytes field needs it)

    return Topic(participant, "rt" + TOPIC, message_type(kind))


def receive_bare(kind: str, handle) -> None:
    from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet
    from cyclonedds.internal import InvalidSample
    from cyclonedds.sub import DataReader
    from cyclonedds.util import duration

    _domain, participant = bare_participant()
    reader = DataReader(participant, bare_topic(participant, kind), qos=bare_qos())
    waitset = WaitSet(participant)
    waitset.attach(ReadCondition(reader, SampleState.Any | ViewState.Any | InstanceState.Any))
    while True:
        waitset.wait(duration(milliseconds=50))
        for sample in reader.take(N=16):
            if not isinstance(sample, InvalidSample) and not handle(sample):
                return


def receive_ours(kind: str, handle) -> None:
    from vs_runtime.ros import ExternalShutdownException, Node, init, shutdown, spin

    init(args=[])
    node = Node("bench_receiver")

    def callback(msg) -> None:
        if not handle(msg):
            shutdown()  # the rclpy way to leave spin() from a callback

    node.create_subscription(message_type(kind), TOPIC, callback, DEPTH)
    try:
        spin(node)
    except ExternalShutdownException:
        pass


def publisher_bare(kind: str):
    from cyclonedds.pub import DataWriter

    _domain, participant = bare_participant()
    writer = DataWriter(participant, bare_topic(participant, kind), qos=bare_qos())
    return writer.write, lambda: len(writer.get_matched_subscriptions()), (_domain, participant, writer)


def publisher_ours(kind: str):
    from vs_runtime.ros import Node, init

    init(args=[])
    node = Node("bench_sender")
    pub = node.create_publisher(message_type(kind), TOPIC, DEPTH)
    return pub.publish, pub.get_subscription_count, node


# -- the two roles ---------------------------------------------------------------------------------
class Tally:
    """What the receiver saw: one-way latencies of the paced phase; arrivals and CPU time of the flood."""

    def __init__(self) -> None:
        self.latency_ns: list[int] = []
        self.flood_ns: list[int] = []
        self.flood_cpu_ns: list[int] = []  # process CPU (all threads, Cyclone's too) at first and last arrival

    def __call__(self, msg) -> bool:
        now = time.time_ns()
        phase = msg.header.frame_id
        if phase == "latency":
            self.latency_ns.append(now - (msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec))
        elif phase == "flood":
            self.flood_ns.append(now)
            self.flood_cpu_ns[1:] = [time.process_time_ns()]
            if len(self.flood_cpu_ns) == 1:
                self.flood_cpu_ns.append(self.flood_cpu_ns[0])
        return phase != "done"


def run_receiver(impl: str, kind: str, profile: bool) -> dict:
    tally = Tally()
    receive = {"bare": receive_bare, "ours": receive_ours}[impl]
    if profile:
        import cProfile
        import pstats

        profiler = cProfile.Profile()
        profiler.runcall(receive, kind, tally)
        pstats.Stats(profiler, stream=sys.stderr).sort_stats("tottime").print_stats(18)
    else:
        receive(kind, tally)
    flood, cpu = tally.flood_ns, tally.flood_cpu_ns
    if len(flood) < 2:
        raise RuntimeError(f"{impl} receiver: {len(flood)} messages of the flood arrived, too few to time")
    return {"latency_ns": tally.latency_ns, "flood_received": len(flood),
            "throughput": (len(flood) - 1) / ((flood[-1] - flood[0]) / 1e9),
            "cpu_us_per_msg": (cpu[-1] - cpu[0]) / 1e3 / (len(flood) - 1)}


def paced(publish, msg, phase: str, rate_hz: float, seconds: float) -> int:
    period = 1.0 / rate_hz
    count = int(round(seconds * rate_hz))
    start = time.perf_counter()
    for i in range(count):
        delay = start + i * period - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        stamp(msg, phase)
        publish(msg)
    return count


def run_sender(impl: str, kind: str, seconds: float, flood_s: float) -> dict:
    from cyclonedds.core import DDSException

    publish, matched, keep_alive = {"bare": publisher_bare, "ours": publisher_ours}[impl](kind)
    deadline = time.monotonic() + 15.0
    while matched() < 1:
        if time.monotonic() > deadline:
            raise RuntimeError(f"{impl} sender: no subscriber matched in 15 s")
        time.sleep(0.01)
    msg = make_message(kind)
    rate = RATES_HZ[kind]
    paced(publish, msg, "warmup", rate, WARMUP_S)
    sent = paced(publish, msg, "latency", rate, seconds)
    time.sleep(0.2)
    flood, blocked = 0, 0
    end = time.perf_counter() + flood_s
    while time.perf_counter() < end:
        stamp(msg, "flood")
        try:
            publish(msg)
            flood += 1
        except DDSException:  # reliable write gave up after max_blocking_time: the reader is behind
            blocked += 1
    time.sleep(0.3)
    stamp(msg, "done")
    publish(msg)
    time.sleep(0.5)  # let the reliable protocol deliver "done" before the writer goes away
    del keep_alive
    return {"latency_sent": sent, "flood_sent": flood, "flood_blocked": blocked}


# -- the orchestrator ------------------------------------------------------------------------------
def run_case(impl: str, kind: str, seconds: float, flood_s: float, env: dict, profile: bool) -> dict:
    me = [sys.executable, str(Path(__file__).resolve()), "--impl", impl, "--kind", kind]
    receiver = subprocess.Popen(me + ["--role", "receive"] + (["--profile"] if profile else []),
                                stdout=subprocess.PIPE, env=env, text=True)
    sender = subprocess.Popen(me + ["--role", "send", "--seconds", str(seconds), "--throughput-s", str(flood_s)],
                              stdout=subprocess.PIPE, env=env, text=True)
    budget = seconds + flood_s + WARMUP_S + 30.0
    try:
        sent_out, _ = sender.communicate(timeout=budget)
        received_out, _ = receiver.communicate(timeout=10.0)
    except subprocess.TimeoutExpired:
        for process in (sender, receiver):
            process.kill()
            process.wait()
        raise RuntimeError(f"{impl}/{kind}: sender or receiver did not finish in {budget:.0f} s") from None
    if sender.returncode or receiver.returncode:
        raise RuntimeError(f"{impl}/{kind}: sender exited {sender.returncode}, receiver {receiver.returncode}")
    return {**json.loads(sent_out.splitlines()[-1]), **json.loads(received_out.splitlines()[-1])}


def pooled(runs: list[dict]) -> dict:
    """One result from several rounds: latencies and counts summed, rates averaged, rounds kept."""
    return {"latency_ns": [x for r in runs for x in r["latency_ns"]],
            "rounds": [r["throughput"] for r in runs],
            **{key: sum(r[key] for r in runs) / len(runs) for key in ("throughput", "cpu_us_per_msg")},
            **{key: sum(r[key] for r in runs) for key in ("latency_sent", "flood_sent", "flood_blocked")}}


def percentiles_ms(latency_ns: list[int]) -> tuple[float, float, float]:
    import numpy as np

    if not latency_ns:
        raise RuntimeError("the receiver got no message of the latency phase")
    p50, p90, p99 = np.percentile(np.asarray(latency_ns) / 1e6, [50, 90, 99])
    return float(p50), float(p90), float(p99)


def report(kind: str, results: dict) -> None:
    label = {"image": f"Image {WIDTH}x{HEIGHT} rgb8 ({HEIGHT * WIDTH * 3 // 1024} KiB)",
             "twist": "TwistStamped"}[kind]
    print(f"\n{label}: latency at {RATES_HZ[kind]:.0f} Hz; throughput flat out, counted at the receiver")
    print(f"  {'runtime':<14}{'median':>9}{'p90':>9}{'p99':>9}  {'received':>9}  {'msg/s':>8} {'(rounds)':<18}"
          f"{'rx CPU/msg':>10}")
    stats = {}
    for impl, name in (("bare", "bare cyclone"), ("ours", "vs_runtime.ros")):
        r = results[impl]
        stats[impl] = percentiles_ms(r["latency_ns"])
        p50, p90, p99 = stats[impl]
        rounds = "(" + " ".join(f"{x:.0f}" for x in r["rounds"]) + ")"
        blocked = f"  {r['flood_blocked']} writes timed out" if r["flood_blocked"] else ""
        print(f"  {name:<14}{p50:>7.3f}ms{p90:>7.3f}ms{p99:>7.3f}ms  {len(r['latency_ns']):>4}/{r['latency_sent']:<4}"
              f"  {r['throughput']:>8.0f} {rounds:<18}{r['cpu_us_per_msg']:>8.1f}us{blocked}")
    ours, bare = results["ours"], results["bare"]
    target = TARGET_MEDIAN_MS[kind]
    lines = [("median latency ours", stats["ours"][0], f"< {target:g} ms", stats["ours"][0] < target, "ms"),
             ("ours/bare median latency", stats["ours"][0] / stats["bare"][0], f"<= {TARGET_OVERHEAD:.2f}",
              stats["ours"][0] / stats["bare"][0] <= TARGET_OVERHEAD, ""),
             ("ours/bare throughput", ours["throughput"] / bare["throughput"], f">= {1 / TARGET_OVERHEAD:.2f}",
              ours["throughput"] / bare["throughput"] >= 1 / TARGET_OVERHEAD, ""),
             ("ours/bare rx CPU per message", ours["cpu_us_per_msg"] / bare["cpu_us_per_msg"],
              f"<= {TARGET_OVERHEAD:.2f}", ours["cpu_us_per_msg"] / bare["cpu_us_per_msg"] <= TARGET_OVERHEAD, "")]
    for text, value, target_text, met, unit in lines:
        print(f"  {text:<30}{value:>7.3f}{unit:<3} target {target_text:<9} {'met' if met else 'MISSED'}")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--image-s", type=float, default=10.0, help="seconds of 30 Hz images per runtime")
    parser.add_argument("--twist-s", type=float, default=5.0, help="seconds of 200 Hz twists per runtime")
    parser.add_argument("--throughput-s", type=float, default=3.0, help="seconds flat out per runtime and type")
    parser.add_argument("--rounds", type=int, default=2,
                        help="split each case into this many runs, alternating bare/ours (ABBA)")
    parser.add_argument("--profile", action="store_true", help="cProfile each receiver, print to stderr")
    parser.add_argument("--fixed-malloc", action="store_true",
                        help="pin glibc's mmap/trim thresholds high in both processes (see above)")
    # the child roles, started by the orchestrator with the same file
    parser.add_argument("--role", choices=("receive", "send"), help=argparse.SUPPRESS)
    parser.add_argument("--impl", choices=("bare", "ours"), help=argparse.SUPPRESS)
    parser.add_argument("--kind", choices=("image", "twist"), help=argparse.SUPPRESS)
    parser.add_argument("--seconds", type=float, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.rounds < 1:
        parser.error(f"--rounds must be at least 1, got {args.rounds}")

    if args.role == "receive":
        print(json.dumps(run_receiver(args.impl, args.kind, args.profile)), flush=True)
        return
    if args.role == "send":
        print(json.dumps(run_sender(args.impl, args.kind, args.seconds, args.throughput_s)), flush=True)
        return

    # a private domain on the loopback, and our runtime even where ROS 2 is installed
    domain = random.SystemRandom().randint(100, 230)
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": str(domain),
           "VS_RUNTIME": "dds"}
    env.pop("CYCLONEDDS_URI", None)
    if args.fixed_malloc:
        env.update(MALLOC_MMAP_THRESHOLD_=str(32 << 20), MALLOC_TRIM_THRESHOLD_=str(256 << 20))
    print(f"transport: two processes, domain {domain} on localhost, QoS reliable keep-last {DEPTH}, "
          f"{args.rounds} alternating rounds" + (", glibc malloc thresholds pinned" if args.fixed_malloc else ""),
          flush=True)
    started = time.perf_counter()
    for kind, seconds in (("image", args.image_s), ("twist", args.twist_s)):
        runs: dict[str, list[dict]] = {"bare": [], "ours": []}
        for r in range(args.rounds):
            for impl in ("bare", "ours") if r % 2 == 0 else ("ours", "bare"):  # ABBA: drift hits both alike
                runs[impl].append(run_case(impl, kind, seconds / args.rounds, args.throughput_s / args.rounds,
                                           env, args.profile))
        report(kind, {impl: pooled(r) for impl, r in runs.items()})
    print(f"\n({time.perf_counter() - started:.0f} s)")

if __name__ == "__main__":
    # `vs bench` runs this file with runpy, leaving its own command line in sys.argv: defaults then
    main([] if "vs_tools.cli" in sys.modules else sys.argv[1:])
