"""I.Ca.Ro. calibration (seed 002, section 2.3): R_e^c from axis moves (eq. 1) made a rotation, and the gravity
load identified at rest in several poses (vs_control.icaro_calibration), on synthetic data with a known truth;
the file the controller loads; and the procedure through the graph (config/launch/icaro_calibrate_sim.launch.yaml:
simulator, cvs, p4p_pose, icaro_driver, icaro_calibrator), judged against the simulator's truth."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from vs_common.config_files import config_dir
from vs_control.icaro_calibration import (CalibrationError, CalibrationRun, CalibrationSettings, PoseSample,
                                          RestWindow, fit_gravity, fit_rotation, rest_sample, rotation_angle_deg)
from vs_control.icaro_calibrator_node import PARAMETERS
from vs_control.icaro_torque_loop import TorqueLoop
from vs_perception.pose import square_centre, target_pose
from vs_runtime.rosargs import load_params_file
from vs_sim.icaro_loop import IcaroScenario

SCENARIO = IcaroScenario.load()
ROBOT = SCENARIO.robot
TRUE_R = SCENARIO.R_e_c_true  # (1.5, -2, 3) deg off the nominal mounting: 3.9 deg
# the node's defaults: what the graph runs
SETTINGS = CalibrationSettings(np.reshape(PARAMETERS["calibration.moves"], (-1, 3)),
                               *(PARAMETERS[f"calibration.{k}"] for k in (
                                   "kp", "ki", "kd", "speed", "position_tolerance", "velocity_tolerance",
                                   "force_tolerance", "settle", "window", "pose_timeout")))
FRAME = 1.0 / 30.0


def _p4p(rng, q) -> np.ndarray:
    """t_B as p4p_pose gives it: the true projections with the scene's 0.15 px of centroid noise, P4P, eq. 5."""
    uv = SCENARIO.camera.project(SCENARIO.points_in_camera(q)) + rng.normal(0, 0.15, (4, 2))
    return square_centre(target_pose(uv, SCENARIO.camera, SCENARIO.object_points), SCENARIO.side)


def _run(plant, delay_frames: int = 0, braked: bool = False, seed: int = 3, duration: float = 30.0):
    """The procedure at the camera rate on the lumped dynamics at 1 kHz (forces held between frames, applied
    ``delay_frames`` late), as the graph runs it; the run and the worst drop of the platform at the start."""
    run = CalibrationRun(ROBOT, SETTINGS, ROBOT.model_gravity())
    rng = np.random.default_rng(seed)
    q, q_dot, tau, pending = SCENARIO.q0.astype(float), np.zeros(3), np.zeros(3), []
    drop, dt = 0.0, 1e-3
    for k in range(int(duration / dt)):
        t = k * dt
        if k % round(FRAME / dt) == 0:
            applied = np.zeros(3) if braked else tau
            pending.append(run.step(t, q, q_dot, applied, _p4p(rng, q)))
            if len(pending) > delay_frames:
                tau = pending.pop(0)
            if run.done:
                return run, drop
        if not braked:
            q_dot = q_dot + plant.acceleration(q, q_dot, tau) * dt
            q = q + q_dot * dt
        if run.pose == 0:
            drop = max(drop, float(np.abs(q - SCENARIO.q0).max()))
    raise AssertionError(f"not done in {duration} s: pose {run.pose}")


@pytest.mark.parametrize("delay_frames", [0, 1])
def test_the_procedure_recovers_the_mounting_and_the_plants_own_load_not_the_models(delay_frames):
    """The plant's platform is 2 kg heavier than the model says: the load found is the plant's, within 0.05 %,
    whatever the integral started from; R_e^c within 0.5 deg of the truth (eq. 1 made a rotation), with the
    command applied on the frame (the graph in lockstep) or a frame late."""
    plant = replace(ROBOT, platform_mass=ROBOT.platform_mass + 2.0)
    run, drop = _run(plant, delay_frames)
    result = run.result()
    error = result.angle_error_deg(TRUE_R)
    assert error < 0.5, f"R_e^c {error:.3f} deg from the truth"
    assert rotation_angle_deg(result.rotation.R_e_c, np.eye(3)) > 3.5, "the mounting's 3.9 deg were found"
    g = result.gravity
    assert np.allclose(g.load, plant.model_gravity(), rtol=5e-4), (g.load, plant.model_gravity())
    assert np.all(np.abs(g.load - ROBOT.model_gravity()) > 10.0), "2 kg more show as 11 N per carriage"
    assert np.abs(g.residuals).max() < 0.1, g.residuals  # a constant load: the residuals are the noise
    assert np.allclose(g.effective_mass, 20.0, rtol=5e-4)
    assert len(result.samples) == 5 and result.duration < 15.0
    assert drop < 0.02, f"the platform dropped {drop * 1000:.1f} mm when the brakes let go"


def test_a_braked_robot_never_passes_for_a_load_measured_at_rest():
    """Held by its brakes, the robot is still but applies nothing of what was commanded: no sample, and once the
    pose's time is out a clear error."""
    with pytest.raises(CalibrationError, match=r"pose 0 not at rest after 6 s.*applying \[0.0, 0.0, 0.0\] N"):
        _run(ROBOT, braked=True, duration=10.0)


def test_gravity_fit_is_the_constant_the_model_implies_and_its_residuals_show_a_pose_dependence():
    rng = np.random.default_rng(1)
    q = SCENARIO.q0 + rng.uniform(-0.05, 0.05, (6, 3))
    held = ROBOT.model_gravity() + rng.normal(0, 0.01, (6, 3))
    fit = fit_gravity(ROBOT, q, held)
    assert np.allclose(fit.load, ROBOT.model_gravity(), atol=0.02) and np.abs(fit.residuals).max() < 0.05
    assert np.allclose(fit.relative_error, 0.0, atol=2e-4) and np.allclose(fit.model, ROBOT.model_gravity())
    # a load that changes with the pose (say, the legs' rotation, which the model leaves out): 40 N/m
    tilted = held + 40.0 * (q - q.mean(axis=0))
    fit = fit_gravity(ROBOT, q, tilted)
    assert np.allclose(fit.residuals, 40.0 * (q - q.mean(axis=0)), atol=0.05)
    assert np.abs(fit.residuals).max() > 1.0
    with pytest.raises(CalibrationError, match="at least 3 poses"):
        fit_gravity(ROBOT, q[:2], held[:2])
    with pytest.raises(CalibrationError, match="finite"):
        fit_gravity(ROBOT, q, np.where(np.eye(6, 3, dtype=bool), np.nan, held))


def _sample(q, t_B) -> PoseSample:
    return PoseSample(np.asarray(q, float), ROBOT.model_gravity(), np.zeros(3), 0.0, np.asarray(t_B, float),
                      np.zeros(3), 10)


def test_degenerate_input_is_refused_with_its_reason():
    base = _sample(SCENARIO.q0, [0.0, -0.015, 0.36])
    # moves that do not span the three axes of F_e: x twice and y, no z
    along = [ROBOT.joints(ROBOT.position(SCENARIO.q0) + d) for d in ([-0.015, 0, 0], [-0.01, 0, 0], [0, -0.015, 0])]
    with pytest.raises(CalibrationError, match="span the three axes"):
        fit_rotation(ROBOT, base, [_sample(q, [0.0, -0.015, 0.36]) for q in along])
    with pytest.raises(ValueError, match="span F_e"):
        CalibrationRun(ROBOT, replace(SETTINGS, moves=np.array([[0.01, 0, 0], [0.02, 0, 0], [0, 0.01, 0]])))
    with pytest.raises(ValueError, match="out of stroke"):  # before anything moves
        CalibrationRun(ROBOT, replace(SETTINGS, moves=np.diag([0.0, 0.0, 1.0]) + np.diag([0.01, 0.01, 0.0]))).step(
            0.0, SCENARIO.q0, np.zeros(3), np.zeros(3), None)
    window = RestWindow()
    for i in range(9):
        window.add(SCENARIO.q0, np.array([0.0, 0.002 if i == 4 else 0.0, 0.0]), ROBOT.model_gravity(),
                   np.array([0.0, -0.015, 0.36]))
    with pytest.raises(CalibrationError, match=r"not at rest: a carriage moved at 2.00 mm/s"):
        rest_sample(window, SETTINGS.velocity_tolerance)
    window.q_dot = [np.zeros(3)] * len(window)
    assert rest_sample(window, SETTINGS.velocity_tolerance).frames == 9
    window.t_B[3] = None
    with pytest.raises(CalibrationError, match="pattern was lost in 1 of the 9 frames"):
        rest_sample(window, SETTINGS.velocity_tolerance)


def test_a_pattern_lost_at_a_pose_ends_the_procedure_with_the_reason():
    run = CalibrationRun(ROBOT, SETTINGS, ROBOT.model_gravity())
    q, force = SCENARIO.q0, run.step(0.0, SCENARIO.q0, np.zeros(3), np.zeros(3), None)
    with pytest.raises(CalibrationError, match="pattern was lost"):
        for k in range(1, 60):  # the robot still, the drives applying what was commanded, the target never seen
            force = run.step(k * FRAME, q, np.zeros(3), force, None)


def _controller_params(calibration) -> dict:
    """What icaro_controller declares, config/icaro.yaml then config/icaro_sim.yaml, then the calibration file."""
    fq = "/icaro/icaro_controller"
    return {**load_params_file(config_dir() / "icaro.yaml", fq),
            **load_params_file(config_dir() / "icaro_sim.yaml", fq), "vision.delay": 0.0,
            **load_params_file(calibration, fq)}


def test_the_controller_loads_the_file_and_refuses_one_whose_r_e_c_is_no_rotation(tmp_path):
    run, _ = _run(ROBOT)
    result = run.result()
    path = tmp_path / "icaro_calibration.yaml"
    path.write_text(result.to_yaml("a synthetic run", TRUE_R))
    text = path.read_text()
    assert "against the simulator's truth" in text and "per-pose residuals" in text and text.startswith("# I.Ca.Ro.")
    for law in ("pbvs", "ibvs"):
        loop = TorqueLoop.from_params(_controller_params(path), law)
        assert np.allclose(loop.controller.R_e_c, result.rotation.R_e_c, atol=1e-12)
        assert np.allclose(loop.robot.gravity(), result.gravity.load, atol=1e-9)
        assert np.allclose(loop.robot.model_gravity(), ROBOT.model_gravity())
    # the identified load is what the law compensates: with it, the PD holds the platform at t_d
    loop = TorqueLoop.from_params(_controller_params(path), "pbvs")
    assert np.allclose(loop.controller.torque(loop.controller.t_d, np.zeros(3)), result.gravity.load)
    # a hand-edited or truncated R_e^c
    bad = tmp_path / "bad.yaml"
    R = result.rotation.R_e_c * 1.01
    bad.write_text(text.replace(text[text.index("    camera.R_e_c:"):].splitlines()[0],
                                f"    camera.R_e_c: [{', '.join(map(str, R.ravel()))}]"))
    with pytest.raises(ValueError, match="camera.R_e_c is not a rotation"):
        TorqueLoop.from_params(_controller_params(bad), "pbvs")
    bad.write_text("/**:\n  ros__parameters:\n    robot.gravity_load: [-101.9, -101.9]\n")
    with pytest.raises(ValueError, match="gravity_load must be 3 finite forces"):
        TorqueLoop.from_params(_controller_params(bad), "pbvs")
    for model in ("[]", "[.nan, .nan, .nan]"):
        bad.write_text(f"/**:\n  ros__parameters:\n    robot.gravity_load: {model}\n")
        loop = TorqueLoop.from_params(_controller_params(bad), "pbvs")
        assert np.allclose(loop.robot.gravity(), ROBOT.model_gravity())


# the graph: measured 0.41 deg from the truth (the lateral moves are small, as the seed says, and P4P's depth
# errs by 0.2 mm across them) and the load within 0.011 % of the model's, which the simulated platform has
GRAPH_ANGLE_DEG = 0.75
GRAPH_LOAD_FRACTION = 0.005


@pytest.mark.graph
def test_calibration_through_the_graph_recovers_the_mounting_and_the_load(tmp_path, monkeypatch):
    from graph_helpers import private_env, spin_until
    from vs_tools.demo import graph_run

    for key, value in private_env().items():
        monkeypatch.setenv(key, value)
    output = tmp_path / "icaro_calibration.yaml"
    with graph_run("icaro_calibrate_sim", None, tmp_path / "launch.log", {"output": str(output)},
                   max_duration=600) as (launcher, node):
        # the calibrator ends the launch once it has written the file (or failed)
        def ended() -> bool:
            return any(label.endswith("icaro_calibrator") and proc.poll() is not None
                       for label, proc in launcher.procs.items())

        spin_until(node, ended, 550, "the calibrator's end", context=lambda: f"simulated {node.sim_time:.2f} s")
    assert output.exists(), launcher.log_text[-4000:]
    params = load_params_file(output, "/icaro/icaro_controller")
    R = np.reshape(params["camera.R_e_c"], (3, 3))
    error = rotation_angle_deg(R, TRUE_R)
    load = np.asarray(params["robot.gravity_load"])
    assert error < GRAPH_ANGLE_DEG, f"R_e^c {error:.3f} deg from the truth\n{output.read_text()}"
    assert np.allclose(load, ROBOT.model_gravity(), rtol=GRAPH_LOAD_FRACTION), output.read_text()
    assert f"against the simulator's truth: {error:.3f} deg" in output.read_text(), "the node saw the truth on /tf"
    assert "calibration failed" not in launcher.log_text, launcher.log_text[-4000:]
