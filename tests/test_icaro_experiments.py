"""The seed's findings (seed 002, section 5) as closed-loop runs of the lumped I.Ca.Ro. loop (vs_sim.icaro_loop):
a wrong R_e^c makes PBVS miss the grasp and not IBVS, the PD alone sags by the weight over its stiffness,
and vision latency past the loop's delay margin destabilises it. bench/bench_icaro_experiments.py
measures the same in full, with the pybullet plant beside it."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vs_sim.icaro_loop import IcaroScenario, equilibrium, grasp_errors, settling_time, simulate

SCENARIO = IcaroScenario.load()  # config/icaro.yaml + config/icaro_sim.yaml
ROBOT = SCENARIO.robot
WEIGHT = np.linalg.norm(ROBOT.J.T @ ROBOT.gravity())  # N on the platform, F_e (18 kg in every direction)


def mounted(axis: str, degrees: float) -> tuple[np.ndarray, dict]:
    """R_e^c off the true mounting by ``degrees`` about the camera's ``axis``; PBVS's t_d through it."""
    R = Rotation.from_euler(axis, degrees, degrees=True).as_matrix() @ SCENARIO.R_e_c_true
    return R, {"camera.R_e_c": R.ravel().tolist(), "control.t_d": SCENARIO.t_d_through(R).tolist()}


def stiff(law: str, kp: float) -> dict:
    """K_P with K_D = 0.3 s x K_P: at the configured 400 N/m the sag (0.44 m) would take the target out of view."""
    k = (lambda v: [v] * 3) if law == "pbvs" else float
    return {f"control.{law}.kp": k(kp), f"control.{law}.kd": k(0.3 * kp)}


def test_pbvs_misses_the_grasp_by_the_r_e_c_error_times_the_lever_and_ibvs_does_not():
    """The grasp is given on the platform; PBVS's t_d reaches F_c through the calibrated R_e^c, so it servoes
    to (I - R_true^T R_e^c) ^e t off the grasp: 4.4 mm per degree of tilt at 0.25 m, none for a turn about
    the optical axis (the lever lies along it). IBVS's s_d was read at the goal and needs no R_e^c."""
    lever = SCENARIO.R_e_c_true.T @ np.asarray(SCENARIO.params["control.t_d"])  # camera to target, F_e
    misses = []
    for degrees in (0.0, 1.0, 2.0):
        R, o = mounted("y", degrees)
        run = simulate(SCENARIO, "pbvs", 4.0, **o)
        assert run.frames_lost == 0
        miss = grasp_errors(SCENARIO, run)[-1]
        expected = lever - SCENARIO.R_e_c_true.T @ R @ lever
        assert np.linalg.norm(miss - expected) < 0.05 * np.linalg.norm(expected) + 2e-4, (degrees, miss, expected)
        misses.append(np.linalg.norm(miss))
    assert misses[0] < 2e-4, "calibrated, PBVS reaches the grasp"
    assert misses[1] > 0.004 and misses[2] > 1.9 * misses[1], f"PBVS misses {np.round(misses, 4)} m"
    _, about_axis = mounted("z", 2.0)
    assert np.linalg.norm(grasp_errors(SCENARIO, simulate(SCENARIO, "pbvs", 4.0, **about_axis))[-1]) < 2e-4
    for axis in ("y", "x"):
        _, o = mounted(axis, 2.0)
        run = simulate(SCENARIO, "ibvs", 4.0, **o)
        assert np.linalg.norm(grasp_errors(SCENARIO, run)[-1]) < 2e-4, f"IBVS with R_e^c 2 deg off about {axis}_c"


@pytest.mark.parametrize("law,fraction", [("pbvs", 0.03), ("ibvs", 0.08)])
def test_without_gravity_compensation_the_pd_sags_by_weight_over_stiffness_and_with_it_not(law, fraction):
    """At rest the PD alone holds the weight with a position error: weight / K_P down z_e. IBVS's image-plane
    stiffness grows as the camera comes closer (its features go as 1/Z), so it sags a little less than the
    linear figure (4 % at 11 mm), and as much as its own static balance says."""
    kp = 16000.0
    o = {**stiff(law, kp), "control.gravity_compensation": False}
    run = simulate(SCENARIO, law, 4.0, **o)
    assert run.frames_lost == 0
    sag = grasp_errors(SCENARIO, run)[-1]
    assert abs(np.linalg.norm(sag) - WEIGHT / kp) < fraction * WEIGHT / kp, f"sagged {sag * 1000} mm"
    assert sag[2] > 0.99 * np.linalg.norm(sag), "the sag is not downwards"
    balance = equilibrium(SCENARIO, law, **o)
    assert np.linalg.norm(sag - balance) < 0.01 * np.linalg.norm(balance), (sag, balance)
    compensated = simulate(SCENARIO, law, 4.0, **{**o, "control.gravity_compensation": True})
    assert np.linalg.norm(grasp_errors(SCENARIO, compensated)[-1]) < 1e-4, "with compensation the sag vanishes"


def test_a_latency_past_the_delay_margin_makes_the_loop_oscillate_and_one_inside_it_does_not():
    """A noise-free 5 mm step off the grasp: the linearised loop (K_P e^-sT over m s^2 + (K_D + f) s, T with
    the FIR's 0.1 s group delay and half a frame) loses its phase margin at about 0.43 s of latency
    (bench_icaro_experiments: stable at 0.40 s, growing at 0.45 s). At 0.2 s it settles; at 0.5 s the
    error ends larger than the step it started from, for both laws (the same loop near the goal)."""
    step = np.array([0.003, -0.003, 0.003])
    near = replace(SCENARIO, q0=ROBOT.joints(ROBOT.position(SCENARIO.goal_q()) + step))
    inside = simulate(near, "pbvs", 8.0, seed=None, **{"camera.latency": 0.2})
    assert np.linalg.norm(grasp_errors(near, inside)[-1]) < 1e-4
    for law in ("pbvs", "ibvs"):
        past = simulate(near, law, 8.0, seed=None, **{"camera.latency": 0.5})
        err = np.linalg.norm(grasp_errors(near, past), axis=1)
        assert err[-2000:].max() > 1.5 * np.linalg.norm(step), f"{law}: {err[-2000:].max() * 1000:.2f} mm"
        assert err[-2000:].max() > err[-4000:-2000].max(), f"{law}: the oscillation does not grow"


def test_on_the_approach_latency_takes_pbvs_past_the_view_before_ibvs():
    """From 0.36 m above: PBVS overshoots in depth more than IBVS (whose constant L^+ under-reads the far
    error), and at 0.1 s of latency the overshoot takes the target, which fills most of the image at the
    grasp, out of view: PBVS holds off the grasp, IBVS settles, later than at the configured 33 ms."""
    pbvs = simulate(SCENARIO, "pbvs", 5.0, **{"camera.latency": 0.1})
    assert pbvs.frames_lost > 0 and np.linalg.norm(grasp_errors(SCENARIO, pbvs)[-1]) > 0.01
    settle = {}
    for latency in (0.033, 0.1):
        run = simulate(SCENARIO, "ibvs", 5.0, **{"camera.latency": latency})
        assert run.frames_lost == 0
        settle[latency] = settling_time(run, grasp_errors(SCENARIO, run))
    assert settle[0.033] is not None and settle[0.1] is not None and settle[0.1] > settle[0.033] + 0.5, settle


def test_the_fir_filter_cuts_the_torque_noise_at_rest_and_costs_overshoot():
    """Without the filter the camera noise reaches the forces unsmoothed; the 7-tap filter's 0.1 s group
    delay is what makes the approach overshoot."""
    start = ROBOT.position(SCENARIO.q0) - ROBOT.position(SCENARIO.goal_q())
    noise, overshoot = {}, {}
    for taps in (1, 7):
        run = simulate(SCENARIO, "ibvs", 4.0, **{"control.fir.taps": taps})
        errors = grasp_errors(SCENARIO, run)
        assert settling_time(run, errors) < 3.0
        noise[taps] = np.array(run.tau[-1000:]).std(axis=0).mean()
        overshoot[taps] = -(errors @ start / np.linalg.norm(start)).min()
    assert noise[1] > 1.5 * noise[7], noise
    assert overshoot[7] > 3 * max(overshoot[1], 1e-4), overshoot
