"""The seed's findings (seed 002, section 5) on the I.Ca.Ro. node graph (config/launch/icaro_sim.launch.yaml,
the torque loop in the simulator, rendered camera, cvs, p4p_pose, lockstep), each run's parameters in a file
given as ``overrides:=FILE``: the PD without gravity compensation sags where the lumped model's law balances
the weight; with the identified load the sag is gone; PBVS, its t_d from the grasp on the platform through
R_e^c, stops where (I - R_true^T R_e^c) ^e t predicts: by the calibration's 0.42 deg within the gripper's
reach, by a 2 deg error out of it. Three runs of 5 s simulated; bench/bench_icaro_graph_findings.py measures
more points and IBVS beside them.

Each final position (the simulator's truth: carriages on sim/joint_states against the grasp, the mean
over the last second) is held against vs_sim.icaro_loop.equilibrium within what the graph adds to the
model: cvs's t_B is short along the optical axis by the rendered square's 0.18 % (0.43-0.48 mm at 0.25 m,
tests/test_cvs_node.py), which moves PBVS's rest point by as much whatever the gains; the pybullet plant
and the lumped model agree within 0.03 mm (bench/bench_icaro_experiments.py); and the run's own scatter
(three standard deviations of the last second's positions)."""
from __future__ import annotations

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from graph_helpers import private_env
from marco_helpers import latched_bool_publisher
from vs_common.config_files import config_dir
from vs_runtime.rosargs import load_params_file
from vs_sim.icaro_loop import IcaroScenario, equilibrium
from vs_tools.demo import graph_run, wait_sim_time

pytestmark = pytest.mark.graph
NS = "/icaro"
SECONDS, WINDOW = 5.0, 1.0  # simulated s per run; the final position is the mean over the last WINDOW s
RENDER_BIAS, PLANT = 0.00048, 0.00003  # m, see the module's text
CALIBRATED = load_params_file(config_dir() / "icaro_calibration.yaml", f"{NS}/sim")
R_CAL = np.asarray(CALIBRATED["camera.R_e_c"]).reshape(3, 3)
# the graph's controller has the calibrated R_e^c (the launch file loads the calibration after icaro.yaml)
SCENARIO = IcaroScenario.from_params({**IcaroScenario.load().params, "camera.R_e_c": R_CAL.ravel().tolist()})
GOAL = SCENARIO.robot.position(SCENARIO.goal_q())
REACH = float(SCENARIO.params["gripper.reach"])  # the part is picked within this of the grasp point
STIFF = {"control.pbvs.kp": [16000.0] * 3, "control.pbvs.kd": [4800.0] * 3}  # at 400 N/m the sag leaves the view


def grasp_on_platform(R_e_c: np.ndarray) -> dict:
    """The controller's R_e^c and PBVS's t_d: config's grasp point on the platform (the part's top centre)
    from the lens, turned into F_c through that R_e^c."""
    p = SCENARIO.params
    lever = np.asarray(p["gripper.grasp_point_e"], float) - np.asarray(p["camera.position_e"], float)
    return {"camera.R_e_c": R_e_c.ravel().tolist(), "control.t_d": (R_e_c @ lever).tolist()}


def rest_offset(tmp_path, monkeypatch, overrides: dict) -> tuple[np.ndarray, float]:
    """PBVS on the graph from the scenario's start with ``overrides`` for the simulator: the platform's
    offset from the grasp at rest (F_e, m) and the scatter of its positions over the last WINDOW (m, std)."""
    from vs_runtime.interfaces import JointState

    for key, value in private_env().items():
        monkeypatch.setenv(key, value)
    path = tmp_path / "overrides.yaml"
    # under /**/sim: the loop runs there, and icaro_sim.yaml's /**/sim entry would beat a /** one
    path.write_text(yaml.safe_dump({"/**/sim": {"ros__parameters": overrides}}))
    samples: list[tuple[float, np.ndarray]] = []

    def on_joints(msg) -> None:
        t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        samples.append((t, SCENARIO.robot.position(np.array(msg.position)) - GOAL))

    with graph_run("icaro_sim", None, tmp_path / "launch.log", {"controller": "pbvs", "overrides": str(path)},
                   max_duration=240) as (launcher, node):
        latched_bool_publisher(node, f"{NS}/e_stop")
        node.create_subscription(JointState, f"{NS}/sim/joint_states", on_joints, 100)
        wait_sim_time(node, SECONDS, timeout=200)
        wait_sim_time(node, SECONDS + 0.1, timeout=30, until=lambda: samples and samples[-1][0] >= SECONDS - 0.05)
        launcher.request_stop()
    assert not launcher.failed, launcher.log_text[-3000:]
    last = np.array([e for t, e in samples if t >= samples[-1][0] - WINDOW])
    assert len(last) > 20, f"{len(last)} joint states in the last {WINDOW} s"
    return last.mean(axis=0), float(np.linalg.norm(last.std(axis=0)))


def within_prediction(offset: np.ndarray, scatter: float, predicted: np.ndarray) -> tuple[bool, str]:
    tolerance = RENDER_BIAS + PLANT + 3 * scatter
    gap = np.linalg.norm(offset - predicted)
    return gap < tolerance, (f"rest offset {np.round(offset * 1000, 3)} mm, predicted "
                             f"{np.round(predicted * 1000, 3)} mm: {gap * 1000:.3f} mm apart, tolerance "
                             f"{tolerance * 1000:.3f} mm")


def test_without_gravity_compensation_stiff_pbvs_sags_where_its_force_balances_the_weight(tmp_path, monkeypatch):
    o = {**STIFF, "control.gravity_compensation": False}
    predicted = equilibrium(SCENARIO, "pbvs", **o)  # 11 mm, nearly all down z_e
    assert np.linalg.norm(predicted) > 10 * (RENDER_BIAS + PLANT)  # a sag the graph's bias could not hide
    ok, text = within_prediction(*rest_offset(tmp_path, monkeypatch, o), predicted)
    assert ok, text


def test_with_the_identified_load_and_the_calibration_pbvs_rests_where_the_calibration_error_predicts(
        tmp_path, monkeypatch):
    """The same stiff PD with gravity compensation by robot.gravity_load of the calibration file, and the
    grasp given on the platform: no sag is left (11 mm above), and the calibration's 0.42 deg leaves the
    predicted 1.8 mm aside, within the gripper's reach."""
    o = {**STIFF, "control.gravity_compensation": True, **grasp_on_platform(R_CAL)}
    predicted = equilibrium(SCENARIO, "pbvs", **o)
    offset, scatter = rest_offset(tmp_path, monkeypatch, o)
    ok, text = within_prediction(offset, scatter, predicted)
    assert ok, text
    assert np.linalg.norm(offset) < REACH, text


def test_pbvs_with_r_e_c_2_deg_off_about_y_c_misses_the_grasp_by_the_predicted_amount(tmp_path, monkeypatch):
    """The configured gains, as bench_icaro_experiments runs the mounting finding: 8.7 mm aside, along x_e,
    out of the gripper's reach."""
    R = Rotation.from_euler("y", 2.0, degrees=True).as_matrix() @ SCENARIO.R_e_c_true
    o = grasp_on_platform(R)
    predicted = equilibrium(SCENARIO, "pbvs", **o)
    offset, scatter = rest_offset(tmp_path, monkeypatch, o)
    ok, text = within_prediction(offset, scatter, predicted)
    assert ok, text
    assert np.linalg.norm(offset) > REACH, text
