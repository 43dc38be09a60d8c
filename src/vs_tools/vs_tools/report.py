"""``vs report BAG -o DIR``: the figures of a servoing run from its recording, as PNG files and one HTML page.

For MARCO (topics under /marco) these are the seed's Figures 5 to 8: the image-space trajectory of
the 4 points, the workspace trajectory of base and camera, the robot velocities, and the feature
errors against time, plus a table of what was measured. For NXC-100: the ball's and the end
effector's paths, the goal queue's length over time (its mean and its largest value per bin), and the
reach error. For stereo IBVS: the seed's Figs. 2-4 (image trajectories, errors, velocity screw,
end-effector path). Figures are shown at their own size, down to the window's width; save them with
:func:`vs_tools.report_page.save_figure`, whose record of their text size tests/report_render.py checks in
headless Chromium.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from vs_tools.bag_analysis import Nxc100Log, ServoLog, StereoServoLog, load_nxc100_log, load_servo_log
from vs_tools.report_page import pyplot, keep_figure, save_figure, write_html


def convergence_time(log: ServoLog | StereoServoLog, threshold_px: float = 1.0) -> float | None:
    """First time after which every point stays within ``threshold_px`` of s*, seconds from the first frame
    (None if the last frame is outside)."""
    inside = log.error.max(axis=1) < threshold_px
    if not inside[-1]:
        return None
    last_out = np.flatnonzero(~inside)
    i = last_out[-1] + 1 if last_out.size else 0
    return float(log.t[i] - log.t[0])


def marco_figures(log: ServoLog, out: Path, image_size: tuple[int, int] | None = None) -> list[tuple[str, str]]:
    plt = pyplot()
    t0 = log.t[0] if len(log.t) else 0.0
    figures = []

    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    for i in range(log.features.shape[1]):
        ax.plot(log.features[:, i, 0], log.features[:, i, 1], "-", lw=1.2, label=f"point {i + 1}")
        ax.plot(*log.features[0, i], "o", color=ax.lines[-1].get_color(), ms=5)
    ax.plot(log.desired[:, 0], log.desired[:, 1], "k+", ms=12, mew=2, label="desired s*")
    if image_size:
        ax.set_xlim(0, image_size[0])
        ax.set_ylim(image_size[1], 0)
    else:
        ax.invert_yaxis()
    ax.set_aspect("equal")
    ax.set(xlabel="u (px)", ylabel="v (px)", title="Image-space trajectory of the points (seed Fig. 5)")
    ax.legend(fontsize=8)
    keep_figure(figures, fig, out, "fig5_image_trajectory.png",
                "Image-space trajectories: circles are the start, crosses s*.")

    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    if len(log.base_xyz):
        ax.plot(log.base_xyz[:, 0], log.base_xyz[:, 1], "-", color="tab:red", label="base (base_link)")
        ax.plot(*log.base_xyz[0, :2], "o", color="tab:red")
    if len(log.camera_xyz):
        ax.plot(log.camera_xyz[:, 0], log.camera_xyz[:, 1], "-", color="tab:blue", label="camera")
        ax.plot(*log.camera_xyz[0, :2], "o", color="tab:blue")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set(xlabel="x (m)", ylabel="y (m)", title="Workspace trajectory, ground truth (seed Fig. 6)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    keep_figure(figures, fig, out, "fig6_workspace_trajectory.png",
                "Base and camera positions in the world (from /tf).")

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(6.4, 5.2), sharex=True)
    a1.plot(log.cmd_t - t0, log.cmd[:, 0], label="v (m/s)")
    a1.plot(log.cmd_t - t0, log.cmd[:, 1], label="w1 base (rad/s)")
    a2.plot(log.head_t - t0, log.head[:, 0], label="w2 pan (rad/s)")
    a2.plot(log.head_t - t0, log.head[:, 1], label="w3 tilt (rad/s)")
    a1.set(title="Robot velocity commands (seed Fig. 7)")
    a2.set(xlabel="time (s)")
    for a in (a1, a2):
        a.legend(fontsize=8)
        a.grid(alpha=0.3)
    keep_figure(figures, fig, out, "fig7_velocities.png",
                "Commands to the base (cmd_vel) and to the neck (pan_tilt/cmd).")

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(6.4, 5.2), sharex=True)
    err = log.features - log.desired[None]
    for i in range(err.shape[1]):
        a1.plot(log.t - t0, err[:, i, 0], lw=1, label=f"u{i + 1}")
        a1.plot(log.t - t0, err[:, i, 1], lw=1, ls="--", label=f"v{i + 1}")
    a1.set(ylabel="s - s* (px)", title="Feature errors (seed Fig. 8)")
    a1.legend(fontsize=7, ncol=4)
    a2.semilogy(log.t - t0, np.maximum(log.error_norm, 1e-3), color="k")
    a2.set(xlabel="time (s)", ylabel="||s - s*|| (px)")
    for a in (a1, a2):
        a.grid(alpha=0.3, which="both")
    keep_figure(figures, fig, out, "fig8_feature_errors.png",
                "Errors of each coordinate, and the norm on a log scale: "
                "a straight line is an exponential decay.")
    return figures


def marco_summary(log: ServoLog) -> list[tuple[str, str]]:
    conv = convergence_time(log)
    rows = [
        ("frames with the full pattern", str(len(log.t))),
        ("frames with the pattern lost", str(len(log.lost_t))),
        ("duration (s)", f"{log.t[-1] - log.t[0]:.2f}" if len(log.t) else "-"),
        ("initial error ||s - s*|| (px)", f"{log.error_norm[0]:.1f}" if len(log.t) else "-"),
        ("final max point error (px)", f"{log.error[-1].max():.3f}" if len(log.t) else "-"),
        ("time to stay within 1 px (s)", f"{conv:.2f}" if conv is not None else "not reached"),
        ("max |v| (m/s)", f"{np.abs(log.cmd[:, 0]).max():.3f}" if len(log.cmd) else "-"),
        ("max |w1| (rad/s)", f"{np.abs(log.cmd[:, 1]).max():.3f}" if len(log.cmd) else "-"),
        ("max |w2|, |w3| (rad/s)", f"{np.abs(log.head[:, 0]).max():.3f}, {np.abs(log.head[:, 1]).max():.3f}"
         if len(log.head) else "-"),
    ]
    return rows


def marco_report(bag: Path, out: Path) -> Path:
    from vs_tools.bag_analysis import read_topic

    out.mkdir(parents=True, exist_ok=True)
    log = load_servo_log(bag, "/marco")
    if len(log.t) == 0:
        raise ValueError(f"{bag}: no frame with the full pattern: nothing to plot")
    info = read_topic(bag, "/marco/camera/camera_info")
    size = (info[-1][1].width, info[-1][1].height) if info else None
    figures = marco_figures(log, out, size)
    return write_html(out, "MARCO: image-based visual servoing of a Pioneer 2 with a pan/tilt camera",
                      marco_summary(log), figures, bag)


def step_function_bins(t: np.ndarray, value: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bin edges from t[0] on, and per bin of ``width`` the time-weighted mean and the largest value of the step
    function that holds ``value[i]`` from ``t[i]`` to ``t[i + 1]`` (it ends at ``t[-1]``)."""
    edges = t[0] + width * np.arange(int(np.ceil((t[-1] - t[0]) / width)) + 1)
    if edges[-1] < t[-1]:
        edges = np.append(edges, edges[-1] + width)
    cuts = np.union1d(t, edges[edges < t[-1]])  # pieces that lie in one bin and hold one value
    held = value[np.searchsorted(t, cuts[:-1], side="right") - 1]
    bins = np.searchsorted(edges, cuts[:-1], side="right") - 1
    duration = np.diff(cuts)
    mean = np.bincount(bins, held * duration, len(edges) - 1) / np.bincount(bins, duration, len(edges) - 1)
    most = np.full(len(edges) - 1, -np.inf)
    np.maximum.at(most, bins, held)
    return edges, mean, most


def nxc100_figures(log: Nxc100Log, reach: np.ndarray, out: Path) -> list[tuple[str, str]]:
    """The paths of the ball and the tool, and the reach error and the goal queue against time."""
    from matplotlib.ticker import MaxNLocator

    plt = pyplot()
    t0, duration = log.t[0], log.t[-1] - log.t[0]
    figures = []
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9.6, 4.4))
    for ax, (i, j, name) in zip((a1, a2), ((0, 1, "y"), (0, 2, "z"))):
        ax.plot(log.ball[:, i], log.ball[:, j], "r-", lw=1, label="ball (ground truth)")
        ax.plot(log.tool[:, i], log.tool[:, j], "b-", lw=1, label="tool0 (ground truth)")
        ax.set(xlabel="x (m)", ylabel=f"{name} (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    a1.legend(fontsize=8)
    fig.suptitle("Paths of the ball and the end effector, base frame")
    keep_figure(figures, fig, out, "nxc100_paths.png",
                "Ball and end-effector paths from above (x-y) and from the side (x-z).")

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 5.2), sharex=True)
    a1.plot(log.t - t0, 1000 * reach, "k-", lw=1)
    a1.set(ylabel="reach error (mm)", title="Distance of the tool from its goal beside the ball")
    if len(log.status) > 1:
        # the queue changes at nearly every status (0-1-0 several times a second): drawn as it comes, a solid band
        edges, mean, most = step_function_bins(log.status_t - t0, log.queue_length,
                                              max(1.0, np.ceil(duration / 100)))  # at most ~100 bins
        a2.stairs(mean, edges, baseline=None, color="tab:blue", lw=1.5, label="mean over the bin")
        a2.stairs(most, edges, baseline=None, color="tab:orange", lw=1, ls="--", label="most at any time in it")
        a2.legend(fontsize=8, loc="upper right")
        a2.set_title(f"Goals queued, in bins of {edges[1] - edges[0]:g} s", fontsize=10)
    a2.set(xlabel="time (s)", ylabel="goals queued")
    a2.yaxis.set_major_locator(MaxNLocator(integer=True))
    for a in (a1, a2):
        a.grid(alpha=0.3)
    keep_figure(figures, fig, out, "nxc100_reach_queue.png",
                "Reach error against time, and the length of the pruned goal "
                "queue: its mean and its largest value in each bin.")
    return figures


def nxc100_summary(log: Nxc100Log, reach: np.ndarray) -> list[tuple[str, str]]:
    last = log.status[-1] if log.status else {}
    return [("duration (s)", f"{log.t[-1] - log.t[0]:.1f}"),
            ("reach error median / p90 / max (mm)",
             f"{1000 * np.median(reach):.1f} / {1000 * np.percentile(reach, 90):.1f} / {1000 * reach.max():.1f}"),
            ("moves done", last.get("moves_done", "-")), ("goals received", last.get("received", "-")),
            ("goals dropped by pruning", last.get("dropped", "-")), ("goals refused", last.get("refused", "-"))]


def nxc100_report(bag: Path, out: Path, goal_offset=(-0.07, 0.0, 0.0)) -> tuple[Path, list[tuple[str, str]]]:
    """Ball and tool paths, queue length over time, and the reach error of an NXC-100 tracking run."""
    out.mkdir(parents=True, exist_ok=True)
    log = load_nxc100_log(bag)
    if len(log.t) == 0:
        raise ValueError(f"{bag}: no tool sample has a ball sample of its stamp: nothing to plot")
    reach = np.linalg.norm(log.tool - log.ball - np.asarray(goal_offset), axis=1)
    rows = nxc100_summary(log, reach)
    return write_html(out, "NXC-100: stereo position-based servoing of an HP3JC", rows,
                      nxc100_figures(log, reach, out), bag), rows


def stereo_figure(t: np.ndarray, measurements: np.ndarray, desired: np.ndarray, screw_t: np.ndarray,
                  screws: np.ndarray, positions: np.ndarray, image_size: tuple[int, int], title: str,
                  path: Path) -> None:
    """The seed's Figs. 2-4 for one stereo IBVS run: image trajectories (left solid, right dashed), errors
    of the image coordinates, the velocity screw of F_e, and the 3-D path of F_e (one scale on all axes).

    measurements: N x P x 4 (u_l, v_l, u_r, v_r); desired: P x 4; positions: M x 3 (m).
    """
    from matplotlib.ticker import MaxNLocator

    plt = pyplot()
    # two by two, so that the 3-D path gets a square cell of its own rather than a strip under three wide plots
    fig = plt.figure(figsize=(11, 8.8), layout="constrained")
    ax = fig.add_subplot(2, 2, 1)
    for side, cols, style, mark in (("left", (0, 1), "-", "k+"), ("right", (2, 3), "--", "kx")):
        for i in range(measurements.shape[1]):
            ax.plot(measurements[:, i, cols[0]], measurements[:, i, cols[1]], style, lw=0.8, color=f"C{i}",
                    label=side if i == 0 else None)
        ax.plot(desired[:, cols[0]], desired[:, cols[1]], mark, ms=8)
    ax.set(xlim=(0, image_size[0]), ylim=(image_size[1], 0), xlabel="u (px)", ylabel="v (px)", aspect="equal",
           title=f"{title}:\nimage trajectories (+ x: goal, left / right)")
    ax.legend(loc="upper right", fontsize=8)
    ax = fig.add_subplot(2, 2, 2)
    ax.plot(t, (measurements - desired[None]).reshape(len(t), -1), lw=0.7)
    ax.set(xlabel="t (s)", ylabel="pixels", title="errors of the image coordinates")
    ax = fig.add_subplot(2, 2, 3)
    for k, name in enumerate(("vx", "vy", "vz", "wx", "wy", "wz")):
        ax.plot(screw_t, screws[:, k], lw=0.8, label=name + (" (m/s)" if k < 3 else " (rad/s)"))
    ax.set(xlabel="t (s)", title="velocity screw of F_e")
    ax.legend(ncol=3, fontsize=8)
    ax = fig.add_subplot(2, 2, 4, projection="3d")
    p = (positions - positions[-1]) * 1000
    ax.plot(*p.T, lw=1.2)
    ax.plot(*np.vstack((p[0], p[-1])).T, "k:", lw=0.8)
    ax.scatter(*p[0], c="g", label="start")
    ax.scatter(*p[-1], c="r", label="end")
    # one scale on all axes in a cube: a nearly straight path then shows its bend without a box squashed to a
    # sliver along its narrow axis, whose tick labels printed over each other
    middle, half = (p.min(axis=0) + p.max(axis=0)) / 2, max(np.ptp(p, axis=0).max() / 2, 1.0)
    ax.set(xlim=(middle[0] - half, middle[0] + half), ylim=(middle[1] - half, middle[1] + half),
           zlim=(middle[2] - half, middle[2] + half), xlabel="x (mm)", ylabel="y (mm)", zlabel="z (mm)",
           title="trajectory of F_e (dotted: straight)")
    ax.set_box_aspect((1, 1, 1))
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_major_locator(MaxNLocator(4))
    ax.legend(loc="upper left", fontsize=8)
    save_figure(fig, path, 100)
    plt.close(fig)


def path_deviation(positions: np.ndarray) -> float:
    """Largest distance (m) of a path from the straight segment between its ends."""
    chord = positions[-1] - positions[0]
    return float(np.linalg.norm(np.cross(positions - positions[0], chord / np.linalg.norm(chord)), axis=1).max())


def stereo_ibvs_report(bag: Path, out: Path, namespace: str = "/stereo_ibvs") -> tuple[Path, list[tuple[str, str]]]:
    """One stereo IBVS run: the seed-style figure and what was measured (joint limits: the arm driver's)."""
    from vs_tools.bag_analysis import load_stereo_servo_log, read_topic

    out.mkdir(parents=True, exist_ok=True)
    log = load_stereo_servo_log(bag, namespace)
    if len(log.t) == 0:
        raise ValueError(f"{bag}: no frame with the full pattern in both images: nothing to plot")
    feature, limits = "features unknown", None
    for _, m in read_topic(bag, "/diagnostics"):
        for status in m.status:
            values = {kv.key: kv.value for kv in status.values}
            if "stereo servo" in status.name and "feature" in values:
                feature = f"{values['feature']} features, gain {values.get('gain', '?')}"
            if "position_min" in values and "position_max" in values:  # what the arm driver enforces
                limits = np.array([[float(v) for v in values[k].split()] for k in ("position_min", "position_max")]).T
    info = read_topic(bag, f"{namespace}/left/camera_info")
    size = (info[-1][1].width, info[-1][1].height) if info else (200, 200)
    t0 = log.t[0]
    rig = log.rig_xyz[(log.rig_t >= t0) & (log.rig_t <= log.t[-1])]
    name = "stereo_ibvs.png"
    stereo_figure(log.t - t0, log.measurements, log.desired, log.twist_t - t0, log.twist, rig, size, feature, out / name)
    worst = log.error.max(axis=1)
    settled = convergence_time(log)
    margin = (np.min(np.minimum(log.joints - limits[:, 0], limits[:, 1] - log.joints))
              if limits is not None and len(log.joints) else np.nan)
    rows = [("features", feature), ("frames (pattern lost)", f"{len(log.t)} ({len(log.lost_t)})"),
            ("largest image error at the start / end", f"{worst[0]:.1f} / {worst[-1]:.2f} px"),
            ("time to 1 px", "not reached" if settled is None else f"{settled:.2f} s"),
            ("end-effector path off the straight line", f"{1000 * path_deviation(rig):.0f} mm "
                                                        f"over {1000 * np.linalg.norm(rig[-1] - rig[0]):.0f} mm"),
            ("smallest joint-limit margin", f"{np.degrees(margin):.1f} deg")]
    return write_html(out, f"Stereo IBVS ({feature})", rows, [(name, "Seed Figs. 2-4 for this run.")], bag), rows


def main(bag: str, output: str) -> int:
    bag_path, out = Path(bag), Path(output)
    if not (bag_path / "metadata.yaml").is_file():
        print(f"vs report: {bag} is not a rosbag2 directory (no metadata.yaml)", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    from rosbags.rosbag2 import Reader

    with Reader(bag_path) as reader:
        topics = {c.topic for c in reader.connections}
    try:
        if "/marco/desired_features" in topics:
            page = marco_report(bag_path, out)
        elif "/nxc100/ground_truth/ball" in topics:
            page, _ = nxc100_report(bag_path, out)
        elif "/stereo_ibvs/desired_measurements" in topics:
            page, _ = stereo_ibvs_report(bag_path, out)
        elif "/icaro/task/phase" in topics:
            from vs_tools.report_icaro import icaro_report  # it builds on this module

            page, _, _ = icaro_report(bag_path, out)
        else:
            print(f"vs report: {bag} holds no servoing run this report knows (topics: {sorted(topics)})",
                  file=sys.stderr)
            return 2
    except ValueError as exc:
        print(f"vs report: {exc}", file=sys.stderr)
        return 1
    print(f"report: {page}")
    return 0
