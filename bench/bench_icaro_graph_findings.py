"""I.Ca.Ro. (seed 002): the seed's findings on the node graph, against what the lumped loop predicts.

Each point is one fresh run of config/launch/icaro_sim.launch.yaml (vs_tools.demo.graph_run: the pybullet
plant with the torque loop in the simulator, rendered camera, cvs, p4p_pose; lockstep, as fast as it
goes, a private domain) with the point's parameters in a file given as ``overrides:=FILE``, under
``/**/sim`` (where the loop runs; config/icaro_overrides_none.yaml says why there). The same parameters
go to the lumped loop (vs_sim.icaro_loop.simulate, bench_icaro_experiments.run: 33 ms latency, 0.15 px
noise, P4P, FIR) and to its static prediction (icaro_loop.equilibrium); graph and lumped are printed
side by side with their ratio. Positions are the simulator's truth: the carriages on sim/joint_states
(every camera frame, 30 Hz) against the grasp where the mounted camera sees the target centre at the
shipped control.t_d; the lumped run is read at the same instants. "final" is the mean error over the
last second.

1. R_e^c. The grasp is given on the platform, config's gripper.grasp_point_e (the part's top centre
   from the platform) less camera.position_e, and PBVS's t_d is that turned into F_c through the
   controller's R_e^c, as bench_icaro_experiments does through IcaroScenario.t_d_through (the two agree to
   the config's 0.1 mm rounding; printed). R_e^c: the shipped calibration (config/icaro_calibration.yaml,
   0.42 deg from the mounting's truth), and the truth turned by 1 and 2 deg about y_c. IBVS, s_d taught at
   the goal, with the 2 deg error.
2. The sag. Stiff gains (K_P 16000 N/m, K_D 0.3 s x K_P, as the experiments bench: at the configured 400
   N/m the 0.44 m sag leaves the view) without gravity compensation, then PBVS with it (the graph's load is
   the identified robot.gravity_load of the calibration file; the lumped loop's is the model's, 0.011 %
   apart).
3. Vision latency and the FIR: IBVS at 66 ms (the point where PBVS already overshoots out of view), and
   PBVS with the FIR off (1 tap) and on: overshoot past the grasp, settling to 1 mm, torque noise at rest
   (std of the applied forces over the last second, RMS over the carriages, both sampled at the frames).
   The rendered camera has no sensor noise unless asked, so the FIR pair runs with ``camera.noise_std``
   (``--noise-std`` grey levels); the graph's centroid noise (cvs's centroids at rest) is printed beside
   the lumped loop's camera.noise_px.

Measured beside them, on the shipped configuration (PBVS and IBVS from the scenario's start):
* settling time to 1 mm against the ideal-vision loop (the lumped loop with no latency and no noise), and
  against the lumped loop to 1 mm less the graph's rest offset (cvs's render bias: the graph's 1 mm band
  around the grasp is that much narrower around where it comes to rest);
* vision-to-torque latency. In simulated time the loop applies a sample ``camera.latency`` after its stamp
  (the vision unit's processing and serial link, modelled; lockstep stops simulated time while the graph
  works), at the first 1 ms step from then. In wall time, the graph's own part: from the image going out
  (sim/frame_time, its wall time_ref) to the answer reaching the loop's host (features for IBVS,
  target/point for PBVS, with the frame's stamp, timed as this process receives them beside the
  simulator); on hardware this part would add to the modelled one.

Each run is 5 s of simulated time (about 10 s of wall time on a quiet 2-core machine, plus start-up).

    python bench/bench_icaro_graph_findings.py [--groups settling mounting sag latency] [--seconds 5]
        [--angles 1 2] [--latency 0.066] [--noise-std 16]
"""
from __future__ import annotations

import argparse
import os
import random
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parent.parent
for package in ("vs_runtime", "vs_common", "vs_perception", "vs_control", "vs_drivers", "vs_sim", "vs_tools"):
    sys.path.insert(0, str(ROOT / "src" / package))
sys.path.insert(0, str(ROOT / "bench"))

from bench_icaro_experiments import (Outcome, approach, gains, linear_sag, mm, run as lumped_run, sec,  # noqa: E402
                                     table)
from vs_runtime.rosargs import load_params_file  # noqa: E402
from vs_sim.icaro_loop import (IcaroRun, IcaroScenario, equilibrium, grasp_errors, settling_time,  # noqa: E402
                               simulate)

NS = "/icaro"
CALIBRATION = load_params_file(ROOT / "config" / "icaro_calibration.yaml", f"{NS}/sim")
STIFF = 16000.0  # N/m: the experiments bench's middle sag point
FINAL_WINDOW = 1.0  # s at the end of a run over which "final" errors and the torque noise are taken
# m: below this a final error is the graph's residual (cvs's t_B is 0.43-0.48 mm short along the optical
# axis, the rendered square being 0.18 % larger than projected: tests/test_cvs_node.py), not a finding
RESIDUAL = 0.001


def platform_t_d(sc: IcaroScenario, R_e_c: np.ndarray) -> np.ndarray:
    """PBVS's t_d when the grasp is given on the platform by config: gripper.grasp_point_e (the part's top
    centre, F_e) less the lens centre, turned into F_c through ``R_e_c``."""
    p = sc.params
    return np.asarray(R_e_c) @ (np.asarray(p["gripper.grasp_point_e"], float) - np.asarray(p["camera.position_e"]))


def mounting(sc: IcaroScenario, R_e_c: np.ndarray) -> dict:
    return {"camera.R_e_c": np.asarray(R_e_c).ravel().tolist(), "control.t_d": platform_t_d(sc, R_e_c).tolist()}


def turned(sc: IcaroScenario, axis: str, degrees: float) -> np.ndarray:
    return Rotation.from_euler(axis, degrees, degrees=True).as_matrix() @ sc.R_e_c_true


# ---------------------------------------------------------------- the graph


@dataclass
class GraphRun:
    run: IcaroRun  # the simulator's joint states (t, q, applied forces), one a frame
    latency_wall: list[float] = field(default_factory=list)  # s, image out to its answer, per frame
    features: list[tuple[float, np.ndarray]] = field(default_factory=list)  # cvs's centroids (t, 8 px)


def graph_point(law: str, overrides: dict, seconds: float, workdir: Path) -> GraphRun:
    """One run of the graph with ``overrides`` (flat parameters) for the simulator, ``seconds`` of simulated time."""
    os.environ.update(ROS_DOMAIN_ID=str(random.SystemRandom().randint(100, 230)),
                      ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    from vs_runtime.interfaces import Bool, JointState, PointStamped, PolygonStamped, TimeReference
    from vs_runtime.ros import qos_profile_latched
    from vs_tools.demo import graph_run, wait_sim_time

    path = workdir / f"overrides_{time.monotonic_ns()}.yaml"
    path.write_text(yaml.safe_dump({"/**/sim": {"ros__parameters": overrides}}))
    out = GraphRun(IcaroRun())
    sent: dict[int, int] = {}  # frame stamp (ns) -> wall ns as its image went out
    answered: dict[int, int] = {}  # frame stamp (ns) -> wall ns as its answer came

    def ns(stamp) -> int:
        return stamp.sec * 1_000_000_000 + stamp.nanosec

    def on_joints(msg) -> None:
        out.run.t.append(ns(msg.header.stamp) * 1e-9)
        out.run.q.append(np.array(msg.position))
        out.run.tau.append(np.array(msg.effort))

    def on_answer(msg) -> None:
        answered.setdefault(ns(msg.header.stamp), time.time_ns())

    def on_features(msg) -> None:
        if law == "ibvs":
            on_answer(msg)
        if len(msg.polygon.points) == 4:
            out.features.append((ns(msg.header.stamp) * 1e-9, np.array([[p.x, p.y] for p in msg.polygon.points])))

    with graph_run("icaro_sim", None, workdir / "launch.log", {"controller": law, "overrides": str(path)},
                   max_duration=20 * seconds + 120) as (launcher, node):
        e_stop = node.create_publisher(Bool, f"{NS}/e_stop", qos_profile_latched)
        e_stop.publish(Bool(data=False))  # a supervisor's latched state: the loop need not wait for one
        node.create_subscription(JointState, f"{NS}/sim/joint_states", on_joints, 100)
        node.create_subscription(TimeReference, f"{NS}/sim/frame_time",
                                 lambda m: sent.setdefault(ns(m.header.stamp), ns(m.time_ref)), 100)
        node.create_subscription(PolygonStamped, f"{NS}/features", on_features, 100)
        if law == "pbvs":
            node.create_subscription(PointStamped, f"{NS}/target/point", on_answer, 100)
        wait_sim_time(node, seconds, timeout=20 * seconds + 90, until=lambda: launcher.failed)
        end = time.monotonic() + 10
        while (not out.run.t or out.run.t[-1] < seconds - 0.05) and time.monotonic() < end:
            wait_sim_time(node, node.sim_time + 0.05, timeout=10)
        launcher.request_stop()
    if launcher.failed or not out.run.t:
        print(launcher.log_text[-4000:], file=sys.stderr)
        raise RuntimeError(f"the I.Ca.Ro. graph ({law}, {overrides}) failed; its log is above")
    out.latency_wall = [(answered[s] - sent[s]) * 1e-9 for s in sorted(answered) if s in sent]
    return out


# ---------------------------------------------------------------- comparison


def at_frames(sc: IcaroScenario, lumped: IcaroRun, times: list[float]) -> Outcome:
    """The lumped run read at the graph's joint-state instants, so both are sampled alike."""
    t = np.asarray(lumped.t)
    idx = np.clip(np.searchsorted(t, np.asarray(times) - 1e-9), 0, len(t) - 1)
    run = IcaroRun(t=[lumped.t[i] for i in idx], q=[lumped.q[i] for i in idx], tau=[lumped.tau[i] for i in idx])
    return Outcome(run, grasp_errors(sc, run))


@dataclass
class Pair:
    graph: Outcome
    lumped: Outcome
    latency_wall: list[float]
    start_lag: float  # s the graph's first force came later than the lumped loop's (the e-stop's discovery)
    centroid_noise: float  # px: std of cvs's centroids at rest (last second), RMS over the 8 coordinates

    def graph_settling(self) -> float | None:
        """The graph's settling time counted, as the lumped loop's, from a first force at camera.latency:
        a latched e-stop sample can reach the simulator some frames after simulated time has started, and
        the loop holds until then."""
        s = self.graph.settling()
        return None if s is None else s - self.start_lag


def compare(sc: IcaroScenario, law: str, overrides: dict, seconds: float, workdir: Path) -> Pair:
    g = graph_point(law, overrides, seconds, workdir)
    lumped = lumped_run(sc, law, seconds, **overrides).run
    forced = [t for t, tau in zip(g.run.t, g.run.tau) if np.any(tau)]
    # a sample stamped 0 drives the step at camera.latency, which the first joint state after it shows
    latency = float(overrides.get("camera.latency", sc.params["camera.latency"]))
    nominal = min(t for t in g.run.t if t > latency + 1.0 / float(sc.params["control.rate"]) - 1e-9)
    end = g.features[-1][0] if g.features else 0.0
    rest = np.array([f for t, f in g.features if t >= end - FINAL_WINDOW])
    # at rest the platform stands within micrometres: the centroids' spread is the vision's noise
    noise = float(np.sqrt(rest.reshape(len(rest), -1).var(axis=0).mean())) if len(rest) > 1 else float("nan")
    return Pair(Outcome(g.run, grasp_errors(sc, g.run)), at_frames(sc, lumped, g.run.t), g.latency_wall,
                forced[0] - nominal if forced else float("nan"), noise)


def final(o: Outcome) -> np.ndarray:
    t = np.asarray(o.run.t)
    return o.errors[t >= t[-1] - FINAL_WINDOW].mean(axis=0)


def torque_noise(o: Outcome) -> float:
    t = np.asarray(o.run.t)
    tau = np.asarray(o.run.tau)[t >= t[-1] - FINAL_WINDOW]
    return float(np.sqrt(tau.var(axis=0).mean()))


def vec(e: np.ndarray) -> str:
    return "(" + ", ".join(f"{1000 * v:+.2f}" for v in e) + ")"


def ratio(a: float | None, b: float | None, floor: float = 0.0) -> str:
    """a / b, or "-" where b is none or at most ``floor`` (a ratio of two residuals means nothing)."""
    return "-" if a is None or b is None or b <= floor else f"{a / b:.3f}"


# ---------------------------------------------------------------- the findings


def settling(sc: IcaroScenario, args, workdir: Path) -> None:
    print("## Settling to 1 mm from the scenario's start, and vision-to-torque latency (shipped configuration)\n")
    rows, latency = [], []
    for law in ("pbvs", "ibvs"):
        pair = compare(sc, law, {}, args.seconds, workdir)
        ideal = at_frames(sc, simulate(sc, law, args.seconds, seed=None, **{"camera.latency": 0.0}), pair.graph.run.t)
        g, lu, i = pair.graph_settling(), pair.lumped.settling(), ideal.settling()
        # the graph rests cvs's render bias off the grasp: its 1 mm band is the lumped loop's 1 mm less that
        band = 0.001 - np.linalg.norm(final(pair.graph))
        lu_band = settling_time(pair.lumped.run, pair.lumped.errors, band)
        lat = np.asarray(pair.latency_wall) * 1000
        latency.append([law, f"{float(sc.params['camera.latency']) * 1000:.0f} + up to 1 (step)", str(lat.size),
                        f"{np.median(lat):.1f}", f"{np.percentile(lat, 95):.1f}", f"{lat.max():.1f}"])
        rows.append([law, sec(g), sec(lu), sec(lu_band), sec(i), ratio(g, i), ratio(lu, i),
                     ratio(g, lu_band), mm(np.linalg.norm(final(pair.graph)), 3),
                     mm(np.linalg.norm(final(pair.lumped)), 3), f"{pair.start_lag:.3f}", f"{pair.centroid_noise:.3f}"])
    table(["law", "graph (s)", "lumped (s)", "lumped to 1 mm less the graph's final (s)", "ideal vision (s)",
           "graph / ideal", "lumped / ideal", "graph / lumped to that", "graph final (mm)",
           "lumped final (mm)", "graph's start lag (s)", "graph's centroid noise (px)"], rows)
    print("vision-to-torque latency: simulated (ms, modelled: the loop applies a sample camera.latency after its "
          "stamp) and the graph's own, image out to its answer at the loop's host (wall ms)\n")
    table(["law", "simulated (ms)", "frames", "wall median", "wall 95 %", "wall max"], latency)


def mounting_finding(sc: IcaroScenario, args, workdir: Path) -> None:
    cal = np.asarray(CALIBRATION["camera.R_e_c"]).reshape(3, 3)
    gap = platform_t_d(sc, sc.R_e_c_true) - sc.t_d_through(sc.R_e_c_true)
    print("## 1. R_e^c: PBVS's t_d from the grasp on the platform through R_e^c; final error (mm, F_e)\n")
    print(f"gripper.grasp_point_e - camera.position_e through the true mounting is {vec(gap)} mm from "
          f"t_d_through's t_d (the config's rounding)\n")
    rows = []
    points = [("pbvs", "calibration (0.42 deg off)", cal)] + [
        ("pbvs", f"{d:g} deg about y_c", turned(sc, "y", d)) for d in args.angles] + [
        ("ibvs", f"{args.angles[-1]:g} deg about y_c", turned(sc, "y", args.angles[-1]))]
    for law, label, R in points:
        o = mounting(sc, R)
        pair = compare(sc, law, o, args.seconds, workdir)
        pred = equilibrium(sc, law, **o)
        g, lu = final(pair.graph), final(pair.lumped)
        rows.append([law, label, vec(g), mm(np.linalg.norm(g)), mm(np.linalg.norm(lu)), vec(pred),
                     mm(np.linalg.norm(pred)), ratio(np.linalg.norm(g), np.linalg.norm(lu), RESIDUAL),
                     mm(np.linalg.norm(g - lu)), mm(np.linalg.norm(g - pred))])
    table(["law", "R_e^c", "graph (F_e)", "graph", "lumped", "predicted (F_e)", "predicted", "graph / lumped",
           "|graph - lumped|", "|graph - predicted|"], rows)


def sag_finding(sc: IcaroScenario, args, workdir: Path) -> None:
    print(f"## 2. Sag at rest without gravity compensation, K_P {STIFF:g} N/m, K_D {0.3 * STIFF:g} N s/m (mm, F_e)\n")
    rows = []
    for law, comp in (("pbvs", False), ("ibvs", False), ("pbvs", True)):
        o = {**gains(law, STIFF, 0.3 * STIFF), "control.gravity_compensation": comp}
        pair = compare(sc, law, o, args.seconds, workdir)
        pred = equilibrium(sc, law, **o)
        lin = linear_sag(sc, law, {**sc.params, **o})
        g, lu = final(pair.graph), final(pair.lumped)
        rows.append([law, "identified load" if comp else "off", vec(g), mm(np.linalg.norm(g), 3),
                     mm(np.linalg.norm(lu), 3), mm(np.linalg.norm(pred), 3), mm(np.linalg.norm(lin), 3),
                     ratio(np.linalg.norm(g), np.linalg.norm(lu), RESIDUAL), mm(np.linalg.norm(g - lu), 3),
                     mm(np.linalg.norm(g - pred), 3)])
    table(["law", "gravity compensation", "graph (F_e)", "graph", "lumped", "law's equilibrium", "weight / stiffness",
           "graph / lumped", "|graph - lumped|", "|graph - equilibrium|"], rows)


def latency_finding(sc: IcaroScenario, args, workdir: Path) -> None:
    start = approach(sc)
    print(f"## 3. Vision latency and the FIR: the approach from {np.linalg.norm(start) * 1000:.0f} mm\n")
    rows = []
    # the staleness rule is 3 frames; here the latency is the experiment, not a fault (as the experiments bench)
    late = {"camera.latency": args.latency,
            "vision.max_age": max(float(sc.params["vision.max_age"]),
                                  args.latency + 2.0 / float(sc.params["camera.rate"]))}
    # the rendered camera has no sensor noise unless asked (camera.noise_std, grey levels; camera.noise_px is
    # the lumped loop's centroid noise): the FIR pair runs with some, to see what the filter does to it
    noisy = {"camera.noise_std": args.noise_std}
    for law, label, o in (("ibvs", f"latency {args.latency * 1000:.0f} ms", late),
                          ("pbvs", f"FIR off (1 tap), image noise {args.noise_std:g}",
                           {**noisy, "control.fir.taps": 1}),
                          ("pbvs", f"FIR 7 taps 6 Hz, image noise {args.noise_std:g}", noisy)):
        pair = compare(sc, law, o, args.seconds, workdir)
        g, lu = pair.graph, pair.lumped
        rows.append([law, label, mm(g.overshoot(start), 1), mm(lu.overshoot(start), 1),
                     ratio(g.overshoot(start), lu.overshoot(start)), sec(pair.graph_settling()), sec(lu.settling()),
                     ratio(pair.graph_settling(), lu.settling()), f"{torque_noise(g):.4f}", f"{torque_noise(lu):.4f}",
                     f"{pair.centroid_noise:.3f}"])
    table(["law", "run", "overshoot graph (mm)", "lumped", "ratio", "settling graph (s)", "lumped", "ratio",
           "torque noise at rest graph (N)", "lumped", "graph's centroid noise (px)"], rows)
    print(f"(the lumped loop's centroid noise: camera.noise_px {float(sc.params['camera.noise_px']):g} px)\n")


GROUPS = {"settling": settling, "mounting": mounting_finding, "sag": sag_finding, "latency": latency_finding}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--groups", nargs="+", default=list(GROUPS), choices=list(GROUPS))
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated s per run")
    ap.add_argument("--angles", type=float, nargs="+", default=[1.0, 2.0], help="R_e^c errors about y_c, deg")
    ap.add_argument("--latency", type=float, default=0.066, help="s, the IBVS latency point")
    ap.add_argument("--noise-std", type=float, default=16.0,
                    help="image noise of the FIR pair, grey levels (camera.noise_std): blur and threshold absorb "
                         "most of it (2, the other scenes', changed nothing measurable)")
    args = ap.parse_args(argv)
    sc = IcaroScenario.load(ROOT / "config")
    # the graph loads the calibration after config/icaro.yaml: the lumped loop, its prediction and the
    # grasp get the same R_e^c (the sag runs and the shipped ones use it)
    sc = IcaroScenario.from_params({**sc.params, "camera.R_e_c": CALIBRATION["camera.R_e_c"]})
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for group in args.groups:
            GROUPS[group](sc, args, Path(tmp))
    print(f"({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
