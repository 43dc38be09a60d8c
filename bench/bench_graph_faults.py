"""Time to a zero commanded velocity after SIGSTOP / SIGKILL of a graph's controller, detector or simulator.

For each graph (config/launch/marco_sim.launch.yaml, config/launch/stereo_ibvs_sim.launch.yaml with its PA-10, at their
own real-time factor 1.0 and lockstep time-out 5 s) and each victim, a fresh graph in a process of its
own, in a private domain, takes SIGSTOP of the victim while the robot moves (SIGCONT once the driver's
output is zero, and the loop must move the robot again), then SIGKILL of it. The figure is the time from
the signal until every channel the driver sends the simulated robot is all zeros (sim/cmd_vel and
sim/pan_tilt/cmd; sim/joint_velocity), in wall and simulated seconds (vs_tools.graph_faults, which
tests/test_graph_faults.py runs too). Printed: median and max over the repetitions, the bound the
parameters give, and the rate at which simulated time ran once the simulator ran free.

    python bench/bench_graph_faults.py [--graphs marco,stereo_ibvs] [--victims controller,detector,sim] [--reps 3]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
for package in ("vs_runtime", "vs_common", "vs_perception", "vs_control", "vs_drivers", "vs_sim", "vs_tools"):
    sys.path.insert(0, str(ROOT / "src" / package))

SLACK_S = 30.0  # a run that takes longer than its bound and this is reported as failed


def run_one(graph: str, victim: str, workdir: Path) -> list[dict]:
    """One graph: SIGSTOP (then SIGCONT) and SIGKILL of ``victim``; a dict of figures per fault."""
    import random

    os.environ.update(ROS_DOMAIN_ID=str(random.SystemRandom().randint(100, 230)),
                      ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    from vs_tools.demo import graph_run
    from vs_tools.graph_faults import GRAPHS, FaultRun

    out = []
    with graph_run(GRAPHS[graph].scenario, None, workdir / "launch.log", {}, max_duration=600.0) as (launcher, node):
        run = FaultRun(graph, launcher, node)
        for sig in ("SIGSTOP", "SIGKILL"):
            r = run.fault(victim, sig, SLACK_S)
            # simulated s per wall s once the simulator ran free (the simulator: its clock stopped)
            free = r.wall_s - run.bounds.lockstep_s
            out.append({"signal": sig, "wall": r.wall_s, "sim": r.sim_s, "bound": r.bound_wall_s,
                        "recovered": r.recovered_s, "rate": r.sim_s / free if victim != "sim" and free > 0 else 0.0,
                        "bound_text": run.bounds.describe(victim)})
        launcher.request_stop()
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--graphs", default="marco,stereo_ibvs")
    parser.add_argument("--victims", default="controller,detector,sim")
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--one", nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.one:
        with tempfile.TemporaryDirectory(prefix="bench_graph_faults_") as tmp:
            print(json.dumps(run_one(*args.one, Path(tmp))))
        return
    graphs, victims = args.graphs.split(","), args.victims.split(",")
    print(f"load average {os.getloadavg()[0]:.1f}; {args.reps} repetition(s), a fresh graph per graph x victim x repetition")
    results: dict[tuple[str, str, str], list[dict]] = {}
    for rep in range(args.reps):
        for graph in graphs:
            for victim in victims:
                proc = subprocess.run([sys.executable, __file__, "--one", graph, victim], capture_output=True,
                                      text=True, timeout=900)
                lines = [line for line in proc.stdout.splitlines() if line.startswith("[")]
                if proc.returncode != 0 or not lines:
                    print(f"  {graph} {victim} rep {rep + 1}: FAILED\n{(proc.stdout + proc.stderr)[-2000:]}", flush=True)
                    continue
                for r in json.loads(lines[-1]):
                    results.setdefault((graph, victim, r["signal"]), []).append(r)
                    print(f"  rep {rep + 1} {graph:12s} {victim:10s} {r['signal']}: {r['wall']:.3f} s wall, "
                          f"{r['sim']:.3f} s sim", flush=True)
    print(f"\n| graph | victim | signal | wall s, median / max | sim s, median / max | bound (wall s at 1x real time) |"
          f" free running, sim s per wall s | back after SIGCONT, s |\n| --- | --- | --- | --- | --- | --- | --- | --- |")
    for (graph, victim, sig), rs in results.items():
        wall, sim = [r["wall"] for r in rs], [r["sim"] for r in rs]
        back = [r["recovered"] for r in rs if r["recovered"] is not None]
        print(f"| {graph} | {victim} | {sig} | {statistics.median(wall):.2f} / {max(wall):.2f} | "
              f"{statistics.median(sim):.3f} / {max(sim):.3f} | {rs[0]['bound']:.2f}: {rs[0]['bound_text']} | "
              f"{statistics.median(r['rate'] for r in rs):.2f} | "
              f"{f'{statistics.median(back):.2f}' if back else '-'} |")
    print(f"load average at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
