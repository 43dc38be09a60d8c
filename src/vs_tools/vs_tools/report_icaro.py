"""The report of an I.Ca.Ro. pick and place (seed 002) from its recording, as the seed's figures show a run:
the image trajectories of the four circles, the Cartesian trajectory of the platform, the forces per
carriage and the errors against time, each with the task's phases marked, and a table of what was
measured, the part's place error in the simulator's truth among it.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vs_tools.bag_analysis import read_topic, stamp_ns
from vs_tools.report_page import pyplot, keep_figure, write_html

NS = "/icaro"
TOPICS = [f"{NS}/{t}" for t in ("features", "target/point", "sim/joint_states", "ground_truth/part", "task/phase",
                                 "move/goal", "sim/gripper", "ground_truth/features")] + ["/diagnostics"]
# the part must end this close to the place spot (m, in the simulator's truth): the servo's residual at the
# grasp (0.42-0.44 mm), the grasp point as configured (0.05 mm) and the set-down, with a margin
PLACE_TOLERANCE = 0.002


@dataclass
class IcaroLog:
    law: str
    feature_t: np.ndarray      # s, frames with the full pattern
    features: np.ndarray       # (N,4,2) px
    point_t: np.ndarray
    t_B: np.ndarray            # (M,3) m, P4P in the camera frame
    joint_t: np.ndarray
    position: np.ndarray       # (K,3) platform, fixed frame (F_e axes), m, from the carriages
    effort: np.ndarray         # (K,3) N per carriage, as applied
    part_t: np.ndarray
    part: np.ndarray           # (P,3) the part's top centre (truth), fixed frame, m
    phases: list[tuple[float, str]]  # (s, phase text), as the task published them
    sim_status: dict


def load_icaro_log(bag: Path) -> IcaroLog:
    from vs_sim.icaro_loop import IcaroScenario

    robot = IcaroScenario.load().robot
    features = [(stamp_ns(m) / 1e9, [(p.x, p.y) for p in m.polygon.points]) for _, m in read_topic(bag, f"{NS}/features")]
    features = [(t, f) for t, f in features if len(f) == 4]
    points = [(stamp_ns(m) / 1e9, (m.point.x, m.point.y, m.point.z)) for _, m in read_topic(bag, f"{NS}/target/point")]
    joints = [(stamp_ns(m) / 1e9, robot.position(np.array(m.position)), np.array(m.effort))
              for _, m in read_topic(bag, f"{NS}/sim/joint_states")]
    part = [(stamp_ns(m) / 1e9, (m.point.x, m.point.y, m.point.z)) for _, m in read_topic(bag, f"{NS}/ground_truth/part")]
    # std_msgs/String has no stamp: the recorder's receive time, on simulated time
    phases = [(t / 1e9, m.data) for t, m in read_topic(bag, f"{NS}/task/phase")]
    status: dict = {}
    for _, m in read_topic(bag, "/diagnostics"):
        for s in m.status:
            if s.name.endswith(": simulator"):
                status = {kv.key: kv.value for kv in s.values}
    if not features or not joints or not part:
        raise ValueError(f"{bag}: no I.Ca.Ro. frames, joint states or part truth: nothing to report")

    def arrays(rows, n):
        return tuple(np.array([r[i] for r in rows], float) for i in range(n))

    ft, fp = arrays(features, 2)
    pt, tb = arrays(points, 2) if points else (np.zeros(0), np.zeros((0, 3)))
    jt, jp, je = arrays(joints, 3)
    gt, gp = arrays(part, 2)
    return IcaroLog(status.get("law", "?"), ft, fp, pt, tb, jt, jp, je, gt, gp, phases, status)


def _mark_phases(ax, phases: list[tuple[float, str]], t0: float, labels: bool = False) -> None:
    """A line at each phase's start (held states merged into their phase), named on the top axis."""
    last = None
    for t, text in phases:
        name = text.split(" ")[0]
        if name == last:
            continue
        last = name
        ax.axvline(t - t0, color="0.5", lw=0.8, ls=":")
        if labels:
            ax.text(t - t0, 1.0, f" {name}", transform=ax.get_xaxis_transform(), rotation=90, va="top",
                    fontsize=7, color="0.3")


def phase_times(phases: list[tuple[float, str]]) -> dict[str, float]:
    """When each phase first began (s)."""
    out: dict[str, float] = {}
    for t, text in phases:
        out.setdefault(text.split(" ")[0], t)
    return out


def icaro_figures(log: IcaroLog, out: Path) -> list[tuple[str, str]]:
    from vs_sim.icaro_loop import IcaroScenario

    scenario = IcaroScenario.load()
    s_d = np.asarray(scenario.params["control.ibvs.s_d"], float).reshape(-1, 2)
    t_d = np.asarray(scenario.params["control.t_d"], float)
    plt = pyplot()
    t0 = log.joint_t[0]
    starts = phase_times(log.phases)
    t_close = starts.get("close", np.inf)
    figures = []

    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    approach = log.feature_t <= t_close
    for i in range(4):
        ax.plot(log.features[approach, i, 0], log.features[approach, i, 1], "-", lw=1.2, label=f"circle {i + 1}")
        ax.plot(*log.features[0, i], "o", color=ax.lines[-1].get_color(), ms=5)
        ax.plot(log.features[~approach, i, 0], log.features[~approach, i, 1], ".", ms=1.5,
                color=ax.lines[-2].get_color())
    ax.plot(s_d[:, 0], s_d[:, 1], "k+", ms=12, mew=2, label="s_d (taught)")
    ax.set(xlim=(0, int(scenario.params["camera.width"])), ylim=(int(scenario.params["camera.height"]), 0),
           xlabel="u (px)", ylabel="v (px)", title=f"{log.law.upper()}: image trajectories of the four circles")
    ax.set_aspect("equal")
    ax.legend(fontsize=8)
    keep_figure(figures, fig, out, "icaro_image_trajectory.png",
                "The four centroids from the start (circles) to the grasp; dots: "
                "after the gripper closed (the part moves with the camera).")

    fig = plt.figure(figsize=(11, 4.8))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    p = 1000 * log.position
    ax.plot(p[:, 0], p[:, 1], p[:, 2], lw=1.2, label="platform")
    ax.plot(*(1000 * log.part.T), lw=1.0, ls="--", label="part (truth)")
    ax.scatter(*p[0], c="g", label="start")
    ax.invert_zaxis()  # z_e points down
    ax.set(xlabel="x_e (mm)", ylabel="y_e (mm)", zlabel="z_e (mm, down)", title="Cartesian trajectory")
    ax.legend(fontsize=7)
    ax = fig.add_subplot(1, 2, 2)
    for k, name in enumerate("xyz"):
        ax.plot(log.joint_t - t0, p[:, k] - p[0, k], lw=1, label=f"{name}_e - start")
    _mark_phases(ax, log.phases, t0, labels=True)
    ax.set(xlabel="t (s)", ylabel="mm", title="platform position against time")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    keep_figure(figures, fig, out, "icaro_cartesian.png",
                "The platform (from its carriages) and the part (the simulator's truth), "
                "fixed frame with F_e's axes; dotted lines: phase starts.")

    fig, ax = plt.subplots(figsize=(7, 4))
    for k in range(3):
        ax.plot(log.joint_t - t0, log.effort[:, k], lw=1, label=f"carriage {k + 1}")
    _mark_phases(ax, log.phases, t0, labels=True)
    ax.set(xlabel="t (s)", ylabel="N", title="forces per carriage (gravity load included)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    keep_figure(figures, fig, out, "icaro_forces.png",
                "The forces applied to the carriages, sampled at the camera's frames.")

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    if len(log.point_t):
        e = 1000 * (log.t_B - t_d)
        for k, name in enumerate("xyz"):
            a1.plot(log.point_t - t0, e[:, k], lw=1, label=f"{name}_c")
        a1.plot(log.point_t - t0, np.linalg.norm(e, axis=1), "k", lw=1.2, label="norm")
    a1.set(ylabel="t_B - t_d (mm)", title="errors: PBVS's (camera frame) and IBVS's (image)")
    a1.set_yscale("symlog", linthresh=1.0)
    err = np.linalg.norm(log.features - s_d[None], axis=2)
    for i in range(4):
        a2.semilogy(log.feature_t - t0, np.maximum(err[:, i], 1e-2), lw=1, label=f"circle {i + 1}")
    a2.set(xlabel="t (s)", ylabel="|s_i - s_d,i| (px)")
    for a in (a1, a2):
        _mark_phases(a, log.phases, t0, labels=a is a1)
        a.legend(fontsize=7, ncol=4)
        a.grid(alpha=0.3, which="both")
    keep_figure(figures, fig, out, "icaro_errors.png",
                "The P4P error t_B - t_d and each centroid's distance from s_d, against "
                "time; after the close they measure the part in the gripper.")
    return figures


def place_error(log: IcaroLog, place) -> np.ndarray:
    """The part's last true position minus the place spot (m, fixed frame)."""
    return log.part[-1] - np.asarray(place, float)


def icaro_summary(log: IcaroLog) -> tuple[list[tuple[str, str]], bool]:
    """The table, and whether the run succeeded: the task done and the part within PLACE_TOLERANCE of the spot."""
    from vs_sim.icaro_loop import IcaroScenario

    scenario = IcaroScenario.load()
    starts = phase_times(log.phases)
    t0 = log.joint_t[0]
    last = log.phases[-1][1] if log.phases else "no phase recorded"
    error = place_error(log, scenario.params["task.place"])
    ok = last == "done" and float(np.linalg.norm(error)) < PLACE_TOLERANCE
    grasp = "-"
    if "close" in starts:
        i = min(np.searchsorted(log.joint_t, starts["close"]), len(log.joint_t) - 1)
        goal = scenario.robot.position(scenario.goal_q())
        grasp = f"{1000 * np.linalg.norm(log.position[i] - goal):.3f} mm"
    rows = [("law", log.law), ("last phase", last),
            ("phase starts (s from the first joint state)",
             ", ".join(f"{name} {t - t0:.2f}" for name, t in starts.items())),
            ("platform off the true grasp when the gripper closed", grasp),
            ("part off the place spot (truth), x y z", " ".join(f"{1000 * v:+.2f}" for v in error) + " mm"),
            ("part off the place spot, norm (tolerance)",
             f"{1000 * np.linalg.norm(error):.2f} mm ({1000 * PLACE_TOLERANCE:g} mm)"),
            ("largest force", f"{np.abs(log.effort).max():.0f} N"),
            ("frames with the full pattern", str(len(log.feature_t))),
            ("real-time factor of the run", log.sim_status.get("real_time_factor_run", "?")),
            ("result", "PASS" if ok else "FAIL")]
    return rows, ok


def icaro_report(bag: Path, out: Path) -> tuple[Path, list[tuple[str, str]], bool]:
    """Figures and page of one pick and place under ``out``; returns (page, table, success)."""
    bag, out = Path(bag), Path(out)
    out.mkdir(parents=True, exist_ok=True)
    log = load_icaro_log(bag)
    rows, ok = icaro_summary(log)
    figures = icaro_figures(log, out)
    title = f"I.Ca.Ro.: pick and place with {log.law.upper()} and gravity compensation"
    return write_html(out, title, rows, figures, bag), rows, ok
