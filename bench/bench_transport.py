"""One-way latency and throughput between two processes: our runtime, rclpy and bare Cyclone DDS.

Two message types, a 640x480 rgb8 sensor_msgs/Image and a geometry_msgs/TwistStamped, each sent
from a publisher process to a subscriber process (both started by this bench, the same file with
``--role``) through six transports:

* ``bare``: bare cyclonedds (DomainParticipant, Topic, DataWriter, DataReader on a WaitSet) with
  the embedded runtime's generated types, QoS and Cyclone configuration: the baseline;
* ``dds``: the embedded runtime (``VS_RUNTIME=dds``: ``vs_runtime.embedded`` Node, publisher,
  subscription, executor; classes of ``vs_runtime.embedded.messages``);
* ``rclpy``: rclpy on Fast DDS with the project's profile (``import vs_runtime.ros`` sets
  FASTRTPS_DEFAULT_PROFILES_FILE to config/fastdds.xml);
* ``rclpy-defaults``: rclpy with Fast DDS defaults (the profile variables point at a file that
  does not exist; checked from the shared-memory segments the processes map);
* ``dds-rclpy`` and ``rclpy-dds``: embedded publisher -> rclpy subscriber and back (Cyclone DDS
  and Fast DDS share no memory: UDP on the loopback).

QoS everywhere: reliable, keep-last 10, volatile (rclpy's depth 10). Latency = receive time -
header.stamp, both time.time_ns() on this machine, at a modest rate (images 30 Hz, twists 200 Hz),
with the paced samples numbered so that a lost one is named. Throughput = messages per second
counted at the receiver while the sender publishes a fixed count as fast as it can. Receiver CPU
per message (getrusage of the whole receiver process) over the paced phase and over the flood.
"1st rx" = how long after the writer saw its reader matched the reader's first sample arrived; the
warm-up before the measured window waits for it. Every figure is also given as a ratio to the
embedded runtime and to bare Cyclone DDS of the same run, because the machine is shared and noisy;
each case is split into rounds, run in ABBA order (all cases forward, then all backward), so a load
spike from a neighbour is shared out between them. About 3 minutes on 2 cores.

    python bench/bench_transport.py [--image-s 6] [--twist-s 3] [--image-count 200]
                                    [--twist-count 6000] [--rounds 2] [--cases bare,dds,...]
                                    [--kinds image,twist] [--profile] [--fixed-malloc] [--markdown]

``--profile`` also runs each receiver under cProfile and prints (to stderr) where its time goes.
``--fixed-malloc`` runs both sides with glibc's mmap and trim thresholds pinned high (the
embedded runtime pins them itself; bare cyclonedds and rclpy do not). By default glibc serves a
900 KiB buffer by mmap, or trims the heap after freeing a few, so every image a reader takes and
deserialises is copied into freshly faulted, zeroed pages.
"""
from __future__ import annotations

import argparse
import functools
import json
import os
import random
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
for package in ("vs_runtime", "vs_common"):
    sys.path.insert(0, str(ROOT / "src" / package))

TOPIC = "/bench/transport"
DEPTH = 10
WIDTH, HEIGHT = 640, 480
RATES_HZ = {"image": 30.0, "twist": 200.0}
# Samples sent before the measured window, discarded: discovery settles, caches warm. The warm-up lasts
# WARMUP_S, and at least WARMUP_AFTER_FIRST_S after the receiver has had its first sample (it says so
# through a file): a writer can see its reader matched well before that reader accepts its data.
WARMUP_S = 1.0
WARMUP_AFTER_FIRST_S = 0.5
WARMUP_MAX_S = 15.0
FLOOD_CAP_S = 20.0  # a flood that takes longer than this is cut short (and says so)
TARGET_MEDIAN_MS = {"image": 5.0, "twist": 1.0}
TARGET_OVERHEAD = 1.20  # the embedded runtime may cost at most 20% more than bare Cyclone DDS
PROFILE_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")  # as vs_runtime.transport
NO_PROFILE = "/nonexistent/fastdds.xml"
DEFAULT_SHM_SEGMENT = 549408  # Fast DDS 2.14's default 512 KiB segment as it appears in /dev/shm
SAMPLE_STRIDE = 65536  # image bytes compared at the receiver: every 64 Ki-th one

# case name -> (publisher runtime, subscriber runtime, label)
CASES: dict[str, tuple[str, str, str]] = {
    "bare": ("bare", "bare", "bare cyclonedds"),
    "dds": ("dds", "dds", "embedded (dds)"),
    "rclpy": ("rclpy", "rclpy", "rclpy + profile"),
    "rclpy-defaults": ("rclpy-defaults", "rclpy-defaults", "rclpy, defaults"),
    "dds-rclpy": ("dds", "rclpy", "embedded -> rclpy"),
    "rclpy-dds": ("rclpy", "dds", "rclpy -> embedded"),
}
IMPLS = ("bare", "dds", "rclpy", "rclpy-defaults")


def is_rclpy(impl: str) -> bool:
    return impl.startswith("rclpy")


def payload() -> bytes:
    return random.Random(0).randbytes(HEIGHT * 3 * WIDTH)


# -- the runtimes ----------------------------------------------------------------------------------
def runtime_api(impl: str):
    """The module with init/Node/SingleThreadedExecutor/try_shutdown of a runtime."""
    if is_rclpy(impl):
        import vs_runtime.ros as api  # applies the project's Fast DDS profile, unless one is named

        if api.RUNTIME != "rclpy":
            raise RuntimeError(f"{impl}: vs_runtime.ros chose {api.RUNTIME}, not rclpy")
        return api
    import vs_runtime.embedded as api

    return api


def message_type(impl: str, kind: str) -> type:
    if is_rclpy(impl):
        runtime_api(impl)  # vs_runtime.ros first: the profile must be in place before rclpy loads
        from geometry_msgs.msg import TwistStamped
        from sensor_msgs.msg import Image
    else:
        from vs_runtime.embedded.messages import get_message

        Image, TwistStamped = get_message("sensor_msgs/msg/Image"), get_message("geometry_msgs/msg/TwistStamped")
    return {"image": Image, "twist": TwistStamped}[kind]


def make_message(impl: str, kind: str):
    msg = message_type(impl, kind)()
    if kind == "image":
        msg.height, msg.width, msg.encoding, msg.step = HEIGHT, WIDTH, "rgb8", 3 * WIDTH
        if is_rclpy(impl):
            import array

            msg.data = array.array("B", payload())  # what rclpy's setter stores; bytes are converted to it
        else:
            msg.data = payload()
    else:
        msg.twist.linear.x, msg.twist.angular.z = 0.1, -0.2
    return msg


def stamp(msg, phase: str, index: int | None = None) -> None:
    """Phase (and the sample's index in a paced phase) in frame_id, wall time in the stamp."""
    msg.header.frame_id = phase if index is None else f"{phase}/{index}"
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(time.time_ns(), 1_000_000_000)


def fastdds_facts(impl: str) -> dict:
    """The profile file Fast DDS was told about, and the sizes of the shared-memory data segments mapped here.

    A process maps its own segment(s) and, once it has received through shared memory, its peer's.
    """
    if not is_rclpy(impl):
        return {}
    segments = {}
    with open("/proc/self/maps") as maps:
        for line in maps:
            path = line.split()[-1]
            name = os.path.basename(path)
            if path.startswith("/dev/shm/fastrtps_") and not name.endswith("_el") and "_port" not in name:
                try:
                    segments[path] = os.path.getsize(path)
                except OSError:
                    pass
    return {"profile": os.environ.get(PROFILE_VARS[0], ""), "shm_segments": sorted(segments.values())}


# bare cyclonedds: the baseline, spelled out by hand
def bare_qos():
    from cyclonedds.qos import Policy, Qos
    from cyclonedds.util import duration

    # what vs_runtime.embedded.qos gives QoSProfile(depth=10)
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

    return Topic(participant, "rt" + TOPIC, message_type("bare", kind))


def receive_bare(kind: str, handle, deadline: float) -> dict:
    from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet
    from cyclonedds.internal import InvalidSample
    from cyclonedds.sub import DataReader
    from cyclonedds.util import duration

    _domain, participant = bare_participant()
    reader = DataReader(participant, bare_topic(participant, kind), qos=bare_qos())
    waitset = WaitSet(participant)
    waitset.attach(ReadCondition(reader, SampleState.Any | ViewState.Any | InstanceState.Any))
    while time.monotonic() < deadline:
        waitset.wait(duration(milliseconds=50))
        for sample in reader.take(N=16):
            if not isinstance(sample, InvalidSample) and not handle(sample):
                return {}
    return {}


def receive_node(impl: str, kind: str, handle, deadline: float) -> dict:
    """A Node and its subscription, driven by the runtime's SingleThreadedExecutor (what spin() does)."""
    api = runtime_api(impl)
    api.init(args=[])
    node = api.Node("bench_receiver")
    going = [True]

    def callback(msg) -> None:
        if not handle(msg):
            going[0] = False

    node.create_subscription(message_type(impl, kind), TOPIC, callback, DEPTH)
    executor = api.SingleThreadedExecutor()
    executor.add_node(node)
    while going[0] and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    facts = fastdds_facts(impl)
    node.destroy_node()
    api.try_shutdown()
    return facts


def publisher_bare(kind: str):
    from cyclonedds.pub import DataWriter

    domain, participant = bare_participant()
    writer = DataWriter(participant, bare_topic(participant, kind), qos=bare_qos())
    return writer.write, lambda: len(writer.get_matched_subscriptions()), lambda: None, (domain, participant, writer)


def publisher_node(impl: str, kind: str):
    api = runtime_api(impl)
    api.init(args=[])
    node = api.Node("bench_sender")
    pub = node.create_publisher(message_type(impl, kind), TOPIC, DEPTH)

    def close() -> None:
        node.destroy_node()
        api.try_shutdown()

    return pub.publish, pub.get_subscription_count, close, node


# -- the two roles ---------------------------------------------------------------------------------
class Tally:
    """What the receiver saw: latencies of the paced phase, arrivals of the flood, CPU time and faults of both."""

    def __init__(self, kind: str, ready_file: str) -> None:
        import numpy as np

        self.np = np
        self.kind = kind
        self.expected = np.frombuffer(payload(), np.uint8)[::SAMPLE_STRIDE].copy() if kind == "image" else None
        self.latency_ns: list[int] = []
        self.latency_index: list[int] = []  # which of the paced samples arrived
        self.warmup = 0
        self.first_ns: int | None = None  # wall time of the first arrival
        self.ready_file = ready_file
        self.flood_ns: list[int] = []
        # (user+sys CPU s, minor faults) of the whole process (DDS threads too) at the first and last arrival
        self.usage: dict[str, list[tuple[float, int]]] = {"latency": [], "flood": []}
        self.bad = 0

    def __call__(self, msg) -> bool:
        now = time.time_ns()
        phase, _, index = msg.header.frame_id.partition("/")
        if self.kind == "image":  # look at the pixels as a node would: a numpy view, no per-byte Python
            pixels = self.np.frombuffer(msg.data, self.np.uint8)
            if pixels.size != HEIGHT * WIDTH * 3 or not self.np.array_equal(pixels[::SAMPLE_STRIDE], self.expected):
                self.bad += 1
        if self.first_ns is None:
            self.first_ns = now
            Path(self.ready_file).touch()  # tell the sender: samples arrive, the warm-up can end
        if phase == "warmup":
            self.warmup += 1
        elif phase == "latency":
            self.latency_index.append(int(index))
            self.latency_ns.append(now - (msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec))
        elif phase == "flood":
            self.flood_ns.append(now)
        if phase in self.usage:
            usage = resource.getrusage(resource.RUSAGE_SELF)
            marks = self.usage[phase]
            marks[1:] = [(usage.ru_utime + usage.ru_stime, usage.ru_minflt)]
            if len(marks) == 1:
                marks.append(marks[0])
        return phase != "done"

    def per_message(self, phase: str) -> tuple[float, float] | tuple[None, None]:
        """CPU us and minor page faults per message between the phase's first and last arrival."""
        marks = self.usage[phase]
        n = len(self.latency_ns if phase == "latency" else self.flood_ns) - 1
        if n < 1:
            return None, None
        return (marks[-1][0] - marks[0][0]) * 1e6 / n, (marks[-1][1] - marks[0][1]) / n


def run_receiver(impl: str, kind: str, budget_s: float, profile: bool, ready_file: str) -> dict:
    tally = Tally(kind, ready_file)
    deadline = time.monotonic() + budget_s
    receive = receive_bare if impl == "bare" else functools.partial(receive_node, impl)
    if profile:
        import cProfile
        import pstats

        profiler = cProfile.Profile()
        facts = profiler.runcall(receive, kind, tally, deadline)
        pstats.Stats(profiler, stream=sys.stderr).sort_stats("tottime").print_stats(18)
    else:
        facts = receive(kind, tally, deadline)
    flood = tally.flood_ns
    result = {"latency_ns": tally.latency_ns, "latency_index": tally.latency_index, "warmup_received": tally.warmup,
              "first_ns": tally.first_ns,
              "flood_received": len(flood), "bad": tally.bad,
              "timed_out": time.monotonic() >= deadline, **facts}
    result["cpu_paced"], result["faults_paced"] = tally.per_message("latency")
    result["cpu_flood"], result["faults_flood"] = tally.per_message("flood")
    if len(flood) >= 2:
        result["throughput"] = (len(flood) - 1) / ((flood[-1] - flood[0]) / 1e9)
    return result


def paced(publish, msg, phase: str, rate_hz: float, seconds: float) -> int:
    period = 1.0 / rate_hz
    count = int(round(seconds * rate_hz))
    start = time.perf_counter()
    for i in range(count):
        delay = start + i * period - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        stamp(msg, phase, i)
        publish(msg)
    return count


def warm_up(publish, msg, rate_hz: float, ready_file: str) -> int:
    """Paced samples until WARMUP_S is over and the receiver has had samples for WARMUP_AFTER_FIRST_S."""
    period = 1.0 / rate_hz
    start = time.perf_counter()
    first_seen = None
    i = 0
    while True:
        now = time.perf_counter()
        if first_seen is None and os.path.exists(ready_file):
            first_seen = now
        if now - start >= WARMUP_MAX_S or (
                now - start >= WARMUP_S and first_seen is not None and now - first_seen >= WARMUP_AFTER_FIRST_S):
            return i
        delay = start + i * period - now
        if delay > 0:
            time.sleep(delay)
        stamp(msg, "warmup", i)
        publish(msg)
        i += 1


def run_sender(impl: str, kind: str, seconds: float, flood_count: int, ready_file: str) -> dict:
    publish, matched, close, keep_alive = publisher_bare(kind) if impl == "bare" else publisher_node(impl, kind)
    deadline = time.monotonic() + 15.0
    while matched() < 1:
        if time.monotonic() > deadline:
            raise RuntimeError(f"{impl} sender: no subscriber matched in 15 s")
        time.sleep(0.01)
    msg = make_message(impl, kind)
    rate = RATES_HZ[kind]
    first_ns = time.time_ns()  # the writer sees its reader: from here on samples should arrive
    warmup = warm_up(publish, msg, rate, ready_file)
    sent = paced(publish, msg, "latency", rate, seconds)
    time.sleep(0.2)
    flood, blocked = 0, 0
    start = time.perf_counter()
    cap = start + FLOOD_CAP_S
    for _ in range(flood_count):
        stamp(msg, "flood")
        try:
            publish(msg)
            flood += 1
        except Exception:  # noqa: BLE001  a reliable write gave up after max_blocking_time: the reader is behind
            blocked += 1
        if time.perf_counter() > cap:
            break
    flood_s = time.perf_counter() - start
    time.sleep(0.3)
    stamp(msg, "done")
    publish(msg)
    time.sleep(0.5)  # let the reliable protocol deliver "done" before the writer goes away
    facts = fastdds_facts(impl)
    close()
    del keep_alive
    return {"match_ns": first_ns, "warmup_sent": warmup, "latency_sent": sent, "flood_sent": flood, "flood_blocked": blocked, "flood_s": flood_s,
            "flood_cut": flood + blocked < flood_count, **{"tx_" + k: v for k, v in facts.items()}}


# -- the orchestrator ------------------------------------------------------------------------------
def impl_env(base: dict, impl: str) -> dict:
    env = dict(base)
    for var in PROFILE_VARS:
        env.pop(var, None)  # "rclpy": the project's profile applies (vs_runtime.transport sets it)
    if is_rclpy(impl):
        env.update(VS_RUNTIME="rclpy", RMW_IMPLEMENTATION="rmw_fastrtps_cpp")
        if impl == "rclpy-defaults":
            env.update(dict.fromkeys(PROFILE_VARS, NO_PROFILE))
    else:
        env["VS_RUNTIME"] = "dds"
    return env


def last_json(text: str) -> tuple[dict, list[str]]:
    lines = text.splitlines()
    for i in range(len(lines) - 1, -1, -1):
        if lines[i].startswith("{"):
            return json.loads(lines[i]), lines[:i] + lines[i + 1:]
    raise ValueError("no result line")


def run_case(case: str, kind: str, seconds: float, flood_count: int, env: dict, profile: bool,
             chatter: dict[str, set]) -> dict:
    """One round of one case: a fresh receiver process and a fresh sender process. Returns both results."""
    folder = tempfile.mkdtemp(prefix="bench_transport_")
    try:
        out = _run_case(case, kind, seconds, flood_count, env, profile, chatter, os.path.join(folder, "first_sample"))
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    if out.get("first_ns") is not None:  # how long after the writer saw its reader the first sample arrived
        out["first_ms"] = (out["first_ns"] - out["match_ns"]) / 1e6
    return out


def _run_case(case: str, kind: str, seconds: float, flood_count: int, env: dict, profile: bool,
              chatter: dict[str, set], ready_file: str) -> dict:
    pub_impl, sub_impl, _label = CASES[case]
    budget = 15.0 + WARMUP_MAX_S + seconds + FLOOD_CAP_S + 10.0
    me = [sys.executable, str(Path(__file__).resolve()), "--kind", kind]
    stderr = None if profile else subprocess.PIPE
    me += ["--ready-file", ready_file]
    receiver = subprocess.Popen(me + ["--role", "receive", "--impl", sub_impl, "--budget-s", str(budget)]
                                + (["--profile"] if profile else []),
                                stdout=subprocess.PIPE, stderr=stderr, env=impl_env(env, sub_impl), text=True)
    sender = subprocess.Popen(me + ["--role", "send", "--impl", pub_impl, "--seconds", str(seconds),
                                    "--flood-count", str(flood_count)],
                              stdout=subprocess.PIPE, stderr=stderr, env=impl_env(env, pub_impl), text=True)
    try:
        sent_out, sent_err = sender.communicate(timeout=budget + 10.0)
        if sender.returncode:  # no "done" will come: do not wait out the receiver's budget
            receiver.terminate()
        received_out, received_err = receiver.communicate(timeout=budget + 10.0)
    except subprocess.TimeoutExpired:
        for process in (sender, receiver):
            process.kill()
            process.wait()
        return {"error": f"sender or receiver did not finish in {budget + 10:.0f} s"}
    out = {}
    for role, process, text, err in (("sender", sender, sent_out, sent_err),
                                     ("receiver", receiver, received_out, received_err)):
        try:
            result, other = last_json(text)
        except ValueError:
            result, other = None, text.splitlines()
        lines = [line for line in other + (err or "").splitlines() if line.strip()]
        for line in lines:
            chatter.setdefault(clean(line)[:200], set()).add(case)
        if process.returncode or result is None:
            tail = "\n    ".join(lines[-8:])
            return {"error": f"{role} ({process.args[process.args.index('--impl') + 1]}) exited "
                             f"{process.returncode}:\n    {tail}"}
        out.update(result)
    return out


def pooled(runs: list[dict]) -> dict:
    """One result from several rounds: latencies and counts summed, rates and CPU averaged, rounds kept."""
    good = [r for r in runs if "error" not in r]
    result = {"errors": [r["error"] for r in runs if "error" in r], "runs": len(runs), "good": len(good)}
    if not good:
        return result
    result.update(
        latency_ns=[x for r in good for x in r["latency_ns"]],
        rounds=[r.get("throughput") for r in good],
        **{key: sum(r[key] for r in good) for key in
           ("latency_sent", "flood_sent", "flood_blocked", "flood_received", "bad")},
        lost=[lost_samples(r["latency_index"], r["latency_sent"]) for r in good],
        warmup=[(r["warmup_received"], r["warmup_sent"]) for r in good],
        first_ms=[r.get("first_ms") for r in good],
        flood_cut=any(r["flood_cut"] for r in good), timed_out=any(r["timed_out"] for r in good),
        rx_shm=good[0].get("shm_segments"), tx_shm=good[0].get("tx_shm_segments"))
    for key in ("throughput", "cpu_paced", "faults_paced", "cpu_flood", "faults_flood"):
        values = [r[key] for r in good if r.get(key) is not None]
        result[key] = sum(values) / len(values) if values else None
    return result


def lost_samples(received: list[int], sent: int) -> str:
    """Which paced samples did not arrive, as ranges of their indices: '' if none."""
    missing = sorted(set(range(sent)) - set(received))
    ranges: list[list[int]] = []
    for i in missing:
        if ranges and ranges[-1][1] == i - 1:
            ranges[-1][1] = i
        else:
            ranges.append([i, i])
    text = ",".join(f"{a}" if a == b else f"{a}-{b}" for a, b in ranges[:4]) + ("..." if len(ranges) > 4 else "")
    return f"#{text} of 0-{sent - 1}" if missing else ""


def percentiles_ms(latency_ns: list[int]) -> tuple[float, float, float] | tuple[None, None, None]:
    import numpy as np

    if not latency_ns:
        return None, None, None
    p50, p90, p99 = np.percentile(np.asarray(latency_ns) / 1e6, [50, 90, 99])
    return float(p50), float(p90), float(p99)


def ratio(a, b) -> float | None:
    return a / b if a is not None and b else None


def fmt(value, spec: str, width: int = 0) -> str:
    return f"{'-':>{width}}" if value is None else f"{value:>{width}{spec}}"


KIND_LABEL = {"image": f"Image {WIDTH}x{HEIGHT} rgb8 ({HEIGHT * WIDTH * 3 // 1024} KiB)", "twist": "TwistStamped"}
BASES = {"dds": "emb", "bare": "bare"}  # the two baselines every case is divided by
RATIO_KEYS = {"p50": "median", "throughput": "msg/s", "cpu_paced": "CPU", "cpu_flood": "CPU fl"}


def summarise(results: dict[str, dict]) -> dict[str, dict]:
    rows = {}
    for case, r in results.items():
        p50, p90, p99 = percentiles_ms(r.get("latency_ns", []))
        rows[case] = {**r, "p50": p50, "p90": p90, "p99": p99, "received": len(r.get("latency_ns", []))}
    return rows


def first_ms(row: dict) -> float | None:
    """The longest wait of the rounds, from the writer seeing its reader to the reader's first sample."""
    waits = [w for w in row.get("first_ms", []) if w is not None]
    return max(waits) if waits else None


def notes(row: dict) -> list[str]:
    said = [f"{e.splitlines()[0]}" for e in row["errors"][:1]]
    if row["errors"]:
        said[0] = f"{len(row['errors'])} of {row['runs']} rounds failed: {said[0]}"
    if row.get("flood_blocked"):
        said.append(f"{row['flood_blocked']} writes timed out")
    if row.get("flood_cut"):
        said.append(f"flood cut at {FLOOD_CAP_S:.0f} s")
    if row.get("timed_out"):
        said.append("receiver timed out (no 'done')")
    if row.get("bad"):
        said.append(f"{row['bad']} images with wrong pixels")
    lost = [f"round {i + 1} {text} (warm-up {w[0]}/{w[1]})" for i, (text, w) in
            enumerate(zip(row.get("lost", []), row.get("warmup", []))) if text]
    if lost:
        said.append("paced samples lost: " + "; ".join(lost))
    return said


def report(kind: str, rows: dict[str, dict], flood_count: int, rounds: int) -> None:
    print(f"\n{KIND_LABEL[kind]}: latency at {RATES_HZ[kind]:.0f} Hz; 1st rx = first sample this long after the "
          f"writer matched (worst round); throughput: {flood_count} sent flat out in {rounds} rounds, counted at the "
          f"receiver; receiver CPU per message at {RATES_HZ[kind]:.0f} Hz and in the flood")
    print(f"  {'case':<19}{'median':>9}{'p90':>9}{'p99':>9}  {'received':>11}{'1st rx':>8}  {'msg/s':>6} {'(rounds)':<12}"
          f"{'flood rx/sent':>15}{'CPU/msg':>10}{'CPU fl':>10}{'faults fl':>10}")
    for case, row in rows.items():
        if not row["good"]:
            print(f"  {CASES[case][2]:<19}FAILED: {row['errors'][0]}")
            continue
        rnd = "(" + " ".join(fmt(x, ".0f") for x in row["rounds"]) + ")"
        ms = lambda v: fmt(v, ".3f", 7) + "ms"  # noqa: E731
        us = lambda v: fmt(v, ".0f", 8) + "us"  # noqa: E731
        extra = notes(row)
        print(f"  {CASES[case][2]:<19}{ms(row['p50'])}{ms(row['p90'])}{ms(row['p99'])}"
              f"  {row['received']:>5}/{row['latency_sent']:<5}{fmt(first_ms(row), '.0f', 6)}ms"
              f"  {fmt(row['throughput'], '.0f', 6)} {rnd:<12}"
              f"{row['flood_received']:>7}/{row['flood_sent']:<7}{us(row['cpu_paced'])}{us(row['cpu_flood'])}"
              f"{fmt(row['faults_flood'], '.0f', 10)}" + ("  " + "; ".join(extra) if extra else ""))
    bases = [b for b in BASES if rows.get(b, {}).get("p50") is not None]
    if bases:
        heads = "".join(f"{name + '/' + BASES[b]:>12}" for name in RATIO_KEYS.values() for b in bases)
        print(f"  {'ratios':<19}{heads}")
        for case, row in rows.items():
            if row.get("p50") is None:
                continue
            cells = "".join(fmt(ratio(row[key], rows[b][key]), ".2f", 12) for key in RATIO_KEYS for b in bases)
            print(f"  {CASES[case][2]:<19}{cells}")
    ours, bare = rows.get("dds", {}), rows.get("bare", {})
    if ours.get("p50") is None or bare.get("p50") is None:
        return
    target = TARGET_MEDIAN_MS[kind]
    checks = [("median latency embedded", ours["p50"], f"< {target:g} ms", lambda v: v < target, "ms"),
              ("embedded/bare median", ratio(ours["p50"], bare["p50"]), f"<= {TARGET_OVERHEAD:.2f}",
               lambda v: v <= TARGET_OVERHEAD, ""),
              ("embedded/bare throughput", ratio(ours["throughput"], bare["throughput"]),
               f">= {1 / TARGET_OVERHEAD:.2f}", lambda v: v >= 1 / TARGET_OVERHEAD, ""),
              ("embedded/bare rx CPU/msg", ratio(ours["cpu_flood"], bare["cpu_flood"]),
               f"<= {TARGET_OVERHEAD:.2f}", lambda v: v <= TARGET_OVERHEAD, "")]
    for text, value, target_text, met, unit in checks:
        if value is not None:
            print(f"  {text:<30}{value:>7.3f}{unit:<3} target {target_text:<9} {'met' if met(value) else 'MISSED'}")


def check_fastdds(all_rows: dict[str, dict[str, dict]]) -> None:
    """Which Fast DDS shared-memory segments the rclpy processes mapped: the profile's 16 MiB one or only defaults.

    The receiver maps its own segments and, once data came through shared memory, the sender's: a
    receiver with two 16 MiB segments took the images through the profile's segment.
    """
    lines = []
    for kind, rows in all_rows.items():
        for case in ("rclpy", "rclpy-defaults"):
            row = rows.get(case, {})
            if row.get("rx_shm") is None:
                continue
            rx, tx = row["rx_shm"], row.get("tx_shm") or []
            big = sum(size >= 16 << 20 for size in rx)
            if case == "rclpy":
                verdict = "profile applied" if big else "PROFILE NOT APPLIED"
                if kind == "image":
                    verdict += ", images through its 16 MiB segment" if big >= 2 else ", images NOT through shared memory"
            else:
                verdict = "defaults" if rx and max(rx + tx) <= DEFAULT_SHM_SEGMENT else "NOT DEFAULTS"
                if kind == "image" and verdict == "defaults":
                    verdict += " (an image does not fit: UDP)"
            lines.append(f"  {KIND_LABEL[kind].split(' (')[0]:<19}{CASES[case][2]:<17} receiver {rx}, sender {tx}: {verdict}")
    if lines:
        print("\nFast DDS shared-memory data segments mapped (bytes; the default segment is "
              f"{DEFAULT_SHM_SEGMENT}, the profile's 16 MiB one {16 << 20} + overhead):")
        print("\n".join(lines))


def markdown(all_rows: dict[str, dict[str, dict]]) -> None:
    rate = " / ".join(f"{RATES_HZ[k]:.0f} Hz" for k in all_rows)
    print(f"\n| message | case | median | p99 | received | 1st sample | msg/s | flood rx/sent | rx CPU/msg at {rate} "
          f"| rx CPU/msg flood | median /emb, /bare | msg/s /emb, /bare | CPU ({rate}) /emb, /bare |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for kind, rows in all_rows.items():
        name = KIND_LABEL[kind].split(" (")[0]
        for case, row in rows.items():
            if row.get("p50") is None:
                print(f"| {name} | {CASES[case][2]} | failed | | | | | | | | | | |")
                continue
            rel = [", ".join(fmt(ratio(row[key], rows[b][key]) if b in rows else None, ".2f") for b in BASES)
                   for key in ("p50", "throughput", "cpu_paced")]
            print(f"| {name} | {CASES[case][2]} | {row['p50']:.3g} ms | {row['p99']:.3g} ms | "
                  f"{row['received']}/{row['latency_sent']} | {fmt(first_ms(row), '.0f')} ms | "
                  f"{fmt(row['throughput'], '.0f')} | "
                  f"{row['flood_received']}/{row['flood_sent']} | {fmt(row['cpu_paced'], '.0f')} us | "
                  f"{fmt(row['cpu_flood'], '.0f')} us | " + " | ".join(rel) + " |")


ANSI = re.compile(r"\x1b\[[0-9;]*m|\[[0-9;]*m")
TIMESTAMP = re.compile(r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d\.\d+ ?")


def clean(line: str) -> str:
    """A child's output line without colours and time stamps, so repeats are recognised."""
    return TIMESTAMP.sub("", ANSI.sub("", line)).strip()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--image-s", type=float, default=6.0, help="seconds of 30 Hz images per case")
    parser.add_argument("--twist-s", type=float, default=3.0, help="seconds of 200 Hz twists per case")
    parser.add_argument("--image-count", type=int, default=200, help="images sent flat out per case")
    parser.add_argument("--twist-count", type=int, default=6000, help="twists sent flat out per case")
    parser.add_argument("--rounds", type=int, default=2,
                        help="split each case into this many runs, the order of cases reversed every other round")
    parser.add_argument("--cases", default=",".join(CASES),
                        help=f"comma-separated subset of {','.join(CASES)} (ratios need dds and bare)")
    parser.add_argument("--kinds", default="image,twist", help="image, twist or both")
    parser.add_argument("--profile", action="store_true", help="cProfile each receiver, print to stderr")
    parser.add_argument("--fixed-malloc", action="store_true",
                        help="pin glibc's mmap/trim thresholds high in every process (see above)")
    parser.add_argument("--markdown", action="store_true", help="also print the results as one markdown table")
    # the child roles, started by the orchestrator with the same file
    parser.add_argument("--role", choices=("receive", "send"), help=argparse.SUPPRESS)
    parser.add_argument("--impl", choices=IMPLS, help=argparse.SUPPRESS)
    parser.add_argument("--kind", choices=("image", "twist"), help=argparse.SUPPRESS)
    parser.add_argument("--seconds", type=float, help=argparse.SUPPRESS)
    parser.add_argument("--flood-count", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--budget-s", type=float, help=argparse.SUPPRESS)
    parser.add_argument("--ready-file", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)

    if args.role == "receive":
        print(json.dumps(run_receiver(args.impl, args.kind, args.budget_s, args.profile, args.ready_file)), flush=True)
        return
    if args.role == "send":
        print(json.dumps(run_sender(args.impl, args.kind, args.seconds, args.flood_count, args.ready_file)),
              flush=True)
        return

    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    kinds = [k.strip() for k in args.kinds.split(",") if k.strip()]
    if args.rounds < 1:
        parser.error(f"--rounds must be at least 1, got {args.rounds}")
    if unknown := [c for c in cases if c not in CASES]:
        parser.error(f"unknown cases {unknown}: choose from {list(CASES)}")
    if unknown := [k for k in kinds if k not in RATES_HZ]:
        parser.error(f"unknown kinds {unknown}: choose from image, twist")

    # a private domain on the loopback
    domain = random.SystemRandom().randint(100, 230)
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": str(domain)}
    for var in ("CYCLONEDDS_URI", "ROS_LOCALHOST_ONLY", "ROS_STATIC_PEERS", "ROS_DISCOVERY_SERVER"):
        env.pop(var, None)
    if args.fixed_malloc:
        env.update(MALLOC_MMAP_THRESHOLD_=str(32 << 20), MALLOC_TRIM_THRESHOLD_=str(256 << 20))
    print(f"transport: publisher process -> subscriber process, domain {domain} on localhost, QoS reliable "
          f"keep-last {DEPTH}, {args.rounds} rounds in ABBA order"
          + (", glibc malloc thresholds pinned" if args.fixed_malloc else ""), flush=True)
    started = time.perf_counter()
    chatter: dict[str, set] = {}
    all_rows: dict[str, dict[str, dict]] = {}
    for kind in kinds:
        seconds = {"image": args.image_s, "twist": args.twist_s}[kind]
        count = {"image": args.image_count, "twist": args.twist_count}[kind]
        runs: dict[str, list[dict]] = {case: [] for case in cases}
        for r in range(args.rounds):
            for case in cases if r % 2 == 0 else cases[::-1]:  # ABBA: drift hits every case alike
                runs[case].append(run_case(case, kind, seconds / args.rounds, max(2, count // args.rounds), env,
                                           args.profile, chatter))
                print(".", end="", flush=True)
        all_rows[kind] = summarise({case: pooled(rs) for case, rs in runs.items()})
        print()
        report(kind, all_rows[kind], max(2, count // args.rounds) * args.rounds, args.rounds)
    check_fastdds(all_rows)
    if chatter:
        print("\nWhat the child processes printed besides their results (distinct lines, with their cases):")
        for line, where in list(chatter.items())[:12]:
            expected = "loadDefaultXMLFile" in line and where <= {"rclpy-defaults"}
            print(f"  [{','.join(sorted(where))}] {line}" + ("  (expected: no profile file)" if expected else ""))
    if args.markdown:
        markdown(all_rows)
    print(f"\n({time.perf_counter() - started:.0f} s)")


if __name__ == "__main__":
    # `vs bench` runs this file with runpy, leaving its own command line in sys.argv: defaults then
    main([] if "vs_tools.cli" in sys.modules else sys.argv[1:])
