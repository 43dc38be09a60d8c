"""NXC-100 closed loop in simulation, with the transforms calibrated as a user would (not ground truth).

One calibration for the module: `vs calibrate stereo` on the simulated chessboard, then
`vs calibrate camera-to-base` with the ball on the tool through Table 3.2's poses. Then the stereo
detector, controller and point-to-point driver servo the arm to a still and to a moving ball.
"""
from __future__ import annotations

import numpy as np
import pytest
import yaml

from graph_helpers import private_env
from report_render import check_report

pytestmark = pytest.mark.graph

TRUE_F, TRUE_BASELINE = 579.41, 0.12   # config/nxc100_sim.yaml: camera.fx, stereo.baseline
GOAL_OFFSET = np.array([-0.07, 0.0, 0.0])  # config/nxc100.yaml: nxc100_controller goal_offset


@pytest.fixture(scope="module")
def calibration(tmp_path_factory):
    from vs_tools.demo import calibrate_nxc100

    mp = pytest.MonkeyPatch()
    for key, value in private_env().items():
        mp.setenv(key, value)
    out = tmp_path_factory.mktemp("nxc100")
    # a board pose every 0.5 s of simulated time, not the demo's 2 s (for a watcher's eye): the same
    # 20 pairs, 30 s less of the simulator
    code = calibrate_nxc100(out / "calibration", out, board_period=0.5)
    logs = "\n".join(p.read_text()[-3000:] for p in out.glob("*.log"))
    mp.undo()
    assert code == 0, logs
    return out / "calibration"


def test_stereo_calibration_recovers_the_simulated_cameras(calibration):
    from vs_perception.stereo import StereoCalibration

    calib = StereoCalibration.from_camera_info_yaml(calibration / "left.yaml", calibration / "right.yaml",
                                                    calibration / "extrinsics.yaml")
    for K in (calib.K1, calib.K2):
        assert abs(K[0, 0] / TRUE_F - 1) < 0.01 and abs(K[1, 1] / TRUE_F - 1) < 0.01, K
    assert abs(np.linalg.norm(calib.T) / TRUE_BASELINE - 1) < 0.01, calib.T


def test_camera_to_base_does_better_than_the_thesis(calibration):
    doc = yaml.safe_load((calibration / "camera_to_base.yaml").read_text())
    # Table 4.1 of the thesis: mean 48.55 mm, max 90.09 mm over its 20 points
    assert doc["residuals_m"]["points"] >= 16
    assert doc["residuals_m"]["mean"] < 0.010 and doc["residuals_m"]["max"] < 0.030, doc["residuals_m"]


def _track(tmp_path, monkeypatch, calibration, ball: str, seconds: float, node_env: dict | None = None):
    from vs_tools.bag_analysis import read_topic, stamp_ns
    from vs_tools.demo import NXC100_TOPICS, graph_run, wait_sim_time

    for key, value in private_env().items():
        monkeypatch.setenv(key, value)
    bag = tmp_path / "bag"
    with graph_run("nxc100_sim", bag, tmp_path / "launch.log", {"calibration": str(calibration), "ball": ball},
                   topics=NXC100_TOPICS, node_env=node_env) as (launcher, node):
        wait_sim_time(node, seconds, timeout=10 * seconds)
    assert not launcher.failed, launcher.log_text[-3000:]
    ball_gt = {stamp_ns(m): np.array([m.point.x, m.point.y, m.point.z])
               for _, m in read_topic(bag, "/nxc100/ground_truth/ball")}
    tool = [(stamp_ns(m) / 1e9, np.array([m.point.x, m.point.y, m.point.z]) - ball_gt[stamp_ns(m)] - GOAL_OFFSET)
            for _, m in read_topic(bag, "/nxc100/ground_truth/tool") if stamp_ns(m) in ball_gt]
    status = [{kv.key: kv.value for kv in m.values} for _, m in read_topic(bag, "/nxc100/move_status")]
    t = np.array([x for x, _ in tool])
    err = np.array([np.linalg.norm(e) for _, e in tool])
    return t, err, status


def test_the_arm_reaches_a_still_ball(tmp_path, monkeypatch, calibration):
    t, err, status = _track(tmp_path, monkeypatch, calibration, "still", 15.0)
    settled = err[t > t[-1] - 5.0]
    assert settled.max() < 0.010, f"reach error {1000 * settled.max():.1f} mm over the last 5 s"
    assert int(status[-1]["refused"]) == 0


def test_the_arm_follows_a_moving_ball(tmp_path, monkeypatch, calibration):
    # The whole graph on the default runtime. With TinyRenderer (155 ms a pair) the rclpy simulator was
    # saturated, moves waited for its next frame, and the tool trailed 25 mm (median); with EGL, 7.2 mm.
    t, err, status = _track(tmp_path, monkeypatch, calibration, "track", 25.0)
    following = err[t > t[0] + 5.0]  # after the first approach from the home pose
    # at 5 cm/s with moves of ~0.1 s between camera frames the tool trails by about a frame's travel
    assert np.median(following) < 0.020 and following.max() < 0.050, \
        f"tracking error median {1000 * np.median(following):.1f} mm, max {1000 * following.max():.1f} mm"
    queue_max = max(int(float(s["queue_length"])) for s in status)
    assert queue_max <= 8 and int(status[-1]["refused"]) == 0, status[-1]
    from vs_tools import report  # what `vs report` makes of this run, as a reader sees it

    page, rows = report.nxc100_report(tmp_path / "bag", tmp_path / "report", goal_offset=GOAL_OFFSET)
    assert dict(rows)["goals refused"] == "0"
    check_report(page)
