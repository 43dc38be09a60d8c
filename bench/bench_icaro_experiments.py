"""I.Ca.Ro. (seed 002): the seed's findings as experiments, on the lumped loop, with pybullet checks.

vs_sim.icaro_loop (the lumped dynamics at 1 kHz, the camera at 30 fps with 33 ms latency and 0.15 px
noise, P4P, a 7-tap FIR, both PD laws; config/icaro*.yaml) runs the sweeps. One point of each
experiment runs again on the pybullet plant (vs_sim.icaro_scene: the platform as three prismatic joints
under carriage forces, the torque loop of vs_control.icaro_torque_loop stepping in process, the same
camera model's projections with the same noise and latency; no rendering, no graph): the "check" lines
say whether the lumped model and the pybullet plant agree.

1. R_e^c wrong (section 5). The grasp is given on the platform (where the gripper holds the target) and
   PBVS's t_d is that offset turned into F_c through the calibrated R_e^c (IcaroScenario.t_d_through);
   IBVS's s_d is read by the camera at the goal. R_e^c = R_err(theta about x_c, y_c or z_c) R_true.
   Final grasp error, its prediction (vs_sim.icaro_loop.equilibrium: where the law's forces balance,
   (I - R_true^T R_e^c) ^e t for PBVS) and the angle between their directions; frames lost.
2. The sag without gravity compensation. At the configured 400 N/m the weight (18 kg along each
   direction, 177 N) would sag 0.44 m, far out of view; so stiffer gains (K_D = 0.3 s x K_P, the same
   first-order time constant). Measured against weight / stiffness (-R_true^T K_c^-1 R_e^c J^T g, with
   K_c = K_P for PBVS and M K_P L for IBVS at the goal) and against the law's exact equilibrium (for
   IBVS the image-plane stiffness grows as the camera comes closer); then with compensation.
3. Vision latency and the FIR. The approach from the scenario's start (0.11 m, saturating): overshoot
   along the approach past the grasp, settling time to 1 mm, frames lost; the torque noise left at rest
   (started at the grasp: std over the second second, RMS over the carriages). Stability: a noise-free
   3 mm step off the grasp per axis, the growth of the error's envelope (largest error in the last 2 s
   over the 2 s before; above 1 grows), against the delay margin of the linearised loop
   (K_P e^-sT / (m s^2 + (K_D + f) s), T = latency + the FIR's group delay + half a frame).
   The FIR: taps and cutoff, and off (1 tap), at the configured latency.

Default run: about 40 s of CPU (five minutes of wall time at a load of 22 on 2 cores); --full sweeps
finer and takes about three times as long.

    python bench/bench_icaro_experiments.py [--out out/icaro_experiments] [--no-pybullet]
        [--axes y x z] [--angles 0 1 2 3 4 5] [--latencies 0 0.033 0.066 0.1] [--step-latencies ...]
        [--fir 1:6 7:6 ...] [--full]
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import matplotlib
import numpy as np
from scipy.spatial.transform import Rotation

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
for package in ("vs_runtime", "vs_common", "vs_perception", "vs_control", "vs_drivers", "vs_sim", "vs_tools"):
    sys.path.insert(0, str(ROOT / "src" / package))

from vs_control.icaro_torque_loop import TorqueLoop, make_law  # noqa: E402
from vs_perception.pose import square_centre, target_pose  # noqa: E402
from vs_sim.icaro_cell import IcaroCell  # noqa: E402
from vs_sim.icaro_loop import (IcaroRun, IcaroScenario, camera_frame, equilibrium, grasp_errors,  # noqa: E402
                               settling_time, simulate)
from vs_sim.world import SimWorld  # noqa: E402

LAWS = ("pbvs", "ibvs")
BASE = np.array([0.0, 0.0, 1.3])  # O_q above the table, as the simulator's default
STEP = np.array([0.003, -0.003, 0.003])  # m off the grasp, F_e: the small-signal stability probe


# ---------------------------------------------------------------- runs


def simulate_pybullet(scenario: IcaroScenario, law: str, duration: float, seed: int | None = 0,
                      **overrides) -> IcaroRun:
    """``simulate``'s run on the pybullet plant: the TorqueLoop in process at 1 kHz, the camera's true
    projections with the same noise, rate and latency (the loop's vision delay), P4P's t_B for PBVS."""
    p = {**scenario.params, **overrides}
    latency, rate = float(p["camera.latency"]), float(p["camera.rate"])
    # the graph's staleness rule is 3 frames; here the latency is the experiment, not a fault
    p = {**p, "vision.delay": latency, "vision.max_age": max(float(p["vision.max_age"]), latency + 2.0 / rate)}
    if law == "ibvs":  # s_d taught at the goal, in the camera model's order (simulate's)
        s_d, z_d = scenario.desired_features()
        p["control.ibvs.s_d"] = scenario.camera.project(np.column_stack([s_d, np.ones(4)])).ravel().tolist()
        p["control.ibvs.z_d"] = z_d.tolist()
    loop = TorqueLoop.from_params(p, law)
    rng = np.random.default_rng(seed) if seed is not None else None
    world = SimWorld(1.0 / float(p["control.rate"]), "tiny")
    run = IcaroRun()
    try:
        cell = IcaroCell(world, scenario, BASE, loop)
        next_frame = 0.0
        for k in range(int(round(duration / world.time_step))):
            t = k * world.time_step
            q, _ = cell.body.joint_state()
            if t >= next_frame - 1e-12:
                next_frame += 1.0 / rate
                pixels = camera_frame(scenario, q, rng, float(p["camera.noise_px"]))
                run.frames_lost += pixels is None
                if pixels is not None and law == "pbvs":
                    pixels = square_centre(target_pose(pixels, scenario.camera, scenario.object_points),
                                           scenario.side)
                loop.vision(t, pixels)
            cell.step(t)
            world.step()
            run.t.append(t)
            run.q.append(cell.body.joint_state()[0])
            run.tau.append(cell.last.torque.copy())
    finally:
        world.close()
    return run


@dataclass
class Outcome:
    run: IcaroRun
    errors: np.ndarray  # (N,3) platform minus grasp, F_e, m

    @property
    def final(self) -> np.ndarray:
        return self.errors[-1]

    def overshoot(self, start: np.ndarray) -> float:
        """How far (m) the platform went past the grasp along the approach direction."""
        u = start / np.linalg.norm(start)
        return float(max(0.0, -(self.errors @ u).min()))

    def settling(self) -> float | None:
        return settling_time(self.run, self.errors)

    def tail_error(self, window: float = 2.0) -> float:
        n = int(round(window / (self.run.t[1] - self.run.t[0])))
        return float(np.linalg.norm(self.errors[-n:], axis=1).max())

    def growth(self) -> float:
        """Largest error over the last 2 s over the largest in the 2 s before: above 1, oscillation grows."""
        err = np.linalg.norm(self.errors, axis=1)
        n = int(round(2.0 / (self.run.t[1] - self.run.t[0])))
        return float(err[-n:].max() / err[-2 * n:-n].max())


def run(scenario: IcaroScenario, law: str, duration: float, pybullet: bool = False, seed: int | None = 0,
        **overrides) -> Outcome:
    r = (simulate_pybullet if pybullet else simulate)(scenario, law, duration, seed, **overrides)
    return Outcome(r, grasp_errors(scenario, r))


def rest_noise(scenario: IcaroScenario, law: str, **overrides) -> float:
    """The camera noise left on the forces at rest: started at the grasp, the std over the second 1 s
    (N, RMS over the carriages), so no transient of the approach is in it."""
    at_rest = replace(scenario, q0=scenario.goal_q())
    r = simulate(at_rest, law, 2.0, **overrides)
    return float(np.sqrt(np.mean(np.array(r.tau[len(r.tau) // 2:]).var(axis=0))))


def gains(law: str, kp: float, kd: float) -> dict:
    k = (lambda v: [v] * 3) if law == "pbvs" else float
    return {f"control.{law}.kp": k(kp), f"control.{law}.kd": k(kd)}


def wrong_mounting(scenario: IcaroScenario, axis: str, degrees: float) -> dict:
    """The controller's R_e^c off the true one by ``degrees`` about the camera's ``axis``, and PBVS's t_d
    taken from the platform's grasp through it."""
    R = Rotation.from_euler(axis, degrees, degrees=True).as_matrix() @ scenario.R_e_c_true
    return {"camera.R_e_c": R.ravel().tolist(), "control.t_d": scenario.t_d_through(R).tolist()}


def linear_sag(scenario: IcaroScenario, law: str, p: dict) -> np.ndarray:
    """Weight over stiffness (F_e, m): -R_true^T K_c^-1 R_e^c J^T g with the law's stiffness K_c in F_c at
    the goal (K_P; IBVS: M K_P L)."""
    robot = scenario.robot
    s_d, z_d = scenario.desired_features() if law == "ibvs" else (None, None)
    ctrl = make_law(p, robot, law, s_d, z_d)
    K = np.diag(ctrl.kp) if law == "pbvs" else ctrl.M @ (ctrl.kp[:, None] * ctrl.L)
    return -scenario.R_e_c_true.T @ np.linalg.solve(K, ctrl.R_e_c @ robot.J.T @ robot.gravity())


def latency_limit(scenario: IcaroScenario, p: dict, law: str) -> float:
    """The latency (s) at which the linearised loop along z_e loses its phase margin: PM / w_c minus the
    FIR's group delay and half a frame (the sample and hold)."""
    robot = scenario.robot
    m = (robot.J.T @ robot.mass_matrix @ robot.J)[2, 2]
    c = float(np.atleast_1d(p[f"control.{law}.kd"])[0]) + (robot.J.T @ np.diag(robot.friction) @ robot.J)[2, 2]
    kp = float(np.atleast_1d(p[f"control.{law}.kp"])[0])
    # |kp / (jw (m jw + c))| = 1: w^2 (m^2 w^2 + c^2) = kp^2, a quadratic in w^2
    w = np.sqrt((-c ** 2 + np.sqrt(c ** 4 + 4 * m ** 2 * kp ** 2)) / (2 * m ** 2))
    margin = np.pi / 2 - np.arctan(m * w / c)
    rate = float(p["camera.rate"])
    return float(margin / w - (int(p["control.fir.taps"]) - 1) / 2 / rate - 0.5 / rate)


# ---------------------------------------------------------------- formatting


def mm(x: float | None, digits: int = 2) -> str:
    return "-" if x is None else f"{x * 1000:.{digits}f}"


def sec(x: float | None) -> str:
    return "not settled" if x is None else f"{x:.2f}"


def angle_between(a: np.ndarray, b: np.ndarray) -> float | None:
    if np.linalg.norm(a) < 1e-4 or np.linalg.norm(b) < 1e-4:  # under 0.1 mm a direction means nothing
        return None
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def save(fig: plt.Figure, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def approach(sc: IcaroScenario) -> np.ndarray:
    """The start's offset from the grasp (F_e, m)."""
    return sc.robot.position(sc.q0) - sc.robot.position(sc.goal_q())


def table(header: list[str], rows: list[list[str]]) -> None:
    print("| " + " | ".join(header) + " |")
    print("|" + " --- |" * len(header))
    for row in rows:
        print("| " + " | ".join(row) + " |")
    print()


# ---------------------------------------------------------------- experiments


def experiment_mounting(sc: IcaroScenario, args: argparse.Namespace) -> None:
    print("## 1. R_e^c wrong by theta about a camera axis: final grasp error (mm), PBVS against IBVS\n")
    rows, curves, paths = [], {}, {}
    for axis in args.axes:
        for deg in args.angles:
            o = wrong_mounting(sc, axis, deg)
            cells = [f"{axis}_c", f"{deg:g}"]
            for law in LAWS:
                out = run(sc, law, args.duration, **o)
                pred = equilibrium(sc, law, **o)
                off = angle_between(out.final, pred)
                cells += [mm(np.linalg.norm(out.final)), mm(np.linalg.norm(pred)),
                          "-" if off is None else f"{off:.1f}", str(out.run.frames_lost)]
                if law == "pbvs":
                    unit = out.final / max(np.linalg.norm(out.final), 1e-9)
                    cells.insert(2, "(" + ", ".join(f"{v:+.2f}" for v in unit) + ")")
                curves.setdefault((axis, law), []).append((deg, np.linalg.norm(out.final), np.linalg.norm(pred),
                                                           out.run.frames_lost))
                if axis == args.axes[0] and deg in (0, args.check_angle):
                    paths[(law, deg)] = out.errors
            rows.append(cells)
    table(["axis", "theta deg", "PBVS error direction (F_e)", "PBVS mm", "predicted", "dir. off (deg)", "lost",
           "IBVS mm", "predicted", "dir. off (deg)", "lost"], rows)
    if args.pybullet:
        axis, deg = args.axes[0], args.check_angle
        o = wrong_mounting(sc, axis, deg)
        cells = []
        for law in LAWS:
            lumped, bullet = run(sc, law, args.duration, **o), run(sc, law, args.duration, True, **o)
            apart = np.linalg.norm(lumped.final - bullet.final)
            cells.append(f"{law}: lumped {mm(np.linalg.norm(lumped.final))} mm, pybullet "
                         f"{mm(np.linalg.norm(bullet.final))} mm (apart {mm(apart)})")
        print(f"check, {deg:g} deg about {axis}_c: " + "; ".join(cells) + "\n")
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.5))
    for (axis, law), c in curves.items():
        c = np.array(c)
        style = "-o" if law == "pbvs" else "--s"
        a.plot(c[:, 0], c[:, 1] * 1000, style, label=f"{law}, about {axis}_c")
        lost = c[:, 3] > 0
        a.plot(c[lost, 0], c[lost, 1] * 1000, "kx", ms=10)
        if law == "pbvs":
            a.plot(c[:, 0], c[:, 2] * 1000, ":", color="grey")
    a.set(xlabel="R_e^c error (deg)", ylabel="final grasp error (mm)",
          title="final error (dotted: PBVS predicted; x: target lost)")
    a.legend(fontsize=8)
    for (law, deg), e in paths.items():
        b.plot(e[:, 0] * 1000, e[:, 1] * 1000, label=f"{law}, {deg:g} deg about {args.axes[0]}_c")
    b.plot(0, 0, "k+", ms=14)
    b.set(xlabel="x_e - grasp (mm)", ylabel="y_e - grasp (mm)", title="platform path seen from above", aspect="equal")
    b.legend(fontsize=8)
    save(fig, args.out / "mounting.png")


def experiment_sag(sc: IcaroScenario, args: argparse.Namespace) -> None:
    print("## 2. Sag at rest without gravity compensation (mm, F_e; +z_e is down), and with it\n")
    configured = [(float(np.atleast_1d(sc.params["control.pbvs.kp"])[0]),
                   float(np.atleast_1d(sc.params["control.pbvs.kd"])[0]))]
    rows, figure = [], {}
    for kp, kd in configured + [(k, 0.3 * k) for k in args.kp]:
        for law in LAWS:
            o = {**gains(law, kp, kd), "control.gravity_compensation": False}
            lin = linear_sag(sc, law, {**sc.params, **o})
            off = run(sc, law, args.duration, **o)
            on = run(sc, law, args.duration, **{**o, "control.gravity_compensation": True})
            if off.run.frames_lost:
                exact, measured = "-", f"target lost ({off.run.frames_lost} frames)"
            else:
                exact = mm(np.linalg.norm(equilibrium(sc, law, **o)))
                measured = f"{mm(np.linalg.norm(off.final))} ({off.final[2] / np.linalg.norm(off.final):+.3f})"
                figure[(law, kp)] = (off, on, np.linalg.norm(lin))
            ratio = "-" if off.run.frames_lost else f"{np.linalg.norm(off.final) / np.linalg.norm(lin):.3f}"
            rows.append([law, f"{kp:g} / {kd:g}", measured, mm(np.linalg.norm(lin)), ratio, exact,
                         mm(np.linalg.norm(on.final), 3)])
    table(["law", "K_P (N/m) / K_D (N s/m)", "sag measured (z_e share)", "weight / stiffness", "measured / that",
           "law's equilibrium", "with compensation"], rows)
    if args.pybullet:
        kp = args.kp[len(args.kp) // 2]
        cells = []
        for law in LAWS:
            o = {**gains(law, kp, 0.3 * kp), "control.gravity_compensation": False}
            lumped, bullet = run(sc, law, args.duration, **o), run(sc, law, args.duration, True, **o)
            ratio = np.linalg.norm(bullet.final) / np.linalg.norm(lumped.final)
            cells.append(f"{law}: lumped {mm(np.linalg.norm(lumped.final))} mm, pybullet "
                         f"{mm(np.linalg.norm(bullet.final))} mm (ratio {ratio:.3f})")
        print(f"check, K_P {kp:g} without compensation: " + "; ".join(cells) + "\n")
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.5))
    for law, marker in (("pbvs", "o"), ("ibvs", "s")):
        points = np.array([(kp, np.linalg.norm(off.final)) for (lw, kp), (off, _, _) in figure.items() if lw == law])
        a.plot(points[:, 0], points[:, 1] * 1000, marker, label=f"{law}, measured")
    for (law, kp), (_, _, lin) in figure.items():
        a.plot(kp, lin * 1000, "k_", ms=16)
    kps = np.array(sorted({kp for _, kp in figure}))
    a.set(xscale="log", yscale="log", xlabel="K_P (N/m)", ylabel="sag (mm)",
          title="sag without compensation (bars: weight / K_P)")
    a.legend(fontsize=8)
    law0, kp0 = "pbvs", kps[len(kps) // 2]
    off, on, _ = figure[(law0, kp0)]
    b.plot(off.run.t, off.errors[:, 2] * 1000, label="without compensation")
    b.plot(on.run.t, on.errors[:, 2] * 1000, label="with compensation")
    b.set(xlabel="t (s)", ylabel="z_e - grasp (mm)", title=f"{law0}, K_P {kp0:g} N/m: approach and rest")
    b.legend(fontsize=8)
    save(fig, args.out / "sag.png")


def experiment_latency(sc: IcaroScenario, args: argparse.Namespace) -> None:
    start = approach(sc)
    print(f"## 3a. Vision latency: the approach from {np.linalg.norm(start) * 1000:.0f} mm\n")
    rows, responses = [], {}
    for latency in args.latencies:
        for law in LAWS:
            out = run(sc, law, args.duration, **{"camera.latency": latency})
            responses[(law, latency)] = out
            noise = rest_noise(sc, law, **{"camera.latency": latency})
            rows.append([law, f"{latency * 1000:.0f}", mm(out.overshoot(start), 1), sec(out.settling()),
                         f"{noise:.4f}", str(out.run.frames_lost)])
    table(["law", "latency (ms)", "overshoot (mm)", "settling to 1 mm (s)", "torque noise at rest (N)", "frames lost"],
          rows)
    near = replace(sc, q0=sc.robot.joints(sc.robot.position(sc.goal_q()) + STEP))
    print(f"## 3b. Stability: a {np.linalg.norm(STEP) * 1000:.1f} mm step off the grasp, noise-free; envelope "
          f"growth (above 1: unstable) against the linearised loop's latency limit\n")
    rows, growth = [], {}
    for law in LAWS:
        limit = latency_limit(sc, sc.params, law)
        for latency in args.step_latencies:
            out = run(near, law, 8.0, seed=None, **{"camera.latency": latency})
            growth.setdefault(law, []).append((latency, out.growth()))
            rows.append([law, f"{latency * 1000:.0f}", f"{out.growth():.2f}", mm(out.tail_error(), 2),
                         f"{limit * 1000:.0f}"])
    table(["law", "latency (ms)", "envelope growth", "largest error, last 2 s (mm)", "predicted limit (ms)"], rows)
    for law in LAWS:
        unstable = [lat for lat, g in growth[law] if g > 1.0]
        print(f"{law}: " + (f"unstable from {min(unstable) * 1000:.0f} ms of latency in this sweep"
                             if unstable else "stable over the whole sweep"))
    print()
    if args.pybullet:
        checks = []
        for latency, scenario, dur in ((args.check_latency, sc, args.duration), (max(args.step_latencies), near, 8.0)):
            seed = 0 if scenario is sc else None
            lumped = run(scenario, "ibvs", dur, seed=seed, **{"camera.latency": latency})
            bullet = run(scenario, "ibvs", dur, True, seed=seed, **{"camera.latency": latency})
            if scenario is sc:
                checks.append(f"ibvs approach at {latency * 1000:.0f} ms: overshoot {mm(lumped.overshoot(start), 1)}"
                              f" / {mm(bullet.overshoot(start), 1)} mm, settling {sec(lumped.settling())}"
                              f" / {sec(bullet.settling())} s")
            else:
                checks.append(f"ibvs step at {latency * 1000:.0f} ms: growth {lumped.growth():.2f}"
                              f" / {bullet.growth():.2f}")
        print("check (lumped / pybullet): " + "; ".join(checks) + "\n")
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.5))
    for (law, latency), out in responses.items():
        a.plot(out.run.t, np.linalg.norm(out.errors, axis=1) * 1000, "-" if law == "pbvs" else "--",
               label=f"{law}, {latency * 1000:.0f} ms")
    a.set(yscale="log", ylim=(1e-2, None), xlabel="t (s)", ylabel="|platform - grasp| (mm)", title="approach")
    a.legend(fontsize=7, ncol=2)
    for law, g in growth.items():
        g = np.array(g)
        b.plot(g[:, 0] * 1000, g[:, 1], "-o" if law == "pbvs" else "--s", label=law)
    b.axhline(1.0, color="grey", lw=0.8)
    b.axvline(latency_limit(sc, sc.params, "pbvs") * 1000, color="k", ls=":", label="predicted limit")
    b.set(xlabel="latency (ms)", ylabel="envelope growth over 2 s", title=f"{np.linalg.norm(STEP) * 1000:.1f} mm step")
    b.legend(fontsize=8)
    save(fig, args.out / "latency.png")


def experiment_fir(sc: IcaroScenario, args: argparse.Namespace) -> None:
    start = approach(sc)
    print(f"## 3c. The FIR filter (configured latency {sc.params['camera.latency'] * 1000:.0f} ms), the approach\n")
    rows, noise = [], {}
    for taps, cutoff in args.fir:
        o = {"control.fir.taps": taps, "control.fir.cutoff": cutoff}
        label = "off" if taps == 1 else f"{taps} taps, {cutoff:g} Hz"
        for law in LAWS:
            out = run(sc, law, args.duration, **o)
            n = rest_noise(sc, law, **o)
            noise.setdefault(law, []).append((label, out.overshoot(start), n))
            rows.append([law, label, mm(out.overshoot(start), 1), sec(out.settling()), f"{n:.4f}",
                         f"{latency_limit(sc, {**sc.params, **o}, law) * 1000:.0f}", str(out.run.frames_lost)])
    table(["law", "FIR", "overshoot (mm)", "settling to 1 mm (s)", "torque noise at rest (N)",
           "predicted latency limit (ms)", "frames lost"], rows)
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.5))
    for law, values in noise.items():
        labels = [v[0] for v in values]
        x = np.arange(len(values)) + (0.2 if law == "ibvs" else -0.2)
        a.bar(x, [v[1] * 1000 for v in values], 0.4, label=law)
        b.bar(x, [v[2] for v in values], 0.4, label=law)
    for ax, title in ((a, "overshoot (mm)"), (b, "torque noise at rest (N)")):
        ax.set_xticks(np.arange(len(labels)), labels, rotation=30, fontsize=8)
        ax.set_title(title)
        ax.legend(fontsize=8)
    save(fig, args.out / "fir.png")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "icaro_experiments")
    ap.add_argument("--duration", type=float, default=5.0, help="s of simulated time per run")
    ap.add_argument("--no-pybullet", dest="pybullet", action="store_false", help="skip the pybullet checks")
    ap.add_argument("--axes", nargs="+", default=["y", "x"], choices=["x", "y", "z"],
                    help="camera axes of the R_e^c error (z, the optical axis: no miss; in --full)")
    ap.add_argument("--angles", type=float, nargs="+", default=[0, 1, 2, 3, 4, 5], help="R_e^c errors, deg")
    ap.add_argument("--check-angle", type=float, default=2.0)
    ap.add_argument("--kp", type=float, nargs="+", default=[8000, 16000, 32000], help="stiff gains for the sag, N/m")
    ap.add_argument("--latencies", type=float, nargs="+", default=[0, 0.033, 0.066, 0.1], help="s")
    ap.add_argument("--check-latency", type=float, default=0.066)
    ap.add_argument("--step-latencies", type=float, nargs="+", default=[0.2, 0.3, 0.4, 0.45, 0.5], help="s")
    ap.add_argument("--fir", type=lambda s: (int(s.split(":")[0]), float(s.split(":")[1])), nargs="+",
                    default=[(1, 6.0), (3, 6.0), (7, 6.0), (11, 6.0), (15, 6.0), (7, 3.0), (7, 10.0)],
                    help="taps:cutoff_hz (taps 1: no filter)")
    ap.add_argument("--full", action="store_true", help="finer sweeps (several minutes)")
    args = ap.parse_args(argv)
    if args.full:
        args.axes = ["y", "x", "z"]
        args.angles = [0, 0.5, 1, 1.5, 2, 2.5, 3, 3.5, 4, 4.5, 5]
        args.latencies = [0, 0.017, 0.033, 0.05, 0.066, 0.083, 0.1, 0.133, 0.166, 0.2]
        args.step_latencies = [0.1, 0.2, 0.3, 0.35, 0.4, 0.42, 0.44, 0.46, 0.48, 0.5, 0.6]
    args.out.mkdir(parents=True, exist_ok=True)
    sc = IcaroScenario.load()
    t0 = time.perf_counter()
    experiment_mounting(sc, args)
    experiment_sag(sc, args)
    experiment_latency(sc, args)
    experiment_fir(sc, args)
    print(f"figures: {', '.join(str(args.out / n) for n in ('mounting.png', 'sag.png', 'latency.png', 'fir.png'))}"
          f" ({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
