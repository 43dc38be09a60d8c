"""MARCO camera-to-command latency through the graph's processes, against the chain's own compute.

The graph of config/launch/marco_sim.launch.yaml (sim, blob_detector, marco_kinematics with the composite
law, pioneer_driver, and a recorder) runs at real_time_factor 1.0 in a private domain, launched
in-process by vs_tools.demo.graph_run. The sim publishes camera/image_raw (768x576 rgb8) stamped
with sim time t; the detector answers with features stamped t, the controller with cmd_vel stamped
t. Our own node (graph_run's) subscribes to /marco/camera/image_raw (reliable, depth 5),
/marco/features and /marco/cmd_vel and notes time.monotonic() at each arrival, keyed by stamp:

    latency = arrival of cmd_vel(t) - arrival of image(t) at our node.

The image reaches our node and the detector side by side, so its transport from the sim is not
in this figure (what is: the detector's copy arriving later than ours, detection, the features'
transport, the law, the command's transport). Our node takes the image serialised (``raw=True``, as
the recorder does) and reads its stamp from the first bytes: a probe that deserialised its own 1.3 MB
copy into a message added that work to the graph's two cores (camera -> cmd_vel 10.5 ms median
against 8.8 without a probe, rclpy) and noted its arrival after it. The true figure, from the camera to the command with every transport in it, comes
from the sim's ``sim/frame_time``: the system clock's time (time.time) as each frame goes out,
stamped with the frame's time, against the system clock's time at the command's arrival:

    camera -> cmd_vel = time.time() at the arrival of cmd_vel(t) - frame_time(t).time_ref

(one machine, one clock; target under 10 ms median on the default runtime).

Baseline, same run: the one-process compute of the same chain, timed on the run's own images read
back from the recording: find_blobs + BlobTracker.update (the detector) and ServoTask.set_current +
MarcoKinematics.jacobian + ServoTask.joint_velocity + scale_to_limits (the composite law),
with the pan/tilt of the recorded joint_states. Target: end-to-end median under 15 ms.

Both runtimes in one run, one after the other (each in a process of its own, the graph and our node
on that runtime): rclpy, then the embedded runtime (VS_RUNTIME=dds), and the ratio of their medians.

    python bench/bench_marco_latency.py [--seconds 30] [--runtime both|rclpy|dds] [--keep DIR]
"""
from __future__ import annotations

import argparse
import bisect
import os
import random
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parent.parent
for package in ("vs_runtime", "vs_common", "vs_perception", "vs_control", "vs_drivers", "vs_sim", "vs_tools"):
    sys.path.insert(0, str(ROOT / "src" / package))

NS = "/marco"
WARMUP_S = 1.0  # frames stamped before this (sim time) are left out: first calls, discovery settling
TARGET_MEDIAN_MS = 15.0
PARAMS = yaml.safe_load((ROOT / "config" / "marco.yaml").read_text())["/**"]["ros__parameters"]


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def run_graph(seconds: float, workdir: Path) -> tuple[dict[str, dict[int, float]], Path, int]:
    """Run the graph for ``seconds`` of sim time; arrival times (monotonic s) per topic and stamp, bag, domain."""
    domain = random.SystemRandom().randint(100, 230)
    os.environ.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    from vs_common.stamps import serialized_stamp_ns
    from vs_tools.demo import graph_run, wait_sim_time
    from vs_runtime.interfaces import Image, PolygonStamped, TimeReference, TwistStamped
    from vs_runtime.ros import QoSProfile, ReliabilityPolicy

    arrivals: dict[str, dict[int, float]] = {"image": {}, "features": {}, "cmd": {}, "published": {}, "cmd_wall": {}}

    def note(kind: str, stamp=stamp_ns):
        def callback(msg) -> None:
            now, wall = time.monotonic(), time.time()  # first thing: what follows must not count
            key = stamp(msg)
            arrivals[kind].setdefault(key, now)
            if kind == "cmd":
                arrivals["cmd_wall"].setdefault(key, wall)
        return callback

    def on_frame_time(msg) -> None:
        arrivals["published"].setdefault(stamp_ns(msg), msg.time_ref.sec + msg.time_ref.nanosec * 1e-9)

    bag = workdir / "bag"
    with graph_run("marco_sim", bag, workdir / "launch.log", {"real_time_factor": "1.0"},
                   max_duration=4 * seconds + 120) as (launcher, node):
        node.create_subscription(Image, f"{NS}/camera/image_raw", note("image", serialized_stamp_ns),
                                 QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE), raw=True)
        node.create_subscription(PolygonStamped, f"{NS}/features", note("features"), 10)
        node.create_subscription(TwistStamped, f"{NS}/cmd_vel", note("cmd"), 10)
        node.create_subscription(TimeReference, f"{NS}/sim/frame_time", on_frame_time, 10)
        wait_sim_time(node, seconds, timeout=4 * seconds + 90)
    if launcher.failed or launcher.exit_code not in (0, None):
        print(launcher.log_text[-4000:], file=sys.stderr)
        raise RuntimeError(f"the MARCO graph failed (exit code {launcher.exit_code}); its log is above")
    return arrivals, bag, domain


def latencies_ms(arrivals: dict[str, dict[int, float]], first: str, then: str) -> np.ndarray:
    """then - first arrival, ms, for every stamp both saw after the warm-up."""
    start = int(WARMUP_S * 1e9)
    common = sorted(s for s in arrivals[first].keys() & arrivals[then].keys() if s >= start)
    return np.array([(arrivals[then][s] - arrivals[first][s]) * 1e3 for s in common])


def compute_times_ms(bag: Path) -> tuple[dict[str, np.ndarray], int]:
    """Per-frame compute of the detector and of the composite law, in this process, on the recorded images."""
    from vs_tools.bag_analysis import read_topic
    from vs_common.camera_model import PinholeCamera
    from vs_common.image import image_to_numpy
    from vs_control.feature_servo import centred_square
    from vs_control.features import FeaturePoint2D, Interaction
    from vs_control.marco_kinematics import MarcoKinematics, MarcoParams
    from vs_control.servo_task import ServoTask
    from vs_perception.blobs import BlobParams, BlobTracker, find_blobs
    from vs_perception.pose import point_depths, square_target

    start = int(WARMUP_S * 1e9)
    frames = [(stamp_ns(m), image_to_numpy(m)) for _, m in read_topic(bag, f"{NS}/camera/image_raw")
              if stamp_ns(m) >= start]
    joints = sorted((stamp_ns(m), dict(zip(m.name, m.position))) for _, m in read_topic(bag, f"{NS}/joint_states"))
    joint_stamps = [s for s, _ in joints]
    params = BlobParams(**{k.split(".", 1)[1]: v for k, v in PARAMS.items() if k.startswith("blobs.")})
    camera = PinholeCamera(PARAMS["camera.width"], PARAMS["camera.height"], PARAMS["camera.fx"], PARAMS["camera.fy"],
                           PARAMS["camera.cx"], PARAMS["camera.cy"])
    kin = MarcoKinematics(MarcoParams.from_parameters(PARAMS))
    s_star = centred_square(camera, PARAMS["control.desired_depth"], PARAMS["target.side"])
    task = ServoTask(FeaturePoint2D(s_star, PARAMS["control.desired_depth"], camera), PARAMS["control.gain"],
                     PARAMS["control.interaction"])
    # as the node (vs_control.feature_servo): current depths from the square's P4P pose where L needs them
    needs_depth = task.interaction in (Interaction.CURRENT, Interaction.MEAN)
    square = square_target(PARAMS["target.side"]) if needs_depth else None
    tracker = BlobTracker(len(s_star), 60.0)  # the detector node's default max_jump
    detect, law = [], []
    for stamp, image in frames:
        latest = joints[max(bisect.bisect_right(joint_stamps, stamp) - 1, 0)][1]
        t0 = time.perf_counter()
        points = tracker.update(find_blobs(image, params).points)
        t1 = time.perf_counter()
        if points is None:
            continue  # the pattern lost: the controller sends the null command, no law to time
        depth = None if square is None else point_depths(points, camera, square)
        task.set_current(FeaturePoint2D(points, depth, camera))
        kin.scale_to_limits(task.joint_velocity(kin.jacobian(latest["pan"], latest["tilt"])).q_dot)
        t2 = time.perf_counter()
        detect.append(t1 - t0)
        law.append(t2 - t1)
    if not detect:
        raise RuntimeError(f"no recorded image showed the whole pattern ({len(frames)} images after the warm-up)")
    detect_ms, law_ms = np.array(detect) * 1e3, np.array(law) * 1e3
    return {"detect": detect_ms, "law": law_ms, "total": detect_ms + law_ms}, len(frames)


def graph_reports(bag: Path) -> tuple[float, float]:
    """From the last diagnostics of the run: the detector's own mean ms per frame, the sim's real-time factor."""
    from vs_tools.bag_analysis import read_topic

    values: dict[str, dict[str, str]] = {}
    for _, msg in read_topic(bag, "/diagnostics"):
        for status in msg.status:
            values[status.name] = {kv.key: kv.value for kv in status.values}
    detector = next(v for name, v in values.items() if name.startswith("blob_detector"))
    sim = next(v for name, v in values.items() if name.startswith("sim"))
    return float(detector["mean_ms"]), float(sim["real_time_factor_run"])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=30.0, help="simulated seconds of the run")
    parser.add_argument("--keep", type=Path, help="keep the recording and the launch log in this directory")
    parser.add_argument("--runtime", choices=("both", "rclpy", "dds"), default="both")
    args = parser.parse_args(argv)
    if not args.seconds > WARMUP_S + 1:
        parser.error(f"--seconds must exceed {WARMUP_S + 1:g}")
    if args.runtime == "both":
        both_runtimes(args)
        return
    if os.environ.get("VS_RUNTIME") != args.runtime:
        parser.error(f"--runtime {args.runtime} needs VS_RUNTIME={args.runtime} (the runtime is chosen at import)")

    workdir = Path(tempfile.mkdtemp(prefix="bench_marco_latency_")) if args.keep is None else args.keep
    workdir.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    try:
        arrivals, bag, domain = run_graph(args.seconds, workdir)
        wall = time.perf_counter() - started
        compute, recorded = compute_times_ms(bag)
        detector_ms, rtf = graph_reports(bag)
    finally:
        if args.keep is None:
            shutil.rmtree(workdir, ignore_errors=True)

    end_to_end = latencies_ms(arrivals, "image", "cmd")
    if end_to_end.size == 0:
        raise RuntimeError(f"no cmd_vel matched an image by stamp ({len(arrivals['image'])} images, "
                           f"{len(arrivals['cmd'])} commands arrived)")
    camera_to_cmd = latencies_ms(arrivals, "published", "cmd_wall")
    stages = {"camera -> cmd_vel (all of it)": camera_to_cmd,
              "image -> cmd_vel (end to end)": end_to_end,
              "  image -> features": latencies_ms(arrivals, "image", "features"),
              "  features -> cmd_vel": latencies_ms(arrivals, "features", "cmd")}
    images_after = sum(1 for s in arrivals["image"] if s >= WARMUP_S * 1e9)
    print(f"MARCO graph asked for real time, domain {domain}: {args.seconds:g} s of sim time in {wall:.0f} s of "
          f"wall time (the sim reports a real-time factor of {rtf:.2f}; in lockstep each frame is answered "
          f"before the next); {len(end_to_end)} of {images_after} images after the first {WARMUP_S:g} s "
          f"answered by a cmd_vel with their stamp")
    print("latency: camera = the sim's publish of the image (sim/frame_time, system clock), transport included; "
          "image = its arrival at our node, transport not included (see the docstring)")
    print(f"  {'':<31}{'median':>9}{'p90':>9}{'p99':>9}{'max':>9}")
    for name, values in stages.items():
        p50, p90, p99 = np.percentile(values, [50, 90, 99])
        print(f"  {name:<31}{p50:>7.2f}ms{p90:>7.2f}ms{p99:>7.2f}ms{values.max():>7.2f}ms")
    print(f"  blob_detector's own busy time per frame in the graph (its diagnostics, mean): {detector_ms:.2f} ms")
    print(f"in-process compute on the {len(compute['total'])} recorded images with the whole pattern "
          f"(of {recorded}):")
    for name, key in (("detector (find_blobs + tracker)", "detect"), ("composite law (L J)+ e", "law"),
                      ("both", "total")):
        p50, p90 = np.percentile(compute[key], [50, 90])
        print(f"  {name:<31}{p50:>7.3f}ms median{p90:>8.3f}ms p90")
    median, compute_median = float(np.median(end_to_end)), float(np.median(compute["total"]))
    print(f"  end-to-end / compute (medians)  {median / compute_median:.2f}")
    print(f"  end-to-end median {median:.2f} ms, target < {TARGET_MEDIAN_MS:g} ms: "
          f"{'met' if median < TARGET_MEDIAN_MS else 'MISSED'}")
    print(f"RESULT runtime={args.runtime} median_ms={median:.3f} camera_ms={float(np.median(camera_to_cmd)):.3f} "
          f"compute_ms={compute_median:.3f} rtf={rtf:.3f}")


def both_runtimes(args) -> None:
    """This bench once per runtime, each in its own process (a process has one runtime), then the ratio."""
    results = {}
    for runtime in ("rclpy", "dds"):
        cmd = [sys.executable, __file__, "--seconds", str(args.seconds), "--runtime", runtime]
        if args.keep is not None:
            cmd += ["--keep", str(args.keep / runtime)]
        print(f"==== {runtime} ====", flush=True)
        out = subprocess.run(cmd, env=dict(os.environ, VS_RUNTIME=runtime), capture_output=True, text=True)
        print(out.stdout, end="")
        if out.returncode != 0:
            print(out.stderr[-4000:], file=sys.stderr)
            raise RuntimeError(f"the {runtime} run failed")
        line = next(line for line in out.stdout.splitlines() if line.startswith("RESULT "))
        results[runtime] = {k: float(v) for k, v in (item.split("=") for item in line.split()[2:])}
    r, d = results["rclpy"], results["dds"]
    print("==== both ====")
    print(f"image -> cmd_vel median: rclpy {r['median_ms']:.2f} ms, embedded {d['median_ms']:.2f} ms, "
          f"rclpy / embedded {r['median_ms'] / d['median_ms']:.2f} (goal 1.2)")
    print(f"camera -> cmd_vel median (transport included): rclpy {r['camera_ms']:.2f} ms, embedded "
          f"{d['camera_ms']:.2f} ms, rclpy / embedded {r['camera_ms'] / d['camera_ms']:.2f} (goal: under 10 ms on rclpy)")
    print(f"real-time factor: rclpy {r['rtf']:.2f}, embedded {d['rtf']:.2f}")


if __name__ == "__main__":
    # `vs bench` runs this file with runpy, leaving its own command line in sys.argv: defaults then
    main([] if "vs_tools.cli" in sys.modules else sys.argv[1:])
