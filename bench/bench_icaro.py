"""I.Ca.Ro. (seed 002): PBVS against IBVS through the torque-controlled dynamics, and what section 5 warns of.

vs_sim.icaro_loop: the lumped 3-CPU dynamics at 1 kHz, the camera at 30 fps with its latency and
0.15 px centroid noise, P4P and a 7-tap FIR (config/icaro*.yaml), from 0.36 m above the target to
the grasp 0.25 m above it. For each law:

* settling time: from when the platform stays within 1 mm of the grasp pose; baseline in the same
  run: the same law with no latency, no noise and no filter (the vision as fast as the dSPACE loop);
* against the camera latency (the CVS processing plus the serial link), the seed's "slow rate";
* against an error in the calibrated R_e^c, a turn about the optical axis (section 5: "the
  displacement of the end-effector will not be in the required direction").

    python bench/bench_icaro.py [--duration 6]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parent.parent
for package in ("vs_runtime", "vs_common", "vs_perception", "vs_control", "vs_drivers", "vs_sim", "vs_tools"):
    sys.path.insert(0, str(ROOT / "src" / package))

from vs_sim.icaro_loop import IcaroScenario, simulate  # noqa: E402


def settle(scenario: IcaroScenario, run, tol: float = 0.001) -> tuple[float | None, float]:
    """(time from which the platform stays within ``tol`` of the goal or None, final error m)."""
    goal = scenario.robot.position(scenario.goal_q())
    err = np.linalg.norm(np.array([scenario.robot.position(q) for q in run.q]) - goal, axis=1)
    outside = np.flatnonzero(err > tol)
    if outside.size and outside[-1] == len(err) - 1:
        return None, float(err[-1])
    return (run.t[outside[-1] + 1] if outside.size else 0.0), float(err[-1])


def cell(value: tuple[float | None, float], baseline: float | None, lost: int) -> str:
    t, final = value
    if t is None:
        return f"not settled ({final * 1000:.1f} mm{', lost ' + str(lost) + ' frames' if lost else ''})"
    return f"{t:.2f} s ({t / baseline:.2f}x)" if baseline else f"{t:.2f} s"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=6.0)
    args = ap.parse_args(argv)
    sc = IcaroScenario.load()
    ideal = {"camera.latency": 0.0, "camera.noise_px": 0.0, "camera.rate": 1000.0, "control.fir.taps": 1}
    base = {}
    print("| law | ideal vision (baseline) | configured (33 ms, noise, FIR) | latency 66 ms | latency 100 ms |")
    print("| --- | --- | --- | --- | --- |")
    for law in ("pbvs", "ibvs"):
        base[law] = settle(sc, simulate(sc, law, args.duration, seed=None, **ideal))[0]
        cells = []
        for latency in (0.033, 0.066, 0.1):
            run = simulate(sc, law, args.duration, seed=0, **{"camera.latency": latency})
            cells.append(cell(settle(sc, run), base[law], run.frames_lost))
        print(f"| {law} | {base[law]:.2f} s | " + " | ".join(cells) + " |")
    errors = (0, 10, 30, 60, 85, 100)
    print("\nsettling time against the error of the calibrated R_e^c (turn about the optical axis), "
          "as a ratio to the law's configured run without it\n")
    print("| law | " + " | ".join(f"{e} deg" for e in errors) + " |")
    print("| --- |" + " --- |" * len(errors))
    for law in ("pbvs", "ibvs"):
        cells, ref = [], None
        for e in errors:
            wrong = (Rotation.from_euler("z", e, degrees=True).as_matrix() @ sc.R_e_c).ravel().tolist()
            run = simulate(sc, law, args.duration, seed=0, **{"camera.R_e_c": wrong})
            value = settle(sc, run)
            ref = ref if ref is not None else value[0]
            cells.append(cell(value, ref, run.frames_lost))
        print(f"| {law} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
