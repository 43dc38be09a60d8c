"""Stereo IBVS (seed 003) as the node graph: pybullet arm with the stereo rig, two blob detectors, the stereo
servo and the velocity arm driver as separate processes (config/launch/stereo_ibvs_sim.launch.yaml), in lockstep."""
from __future__ import annotations

import numpy as np
import pytest

from graph_helpers import private_env
from report_render import check_report
from vs_tools.bag_analysis import load_stereo_servo_log, stereo_servo_log_topics
from vs_tools.demo import graph_run, wait_sim_time
from vs_tools.report import path_deviation
from vs_runtime.rosargs import load_params_file
from vs_control.serial_arm import make_arm

pytestmark = pytest.mark.graph
NS = "/stereo_ibvs"
ROOT_CONFIG = __import__("pathlib").Path(__file__).resolve().parent.parent / "config"
ARM = make_arm(load_params_file(ROOT_CONFIG / "stereo_ibvs.yaml", f"{NS}/stereo_servo")["arm.model"])


def _smallest_margin(joints: np.ndarray) -> float:
    """rad: how close any joint came to either of its limits over the run."""
    return float(np.min(np.minimum(joints - ARM.qlim[:, 0], ARM.qlim[:, 1] - joints)))


def _run(tmp_path, monkeypatch, until: float, feature: str = "points_3d", actions=()):
    for key, value in private_env().items():
        monkeypatch.setenv(key, value)
    bag = tmp_path / "bag"
    with graph_run("stereo_ibvs_sim", bag, tmp_path / "launch.log",
                   {"real_time_factor": "0.0", "feature": feature}, max_duration=300,
                   topics=stereo_servo_log_topics(NS)) as (launcher, node):
        for when, action in actions:
            wait_sim_time(node, when, timeout=200)
            action(node)
        wait_sim_time(node, until, timeout=250)
        t_stop = node.sim_time
        launcher.request_stop()
    assert not launcher.failed, launcher.log_text[-3000:]
    return load_stereo_servo_log(bag, NS), t_stop, launcher


def test_taught_goal_features_are_what_the_simulated_rig_sees_at_the_goal():
    from vs_sim.stereo_arm_scene import StereoArmParams, StereoArmScene
    from vs_sim.world import SimWorld

    files = [ROOT_CONFIG / "stereo_ibvs.yaml", ROOT_CONFIG / "stereo_ibvs_sim.yaml"]
    sim = {k: v for f in files for k, v in load_params_file(f, f"{NS}/sim").items()}
    taught = np.array(load_params_file(files[1], f"{NS}/stereo_servo")["control.desired_measurements"]).reshape(-1, 4)
    world = SimWorld(0.01, "tiny")
    try:
        scene = StereoArmScene(world, StereoArmParams.from_parameters(sim))
        scene.arm.set_joints(scene.q_goal)
        assert np.abs(scene.true_measurements() - taught).max() < 0.06  # written to 0.1 px
    finally:
        world.close()


def _blackout(marks: dict, value: bool):
    """An action for _run: the simulated cameras go grey (True) or come back (False)."""
    from vs_runtime.interfaces import Bool
    from vs_runtime.ros import qos_profile_latched

    def act(node):
        if "pub" not in marks:
            marks["pub"] = node.create_publisher(Bool, f"{NS}/sim/camera_blackout", qos_profile_latched)
        marks["pub"].publish(Bool(data=value))
        marks[value] = node.sim_time
    return act


def test_3d_points_servo_the_arm_to_the_goal_on_a_straight_path_and_a_lost_pattern_stops_it(tmp_path, monkeypatch):
    """While the cameras see nothing (a second of blackout) the arm must stand still; then it resumes."""
    marks: dict = {}
    log, t_stop, _ = _run(tmp_path, monkeypatch, 15.0, actions=((2.0, _blackout(marks, True)),
                                                                (3.0, _blackout(marks, False))))
    lost = log.lost_t
    assert len(lost) >= 10 and marks[True] - 0.05 <= lost.min() and lost.max() <= marks[False] + 0.3, lost
    still = (log.rig_t > lost.min() + 0.5) & (log.rig_t < lost.max())
    assert np.ptp(log.rig_xyz[still], axis=0).max() < 1e-6, "the arm moved without a view of the target"
    assert np.abs(log.cmd[(log.cmd_t >= lost.min() + 0.1) & (log.cmd_t <= lost.max())]).max() == 0.0
    final = log.error[(log.t > t_stop - 1.0) & (log.t <= t_stop)].mean(axis=0)
    assert final.max() < 1.0, f"final error {final.max():.2f} px; trace {log.error.max(axis=1)[::30].round(1)}"
    assert log.error.max(axis=1)[0] > 40, "the start must be far from the goal"
    assert np.all(np.abs(log.cmd) <= ARM.qd_max + 1e-9), "joint rates beyond the arm's speed limits"
    margin = _smallest_margin(log.joints)
    assert margin > np.radians(5), f"a joint came within {np.degrees(margin):.1f} deg of its limit"
    path = log.rig_xyz[log.rig_t <= t_stop]
    deviation = path_deviation(path)
    assert deviation < 0.03, f"the rig strayed {deviation * 1000:.0f} mm from the straight line"
    from vs_tools import report  # the report is made from the recording alone

    page, rows = report.stereo_ibvs_report(tmp_path / "bag", tmp_path / "report")
    rows = dict(rows)
    assert rows["features"].startswith("points_3d") and (tmp_path / "report" / "stereo_ibvs.png").stat().st_size > 20_000
    assert abs(float(rows["smallest joint-limit margin"].split()[0]) - np.degrees(margin)) < 0.1
    check_report(page)


def test_raw_stereo_pixels_curve_the_path_and_reach_the_goal_clear_of_the_joint_limits(tmp_path, monkeypatch):
    """The seed's contrast: stereo 2-D features swing the end-effector off the straight line. On the 6-joint
    HP3JC this start took the elbow to 2.6 deg of its limit, where the driver stopped it and the target left
    the view; the seed's 7-joint PA-10 has a joint to spare, which the servo's null-space task keeps away from
    the limits, and the run completes. Frames without the pattern get the null command."""
    assert ARM.n == 7, "the stereo scene's default arm is the seed's PA-10"
    log, t_stop, _ = _run(tmp_path, monkeypatch, 20.0, "stereo_2d")
    path = log.rig_xyz[log.rig_t <= t_stop]
    deviation = path_deviation(path)
    assert deviation > 0.035, f"stereo 2-D features moved the rig straight ({deviation * 1000:.0f} mm)"
    final = log.error[(log.t > t_stop - 1.0) & (log.t <= t_stop)].mean(axis=0)
    assert final.max() < 1.0, f"final error {final.max():.2f} px; trace {log.error.max(axis=1)[::30].round(1)}"
    margin = _smallest_margin(log.joints)
    assert margin > np.radians(10), f"a joint came within {np.degrees(margin):.1f} deg of its limit"
    for t in log.lost_t:
        cmd = log.cmd[np.isclose(log.cmd_t, t)]
        assert len(cmd) and np.all(cmd == 0.0), f"frame {t:.3f} s without the pattern got {cmd}"
