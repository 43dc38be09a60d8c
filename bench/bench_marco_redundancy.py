"""MARCO's heading at the goal (issue 12, point 3): convergence time with and without the faded axis gains.

The law of config/marco.yaml's marco_kinematics section (control.axis_gains, faded to ones below
control.axis_gains_fade px) against the plain composite law (all ones), from starts that turn the robot both
ways, on the loop of tests/test_marco_redundancy.py: the simulator's accelerating base and instant head, 10 ms
physics steps, a frame every 60 ms, the driver's rate reports at 20 Hz and the node's ramp from them, with
--noise px of Gaussian noise per centre coordinate. Per start and law:

* 1 px: the time from which every point stays within 1 px of s* (noise included, so single frames decide it),
* 5 px: the same within 5 px (the bulk of the convergence, which noise hardly moves),
* swing: how far the sideways (mean u) error grows past its value at the start, px (0: no swing),
* cycle: the largest point error over the last 3 s (the limit cycle, if any),
* heading: the base's angle off the bearing to the target at the end, deg.

Baseline, same run: the plain law; the ratio of the times is printed per start. ``--graph`` also runs the
pybullet graph (config/launch/marco_sim.launch.yaml, 16 s of simulated time, about a minute of wall time
each) from the two starts of the graph test, once per law; the plain law's gains are put into the
marco_kinematics node's parameters as the launch file is read (it has no argument for them).

    python bench/bench_marco_redundancy.py [--noise 0.05] [--seconds 20] [--random 4] [--graph]
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
for path in [ROOT / "tests", *(p.parent for p in sorted((ROOT / "src").glob("*/package.xml")))]:
    sys.path.insert(0, str(path))

from test_marco_redundancy import (AXIS_GAINS, FADE, GRAPH_STARTS, NS, PLAIN, STARTS, composite_loop,  # noqa: E402
                                   heading_off_target_deg)
from vs_control.interaction import project_points  # noqa: E402
from test_marco_kinematics import CAMERA, KIN, S_STAR, TARGET  # noqa: E402


def settled(times: np.ndarray, errors: np.ndarray, bound: float) -> float | None:
    """The first time from which every error stays below ``bound``; None if the last one does not."""
    above = np.flatnonzero(errors >= bound)
    if not above.size:
        return float(times[0])
    return float(times[above[-1] + 1]) if above[-1] + 1 < len(times) else None


def sideways_px(q) -> float:
    """The mean u error of the target's points seen from configuration q, px."""
    return float((project_points(KIN.camera_pose(*q), TARGET, CAMERA)[0] - S_STAR)[:, 0].mean())


def kinematic_run(start, gains, seconds: float, noise: float) -> dict:
    trace = []
    within, q, _, cycle = composite_loop(start, gains, seconds=seconds, noise=noise, seed=1, trace=trace)
    t = np.array([r[0] for r in trace])
    err = np.array([r[1] for r in trace])
    u = np.array([sideways_px(r[2]) for r in trace])
    return {"1px": within, "5px": settled(t, err, 5.0), "swing": np.abs(u).max() - abs(u[0]),
            "cycle": cycle, "heading": heading_off_target_deg(q)}


def graph_run(start: dict, gains, seconds: float = 16.0) -> dict:
    """One run of the pybullet graph with these axis gains (the file's fade), read back from its recording."""
    import os

    import vs_tools.demo as demo
    from graph_helpers import private_env
    from vs_tools.bag_analysis import load_servo_log, read_topic, servo_log_topics
    from vs_tools.launch_file import load_launch_file

    def with_gains(path, arguments=None):
        specs = load_launch_file(path, arguments)
        for spec in specs:
            if spec.name == "marco_kinematics":
                spec.params["control.axis_gains"] = [float(g) for g in gains]
        return specs

    os.environ.update(private_env())
    demo.load_launch_file = with_gains
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "bag"
        args = {"real_time_factor": "0.0", **{k: str(v) for k, v in start.items()}}
        with demo.graph_run("marco_sim", bag, Path(tmp) / "launch.log", args, max_duration=seconds * 15,
                            topics=servo_log_topics(NS)) as (launcher, node):
            demo.wait_sim_time(node, seconds, timeout=seconds * 15)
            launcher.request_stop()
        log = load_servo_log(bag, NS)
        o = read_topic(bag, f"{NS}/sim/odom")[-1][1].pose.pose
    err = np.abs(log.error).reshape(len(log.t), -1).max(axis=1)
    u = (log.features[:, :, 0] - log.desired[:, 0]).mean(axis=1)
    q = (o.position.x, o.position.y, 2 * np.arctan2(o.orientation.z, o.orientation.w))
    return {"1px": settled(log.t, err, 1.0), "5px": settled(log.t, err, 5.0),
            "swing": np.abs(u).max() - abs(u[0]), "cycle": err[log.t > log.t[-1] - 3.0].max(),
            "heading": heading_off_target_deg(q)}


def row(name: str, law: str, r: dict, base: dict | None) -> str:
    f = lambda v: " never" if v is None else f"{v:6.2f}"  # noqa: E731
    ratio = ""
    if base is not None and None not in (r["5px"], base["5px"], r["1px"], base["1px"]):
        ratio = f"  x{r['5px'] / base['5px']:.2f} (5 px)  x{r['1px'] / base['1px']:.2f} (1 px)"
    return (f"{name:22s} {law:6s} {f(r['1px'])} {f(r['5px'])} {r['swing']:6.2f} {r['cycle']:6.2f} "
            f"{r['heading']:8.1f}{ratio}")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--noise", type=float, default=0.05, help="px, standard deviation per centre coordinate")
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated s per kinematic run")
    parser.add_argument("--random", type=int, default=4, help="random starts besides the named ones")
    parser.add_argument("--graph", action="store_true", help="also run the pybullet graph (slow)")
    args = parser.parse_args(argv)
    starts = dict(STARTS)
    rng = np.random.default_rng(3)  # the random starts of tests/test_marco_redundancy.py
    for i in range(args.random):
        x, y, theta = rng.uniform(-0.6, -0.3), rng.uniform(-0.3, 0.3), rng.uniform(-0.6, 0.6)
        starts[f"random {i}"] = (x, y, theta, -0.8 * theta, 0.0)
    print(f"faded gains {AXIS_GAINS} below {FADE:g} px against the plain law; noise {args.noise} px")
    header = f"{'start':22s} {'law':6s} {'1 px':>6s} {'5 px':>6s} {'swing':>6s} {'cycle':>6s} {'heading':>8s}"
    print("kinematic loop with the graph's timing (s, s, px, px, deg)\n" + header)
    for name, start in starts.items():
        plain = kinematic_run(start, PLAIN, args.seconds, args.noise)
        faded = kinematic_run(start, AXIS_GAINS, args.seconds, args.noise)
        print(row(name, "plain", plain, None))
        print(row(name, "faded", faded, plain))
    if args.graph:
        print("pybullet graph, 16 s (s, s, px, px, deg)\n" + header)
        for name, start in GRAPH_STARTS.items():
            plain = graph_run(start, PLAIN)
            faded = graph_run(start, AXIS_GAINS)
            print(row(name, "plain", plain, None))
            print(row(name, "faded", faded, plain))


if __name__ == "__main__":
    main()
