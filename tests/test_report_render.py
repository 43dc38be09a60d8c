"""The report pages as a reader sees them in headless Chromium, from runs made up here (no graph): every figure
loads, its smallest text stays legible as laid out, nothing overflows, the table is there. The graph tests check
the reports of their real runs the same way (test_marco_closed_loop, test_nxc100_closed_loop,
test_stereo_ibvs_graph); this one checks the checker and each report's layout in seconds."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from report_render import LAPTOP_VIEWPORT, check_report, chromium, render
from vs_tools import report, report_page
from vs_tools.bag_analysis import Nxc100Log, ServoLog

needs_chromium = pytest.mark.skipif(chromium() is None, reason="chromium is not installed (apt-get install chromium)")
VIEWPORTS = [LAPTOP_VIEWPORT, (1280, 800)]
RNG = np.random.default_rng(9)


def _marco_log() -> ServoLog:
    t = np.arange(0.0, 16.0, 0.04)
    desired = np.array([[300.0, 200], [470, 200], [470, 370], [300, 370]])
    start = desired + np.array([[-60.0, 40], [-20, 35], [-25, 80], [-70, 90]])
    features = desired + (start - desired)[None] * np.exp(-0.5 * t)[:, None, None]
    decay = np.exp(-0.5 * t)[:, None]
    base = np.column_stack((-0.35 + 0.3 * (1 - np.exp(-0.5 * t)), 0.06 * np.exp(-0.5 * t), np.zeros_like(t)))
    return ServoLog(desired=desired, t=t, features=features, lost_t=np.empty(0), cmd_t=t,
                    cmd=np.hstack((0.15 * decay, -0.05 * decay)), head_t=t, head=np.hstack((0.1 * decay, -0.04 * decay)),
                    base_t=t, base_xyz=base, camera_t=t, camera_xyz=base + [0.1, 0.0, 0.5])


def _nxc100_log() -> tuple[Nxc100Log, np.ndarray]:
    """25 s of a ball on a circle at 5 cm/s, the tool a frame behind; move_status at 10 Hz with a queue that
    changes at every sample (what made the queue panel a solid band)."""
    t = np.arange(0.0, 25.0, 0.1)
    ball = np.column_stack((0.6 + 0.2 * np.cos(0.25 * t), 0.2 * np.sin(0.25 * t), 0.3 + 0.02 * np.sin(t)))
    tool = np.vstack((ball[:1], ball[:-1])) + [-0.07, 0.0, 0.0] + RNG.normal(0, 0.002, ball.shape)
    status_t = np.arange(0.0, 25.0, 0.1)
    queue = RNG.integers(0, 4, len(status_t))
    status = [{"queue_length": str(q), "moves_done": str(i), "received": str(2 * i), "dropped": str(i),
               "refused": "0"} for i, q in enumerate(queue)]
    log = Nxc100Log(t=t, ball=ball, tool=tool, status_t=status_t, status=status)
    return log, np.linalg.norm(log.tool - log.ball - [-0.07, 0.0, 0.0], axis=1)


def _stereo_page(out: Path) -> Path:
    """A nearly straight end-effector path, 280 mm long and 10 mm off in x, as the points_3d run's: the shape that
    squashed the 3-D axes into a sliver along x."""
    t = np.arange(0.0, 15.0, 0.05)
    desired = np.array([[300.0, 220, 260, 220], [380, 220, 340, 220], [380, 300, 340, 300], [300, 300, 260, 300]])
    decay = np.exp(-0.6 * t)[:, None, None]
    measurements = desired + (np.array([[-80.0, 50, -70, 50]]) + RNG.normal(0, 20, (4, 4)))[None] * decay
    screws = np.column_stack([a * np.exp(-0.6 * t) for a in (0.05, -0.02, 0.08, 0.1, -0.05, 0.02)])
    s = 1 - np.exp(-0.6 * t)
    positions = np.column_stack((0.5 + 0.01 * np.sin(np.pi * s), 0.1 + 0.2 * s, 0.4 - 0.2 * s))
    name = "stereo_ibvs.png"
    report.stereo_figure(t, measurements, desired, t, screws, positions, (640, 480), "points_3d features", out / name)
    return report_page.write_html(out, "Stereo IBVS (points_3d features)", [("features", "points_3d")],
                             [(name, "Seed Figs. 2-4 for this run.")], Path("bag"))


@pytest.fixture(scope="module")
def pages(tmp_path_factory) -> dict[str, Path]:
    out = {name: tmp_path_factory.mktemp(name) for name in ("marco", "nxc100", "stereo")}
    log = _marco_log()
    marco = report_page.write_html(out["marco"], "MARCO", report.marco_summary(log),
                              report.marco_figures(log, out["marco"], (768, 576)), Path("bag"))
    nxc, reach = _nxc100_log()
    nxc100 = report_page.write_html(out["nxc100"], "NXC-100", report.nxc100_summary(nxc, reach),
                               report.nxc100_figures(nxc, reach, out["nxc100"]), Path("bag"))
    return {"marco": marco, "nxc100": nxc100, "stereo": _stereo_page(out["stereo"])}


@needs_chromium
@pytest.mark.parametrize("viewport", VIEWPORTS, ids=lambda v: f"{v[0]}x{v[1]}")
@pytest.mark.parametrize("name", ["marco", "nxc100", "stereo"])
def test_report_reads_well_on_a_laptop(pages, name, viewport):
    rendering = check_report(pages[name], viewport)
    assert len(rendering.measured["images"]) == {"marco": 4, "nxc100": 2, "stereo": 1}[name]


@needs_chromium
def test_the_check_catches_what_a_reader_trips_over(pages, tmp_path):
    """One page with each fault: an image that does not load, a wide figure squeezed into 400 px, a line wider
    than the window, and no table."""
    figure = next(pages["nxc100"].parent.glob("nxc100_paths.png"))
    (tmp_path / figure.name).write_bytes(figure.read_bytes())
    page = tmp_path / "index.html"
    page.write_text(f'<!DOCTYPE html><html><head><meta charset="utf-8"></head><body>'
                    f'<img src="{figure.name}" style="width:400px"><img src="missing.png">'
                    f'<pre>{"x" * 400}</pre></body></html>')
    problems = render(page).problems()
    assert any(p.startswith("missing.png: did not load") for p in problems), problems
    assert any(p.startswith(f"{figure.name}: shown 400 px wide") for p in problems), problems
    assert any("px wide in a 1366 px window" in p and "pre" in p for p in problems), problems
    assert "the page has no table" in problems, problems


def test_the_stereo_path_has_one_scale_on_its_axes_and_tick_labels_apart(tmp_path, monkeypatch):
    """The 3-D path of a nearly straight run: a cube with equal spans, and no tick label printed over another."""
    figures = []

    def keep(fig, path, dpi, **kwargs):
        figures.append(fig)
        save_figure(fig, path, dpi, **kwargs)

    save_figure = report_page.save_figure
    monkeypatch.setattr(report, "save_figure", keep)
    _stereo_page(tmp_path)
    fig = figures[0]
    ax = next(a for a in fig.axes if a.name == "3d")
    spans = [np.ptp(lim) for lim in (ax.get_xlim3d(), ax.get_ylim3d(), ax.get_zlim3d())]
    assert np.allclose(spans, spans[0]) and np.allclose(ax.get_box_aspect(), ax.get_box_aspect()[0]), \
        (spans, ax.get_box_aspect())
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)  # pyplot's close took its canvas away
    canvas.draw()
    renderer = canvas.get_renderer()
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        # the labels where the 3-D draw put them: get_ticklabels() would first move them back to 2-D places
        lo, hi = sorted(axis.get_view_interval())
        boxes = [tick.label1.get_window_extent(renderer)
                 for tick, loc in zip(axis.majorTicks, axis.get_major_locator()()) if lo - 1e-9 <= loc <= hi + 1e-9]
        assert len(boxes) >= 2, f"{axis.axis_name}: {len(boxes)} tick labels"
        for i, a in enumerate(boxes):
            for b in boxes[i + 1:]:
                assert not a.overlaps(b), f"{axis.axis_name} tick labels overlap: {a} and {b}"


def test_queue_bins_are_the_time_weighted_mean_and_the_largest_value_of_the_step_function():
    # 0 for 0.5 s, 2 for 1 s, 1 for 0.7 s: bins [0, 1), [1, 2), [2, 3)
    edges, mean, most = report.step_function_bins(np.array([0.0, 0.5, 1.5, 2.2]), np.array([0.0, 2, 1, 5]), 1.0)
    assert np.allclose(edges, [0, 1, 2, 3])
    assert np.allclose(mean, [1.0, 1.5, 1.0]) and np.allclose(most, [2, 2, 1])
