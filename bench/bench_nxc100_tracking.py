"""NXC-100: reach error on a still ball and tracking error against the ball's speed, through the whole graph.

Calibrates once in simulation (stereo, then camera-to-base, as `vs demo nxc100` does), then runs the
servo loop with the ball still and moving along its figure-eight at several speeds, for
--seconds of simulated time each. Error = distance of the tool (ground truth) from its goal beside
the ball (ground truth), after the first --settle seconds. Baseline in the same run: the still
ball's reach error; each speed is printed as a ratio to it.

    python bench/bench_nxc100_tracking.py [--speeds 0.02 0.05 0.1 0.2] [--seconds 20] [--settle 5]
"""
from __future__ import annotations

import argparse
import os
import random
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

GOAL_OFFSET = np.array([-0.07, 0.0, 0.0])  # config/nxc100.yaml: nxc100_controller goal_offset


def run(calibration: Path, work: Path, ball: str, speed: float, seconds: float, settle: float) -> np.ndarray:
    from vs_tools.bag_analysis import read_topic, stamp_ns
    from vs_tools.demo import NXC100_TOPICS, graph_run, wait_sim_time

    bag = work / f"bag_{ball}_{speed}"
    args = {"calibration": str(calibration), "ball": ball, "speed": str(speed)}
    with graph_run("nxc100_sim", bag, work / f"{ball}_{speed}.log", args, topics=NXC100_TOPICS) as (_, node):
        wait_sim_time(node, seconds, timeout=10 * seconds)
    balls = {stamp_ns(m): np.array([m.point.x, m.point.y, m.point.z]) for _, m in read_topic(bag, "/nxc100/ground_truth/ball")}
    err = [(stamp_ns(m) / 1e9, np.linalg.norm(np.array([m.point.x, m.point.y, m.point.z]) - balls[stamp_ns(m)] - GOAL_OFFSET))
           for _, m in read_topic(bag, "/nxc100/ground_truth/tool") if stamp_ns(m) in balls]
    t0 = err[0][0]
    return np.array([e for t, e in err if t > t0 + settle])


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--speeds", type=float, nargs="+", default=[0.02, 0.05, 0.1, 0.2])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--settle", type=float, default=5.0)
    args = ap.parse_args(argv)
    os.environ.update(ROS_DOMAIN_ID=str(random.randint(100, 230)), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    from vs_tools.demo import calibrate_nxc100

    start = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="bench_nxc100_") as tmp:
        work = Path(tmp)
        if calibrate_nxc100(work / "calibration", work) != 0:
            sys.exit("calibration failed")
        still = run(work / "calibration", work, "still", 0.0, args.seconds, args.settle)
        base = float(np.median(still))
        print(f"\nNXC-100 reach and tracking error, tool vs its goal beside the ball, after {args.settle} s")
        print(f"  {'ball':<14} {'median':>9} {'p90':>9} {'max':>9} {'median/still':>13}")
        print(f"  {'still':<14} {1000 * base:8.1f}mm {1000 * np.percentile(still, 90):8.1f}mm "
              f"{1000 * still.max():8.1f}mm {1.0:13.2f}")
        for speed in args.speeds:
            err = run(work / "calibration", work, "track", speed, args.seconds, args.settle)
            print(f"  {f'{speed:.2f} m/s':<14} {1000 * np.median(err):8.1f}mm {1000 * np.percentile(err, 90):8.1f}mm "
                  f"{1000 * err.max():8.1f}mm {np.median(err) / base:13.2f}", flush=True)
    print(f"({time.monotonic() - start:.0f} s)")


if __name__ == "__main__":
    main([] if "vs_tools.cli" in sys.modules else sys.argv[1:])
