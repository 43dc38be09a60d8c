"""Real-time factor of each simulated cell asked for real time, on each runtime, with and without the recorder.

Each graph of config/launch runs at real_time_factor 1.0 (lockstep on, as the launch files have it) in
a private domain, launched in-process by vs_tools.demo.graph_run, for ``--seconds`` of simulated time;
the figure is the simulator's own on /diagnostics (``real_time_factor_run``: simulated s per wall s since
simulated time first ran) with its wall ms per frame spent rendering and publishing (``frame_ms``).
The recorder, when on, records every topic (images too), as `vs record -a` does. The baseline of
each row is the same graph without the recorder, run next to it in ABBA order (off, on, on, off), so
a load spike on this shared machine falls on both.

    MARCO        marco_sim (768x576 camera every 60 ms)
    NXC-100      nxc100_sim in its stereo_calibration phase (two 640x480 webcams every 100 ms; the tracking
                 phase needs calibration files, see `vs demo nxc100`)
    stereo IBVS  stereo_ibvs_sim (two 640x480 cameras at 30 Hz on the PA-10)

Both runtimes in one run, each in a process of its own (a process has one runtime).

    python bench/bench_sim_rtf.py [--seconds 8] [--runtime both|rclpy|dds]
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

ROOT = Path(__file__).resolve().parent.parent
for package in ("vs_runtime", "vs_common", "vs_perception", "vs_control", "vs_drivers", "vs_sim", "vs_tools"):
    sys.path.insert(0, str(ROOT / "src" / package))

CELLS = {"MARCO": ("marco_sim", {}), "NXC-100": ("nxc100_sim", {"phase": "stereo_calibration"}),
         "stereo IBVS": ("stereo_ibvs_sim", {})}


def run_cell(scenario: str, arguments: dict, recorder: bool, seconds: float, workdir: Path) -> dict[str, str]:
    """The simulator's last status after ``seconds`` of simulated time."""
    from vs_tools.demo import graph_run, wait_sim_time

    os.environ.update(ROS_DOMAIN_ID=str(random.SystemRandom().randint(100, 230)),
                      ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    run = workdir / f"{scenario}_{'rec' if recorder else 'norec'}_{time.monotonic_ns()}"
    run.mkdir(parents=True)
    with graph_run(scenario, run / "bag" if recorder else None, run / "launch.log",
                   {"real_time_factor": "1.0", **arguments}, max_duration=20 * seconds + 120) as (launcher, node):
        wait_sim_time(node, seconds, timeout=20 * seconds + 60)
        # the status of a second at or after ``seconds``: the first ones may come before time runs
        wait_sim_time(node, 1e9, timeout=30.0,
                      until=lambda: float(node.sim_status.get("sim_time", "0")) >= seconds)
        status = dict(node.sim_status)
    if launcher.failed:
        raise RuntimeError(f"{scenario} failed:\n{launcher.log_text[-3000:]}")
    return status


def one_runtime(seconds: float) -> None:
    workdir = Path(tempfile.mkdtemp(prefix="bench_sim_rtf_"))
    for cell, (scenario, arguments) in CELLS.items():
        figures: dict[bool, list[tuple[float, float]]] = {False: [], True: []}
        for recorder in (False, True, True, False):
            status = run_cell(scenario, arguments, recorder, seconds, workdir)
            figures[recorder].append((float(status["real_time_factor_run"]), float(status["frame_ms"] or "nan")))
        off = [r for r, _ in figures[False]]
        on = [r for r, _ in figures[True]]
        mean = lambda xs: sum(xs) / len(xs)  # noqa: E731
        print(f"RESULT cell={cell.replace(' ', '_')} rtf_off={mean(off):.3f} rtf_on={mean(on):.3f} "
              f"frame_ms_off={mean([f for _, f in figures[False]]):.1f} "
              f"frame_ms_on={mean([f for _, f in figures[True]]):.1f} "
              f"runs_off={','.join(f'{r:.2f}' for r in off)} runs_on={','.join(f'{r:.2f}' for r in on)}", flush=True)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=8.0, help="simulated s per run")
    parser.add_argument("--runtime", choices=("both", "rclpy", "dds"), default="both")
    args = parser.parse_args(argv)
    if not args.seconds > 0:
        parser.error("--seconds must be positive")
    if args.runtime != "both":
        if os.environ.get("VS_RUNTIME", "rclpy") != args.runtime:
            parser.error(f"--runtime {args.runtime} needs VS_RUNTIME={args.runtime} (the runtime is chosen at import)")
        one_runtime(args.seconds)
        return
    print(f"simulated cells asked for real time, {args.seconds:g} s of simulated time a run, recorder off/on "
          f"in ABBA order; real-time factor = the simulator's real_time_factor_run", flush=True)
    print(f"  {'cell':<12}{'runtime':<9}{'RTF':>7}{'+ recorder':>12}{'rec/no rec':>12}{'frame ms':>10}"
          f"{'+ rec':>8}   (runs: without | with)")
    for runtime in ("rclpy", "dds"):
        out = subprocess.run([sys.executable, __file__, "--seconds", str(args.seconds), "--runtime", runtime],
                             env=dict(os.environ, VS_RUNTIME=runtime), capture_output=True, text=True)
        if out.returncode != 0:
            print(out.stdout[-2000:], out.stderr[-4000:], file=sys.stderr)
            raise RuntimeError(f"the {runtime} run failed")
        for line in out.stdout.splitlines():
            if not line.startswith("RESULT "):
                continue
            r = dict(item.split("=", 1) for item in line.split()[1:])
            off, on = float(r["rtf_off"]), float(r["rtf_on"])
            print(f"  {r['cell'].replace('_', ' '):<12}{runtime:<9}{off:>7.2f}{on:>12.2f}{on / off:>12.2f}"
                  f"{float(r['frame_ms_off']):>10.1f}{float(r['frame_ms_on']):>8.1f}   "
                  f"({r['runs_off']} | {r['runs_on']})", flush=True)


if __name__ == "__main__":
    # `vs bench` runs this file with runpy, leaving its own command line in sys.argv: defaults then
    main([] if "vs_tools.cli" in sys.modules else sys.argv[1:])
