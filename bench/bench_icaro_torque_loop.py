"""The I.Ca.Ro. torque loop's rate in the two designs of config/launch/icaro_sim.launch.yaml, and the graph's
real-time factor in lockstep.

* ``sim`` (the graph's default, the baseline): the TorqueLoop runs inside the simulator's process, every
  1 ms physics step, as gz_ros2_control runs its controllers inside Gazebo;
* ``driver``: the same TorqueLoop in its own node (icaro_controller, a timer at control.rate on /clock),
  effort_cmd to icaro_driver, sim/joint_effort to the simulator, which applies the last one it has.

Each run is a fresh graph (vs_tools.demo.graph_run, in a private domain, no recorder, real_time_factor 0:
as fast as lockstep allows; ``--real-time-factor 0.5`` paces it) run for ``--seconds`` of simulated time with the PBVS law from the scenario's
start. Figures from the simulator's /diagnostics at the end: force commands it applied per simulated
second (sim: one per step; driver: the distinct sim/joint_effort messages) and per wall second, the
real-time factor since simulated time first ran (target: 0.5 or better with the loop in the simulator),
and the platform's distance from the grasp. The designs alternate (ABBA over ``--rounds``); the ratios
are driver over sim, run against run in the same round.

    python bench/bench_icaro_torque_loop.py [--seconds 3] [--rounds 2] [--controller pbvs] [--real-time-factor 0]
"""
from __future__ import annotations

import argparse
import os
import random
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
for package in ("vs_runtime", "vs_common", "vs_perception", "vs_control", "vs_drivers", "vs_sim", "vs_tools"):
    sys.path.insert(0, str(ROOT / "src" / package))

HOSTS = ("sim", "driver")
TARGET_RTF = 0.5


def run(host: str, controller: str, seconds: float, rtf: str, workdir: Path) -> dict[str, float]:
    os.environ.update(ROS_DOMAIN_ID=str(random.SystemRandom().randint(100, 230)),
                      ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    from vs_runtime.ros import spin_once
    from vs_tools.demo import graph_run, wait_sim_time

    with graph_run("icaro_sim", None, workdir / f"{host}.log", {"host": host, "controller": controller, "real_time_factor": rtf},
                   max_duration=10 * seconds + 120) as (launcher, node):
        wait_sim_time(node, seconds, timeout=10 * seconds + 90, until=lambda: launcher.failed)
        # the simulator reports each wall second: one taken at the end's simulated time or later
        end = time.monotonic() + 5
        while float(node.sim_status.get("sim_time", 0)) < seconds and time.monotonic() < end:
            spin_once(node, timeout_sec=0.05)
        status = dict(node.sim_status)
        launcher.request_stop()
    if launcher.failed or not status:
        print(launcher.log_text[-4000:], file=sys.stderr)
        raise RuntimeError(f"the I.Ca.Ro. graph (host {host}) failed; its log is above")
    sim_s, rtf = float(status["sim_time"]), float(status["real_time_factor_run"])
    commands = int(status["torque_commands"])
    error = [float(v) for v in status["grasp_error_mm"].split()]
    return {"rate_sim": commands / sim_s, "rate_wall": commands / (sim_s / rtf), "rtf": rtf,
            "error_mm": sum(v * v for v in error) ** 0.5, "sim_s": sim_s}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="simulated s per run")
    parser.add_argument("--rounds", type=int, default=2, help="rounds, alternating the hosts (ABBA)")
    parser.add_argument("--controller", default="pbvs", choices=("pbvs", "ibvs"))
    parser.add_argument("--real-time-factor", default="0.0",
                        help="asked of the simulator; 0 (the default): as fast as lockstep allows, else paced")
    args = parser.parse_args()
    results: dict[str, list[dict[str, float]]] = {h: [] for h in HOSTS}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            for host in (HOSTS if r % 2 == 0 else HOSTS[::-1]):
                res = run(host, args.controller, args.seconds, args.real_time_factor, Path(tmp))
                results[host].append(res)
                print(f"round {r + 1} {host:6s}: torque loop {res['rate_sim']:7.1f} /sim s, {res['rate_wall']:7.1f} "
                      f"/wall s; real-time factor {res['rtf']:.3f}; {res['error_mm']:.2f} mm from the grasp at "
                      f"{res['sim_s']:.2f} s", flush=True)
    print(f"\n{args.controller}, {args.seconds:g} s simulated per run, real_time_factor {args.real_time_factor}, "
          f"{args.rounds} round(s); medians:")
    med = {h: {k: statistics.median(r[k] for r in results[h]) for k in results[h][0]} for h in HOSTS}
    for host in HOSTS:
        m = med[host]
        print(f"  host {host:6s}: {m['rate_sim']:7.1f} commands per simulated s, {m['rate_wall']:7.1f} per wall s, "
              f"real-time factor {m['rtf']:.3f}, {m['error_mm']:.2f} mm from the grasp")
    ratios = [(d["rate_sim"] / s["rate_sim"], d["rate_wall"] / s["rate_wall"], d["rtf"] / s["rtf"])
              for s, d in zip(results["sim"], results["driver"])]
    print("  driver / sim, per round: " + "; ".join(f"rate {a:.3f} (sim time), {b:.3f} (wall), rtf {c:.3f}"
                                                    for a, b, c in ratios))
    ok = med["sim"]["rtf"] >= min(TARGET_RTF, float(args.real_time_factor) or TARGET_RTF) * 0.95
    print(f"  lockstep at {med['sim']['rtf']:.2f}x real time with the loop in the simulator: "
          f"{'meets' if ok else 'misses'} the {TARGET_RTF}x target")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
