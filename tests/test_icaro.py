"""I.Ca.Ro. (seed 002): the translating robot's model, R_e^c from axis moves (eq. 1), t_B (eq. 5), the
interaction matrix of eq. 6 and both visual PD laws with gravity compensation, closed loop on the lumped
dynamics (vs_sim.icaro_loop)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vs_control.icaro import (ImagePD, IcaroRobot, PositionPD, nearest_rotation, rotation_from_axis_moves,
                              translation_interaction_matrix)
from vs_perception.pose import square_centre, target_pose
from vs_sim.icaro_loop import FirFilter, IcaroScenario, simulate

SCENARIO = IcaroScenario.load()  # config/icaro.yaml + config/icaro_sim.yaml
ROBOT = SCENARIO.robot
RNG = np.random.default_rng(5)


def _angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return float(np.degrees(Rotation.from_matrix(Ra.T @ Rb).magnitude()))


def test_the_slideways_are_orthogonal_and_equally_inclined_and_kinematics_invert():
    J = ROBOT.J
    assert np.allclose(J @ J.T, np.eye(3), atol=1e-8) and np.linalg.det(J) > 0
    assert np.allclose(np.degrees(np.arccos(J[:, 2])), 54.7356, atol=1e-3), "each slideway 54.7 deg off the vertical"
    q = np.array([0.2, 0.3, 0.25])
    assert np.allclose(ROBOT.joints(ROBOT.position(q)), q)
    with pytest.raises(ValueError, match="out of stroke"):
        ROBOT.joints(ROBOT.position([0.2, 0.7, 0.25]))
    with pytest.raises(ValueError, match="not a rotation"):
        replace(ROBOT, J=np.diag([1.0, 1.0, 2.0]))


def test_gravity_load_is_the_gradient_of_the_potential_and_holds_the_robot_still():
    def potential(q):
        # platform at p = J^T q, carriage i at q_i along its slideway (row i of J in F_e); z_e is down
        heights = np.concatenate(([ROBOT.position(q)[2]], ROBOT.J[:, 2] * q))
        masses = np.concatenate(([ROBOT.platform_mass], ROBOT.carriage_masses))
        return -9.81 * masses @ heights

    q, h = np.array([0.2, 0.3, 0.25]), 1e-6
    numeric = np.array([(potential(q + h * e) - potential(q - h * e)) / (2 * h) for e in np.eye(3)])
    assert np.allclose(ROBOT.gravity(q), numeric, rtol=1e-6)
    assert np.allclose(ROBOT.acceleration(q, np.zeros(3), ROBOT.gravity(q)), 0.0)
    assert np.all(ROBOT.acceleration(q, np.zeros(3), np.zeros(3)) @ ROBOT.J[:, 2] > 0), "unpowered, it falls"


def test_camera_rotation_from_axis_moves_recovers_the_mounting_from_noisy_p4p():
    """Eq. 1 then the orthonormal fit: the platform moves 10 mm along x_e, y_e, z_e, P4P sees the target shift."""
    true = SCENARIO.R_e_c_true
    cam, obj = SCENARIO.camera, SCENARIO.object_points
    q0 = SCENARIO.goal_q()
    moves = 0.01 * np.eye(3)

    def seen(q):
        uv = cam.project(SCENARIO.points_in_camera(q)) + RNG.normal(0, 0.15, (4, 2))
        return square_centre(target_pose(uv, cam, obj), SCENARIO.side)

    shifts = np.array([seen(ROBOT.joints(ROBOT.position(q0) + d)) - seen(q0) for d in moves])
    raw, R = rotation_from_axis_moves(moves, shifts)
    assert np.abs(raw @ raw.T - np.eye(3)).max() > 1e-4, "noise leaves eq. 1's matrix non-orthonormal"
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.linalg.det(R) > 0
    assert _angle_deg(R, true) < 0.5, f"off by {_angle_deg(R, true):.2f} deg"
    assert np.allclose(raw[:, 2], -shifts[2] / 0.01), "for axis moves the fit is eq. 1 itself"
    with pytest.raises(ValueError, match="span"):
        rotation_from_axis_moves([[0.01, 0, 0], [0.02, 0, 0], [0, 0.01, 0]], shifts)
    assert np.allclose(nearest_rotation(true + 1e-3 * RNG.normal(size=(3, 3))), true, atol=3e-3)


def test_target_centre_of_eq5_is_the_middle_of_the_four_circles():
    P = SCENARIO.points_in_camera(SCENARIO.q0)
    T = target_pose(SCENARIO.camera.project(P), SCENARIO.camera, SCENARIO.object_points)
    assert np.allclose(square_centre(T, SCENARIO.side), P.mean(axis=0), atol=1e-6)


def test_eq6_interaction_matrix_matches_finite_differences_of_a_translating_camera():
    P = SCENARIO.points_in_camera(SCENARIO.q0)
    L = translation_interaction_matrix(P[:, :2] / P[:, 2:], P[:, 2])
    h = 1e-6
    for k in range(3):
        d = h * np.eye(3)[k]  # the camera moves by d in F_c: the points by -d
        plus, minus = P - d, P + d
        numeric = ((plus[:, :2] / plus[:, 2:]) - (minus[:, :2] / minus[:, 2:])).ravel() / (2 * h)
        assert np.allclose(L[:, k], numeric, rtol=1e-6, atol=1e-9)


def test_fir_filter_passes_a_constant_and_cuts_the_camera_noise():
    fir = FirFilter(7, 6.0, 30.0)
    assert np.allclose([fir(np.array([2.0, -1.0])) for _ in range(3)][-1], [2.0, -1.0])
    fir.reset()
    noise = RNG.normal(size=(3000, 1))
    out = np.array([fir(x) for x in noise])
    assert out[10:].std() < 0.75 * noise.std()
    with pytest.raises(ValueError, match="odd"):
        FirFilter(6, 6.0, 30.0)


@pytest.mark.parametrize("law", ["pbvs", "ibvs"])
def test_both_laws_reach_the_grasp_pose_through_the_dynamics(law):
    """From 0.36 m above and 13 mm aside to the grasp 0.25 m above, with the calibrated (not true) R_e^c."""
    run = simulate(SCENARIO, law, duration=4.0)
    assert run.frames_lost == 0
    error = np.linalg.norm(ROBOT.position(run.q[-1]) - ROBOT.position(SCENARIO.goal_q()))
    assert error < 0.001, f"{law}: {error * 1000:.2f} mm from the grasp pose after 4 s"
    assert np.abs(run.tau).max() <= ROBOT.force_max.max()


def test_without_gravity_compensation_the_pd_sags_by_its_weight_over_kp():
    """Must not reach the goal: the PD alone balances gravity with a position error of weight / K_P.

    A light platform (0.9 kg in all) keeps the sag small enough for the target to stay in view; the
    real one (30 kg) would sag 0.44 m at these gains, which is why the seed compensates gravity.
    """
    light = replace(SCENARIO, robot=replace(ROBOT, platform_mass=0.6, carriage_masses=[0.1, 0.1, 0.1]))
    run = simulate(light, "pbvs", duration=4.0, **{"control.gravity_compensation": False})
    assert run.frames_lost == 0
    sag = ROBOT.position(run.q[-1]) - ROBOT.position(SCENARIO.goal_q())
    weight = -ROBOT.J.T @ light.robot.gravity()  # the load gravity puts on the platform, F_e (down: +z_e)
    expected = np.linalg.norm(weight) / SCENARIO.params["control.pbvs.kp"][2]
    assert abs(np.linalg.norm(sag) - expected) < 0.1 * expected, f"sagged {sag * 1000} mm, expected {expected * 1000:.1f}"
    assert sag[2] > 0.95 * expected, "the sag is not downwards"


def test_a_camera_rotation_wrong_by_more_than_a_quarter_turn_does_not_converge():
    """Section 5: a wrong R_e^c turns the force; beyond 90 deg about the optical axis the loop runs away,
    the target leaves the view and the robot holds still instead of driving blind."""
    wrong = (Rotation.from_euler("z", 120, degrees=True).as_matrix() @ SCENARIO.R_e_c).ravel().tolist()
    run = simulate(SCENARIO, "pbvs", duration=4.0, **{"camera.R_e_c": wrong})
    assert run.frames_lost > 0
    tail = np.array(run.q[-300:])
    assert np.ptp(tail, axis=0).max() < 1e-4, "the robot did not stop once the target was lost"
    error = np.linalg.norm(ROBOT.position(run.q[-1]) - ROBOT.position(SCENARIO.goal_q()))
    assert error > 0.01


def test_laws_refuse_bad_gains_and_inputs():
    with pytest.raises(ValueError, match="positive"):
        PositionPD(ROBOT, np.eye(3), [0, 0, 0.25], [400, -1, 400], 120)
    with pytest.raises(ValueError, match="mapping"):
        ImagePD(ROBOT, np.eye(3), np.zeros((4, 2)), 0.25, 400, 120, mapping="inverse")
    with pytest.raises(ValueError, match="expected 4 points"):
        ImagePD(ROBOT, np.eye(3), np.zeros((4, 2)), 0.25, 400, 120).torque(np.zeros((3, 2)), np.zeros(3))
    with pytest.raises(ValueError, match="not a rotation"):
        PositionPD(ROBOT, np.eye(3) * 2, [0, 0, 0.25], 400, 120)
    with pytest.raises(ValueError, match="missing"):
        IcaroRobot.from_params({})


def test_eq8_as_printed_is_stiff_sideways_and_soft_in_depth_and_the_pseudo_inverse_is_not():
    """ImagePD's docstring: with L^T the loop's stiffness L^T K L along the optical axis is ~1/300 of the
    lateral one for this target and lens; with L^+ (eq. 7) it is K in every direction."""
    s_d, z_d = SCENARIO.desired_features()
    kp = SCENARIO.params["control.ibvs.kp"]
    stiffness = {m: ImagePD(ROBOT, np.eye(3), s_d, z_d, kp, 1.0, mapping=m) for m in ("transpose", "pinv")}
    K_t = stiffness["transpose"].M @ (kp * stiffness["transpose"].L)
    K_p = stiffness["pinv"].M @ (kp * stiffness["pinv"].L)
    w = np.linalg.eigvalsh(0.5 * (K_t + K_t.T))
    assert w.min() / w.max() < 1 / 100, w
    assert np.allclose(K_p, kp * np.eye(3))
    slow = simulate(SCENARIO, "ibvs", duration=4.0, **{"control.ibvs.mapping": "transpose",
                                                       "control.ibvs.kp": kp / w.max() * kp})
    error = np.linalg.norm(ROBOT.position(slow.q[-1]) - ROBOT.position(SCENARIO.goal_q()))
    assert error > 0.01, f"L^T with the lateral stiffness of the L^+ loop still got within {error * 1000:.1f} mm"


def test_an_identified_gravity_load_replaces_the_models_in_the_laws_but_not_in_the_dynamics():
    """robot.gravity_load (a calibration file's, vs_control.icaro_calibration) is what the laws compensate;
    the lumped dynamics keep the model's masses, which are the plant's."""
    load = ROBOT.model_gravity() * 1.1
    identified = replace(ROBOT, gravity_load=load)
    assert np.allclose(identified.gravity(), load) and np.allclose(identified.model_gravity(), ROBOT.gravity())
    assert np.allclose(identified.acceleration(SCENARIO.q0, np.zeros(3), ROBOT.gravity()), 0.0)
    pd = PositionPD(identified, SCENARIO.R_e_c, [0, 0, 0.25], 400.0, 120.0)
    assert np.allclose(pd.torque([0, 0, 0.25], np.zeros(3)), load)
    params = {k: v for k, v in SCENARIO.params.items() if k.startswith("robot.")}
    assert np.allclose(IcaroRobot.from_params({**params, "robot.gravity_load": load.tolist()}).gravity(), load)
    for model in ([], [float("nan")] * 3):
        assert IcaroRobot.from_params({**params, "robot.gravity_load": model}).gravity_load is None
    for bad in ([1.0, 2.0], [0.0, float("inf"), 0.0], [0.0, 0.0, -700.0]):
        with pytest.raises(ValueError, match="gravity_load must be 3 finite forces"):
            IcaroRobot.from_params({**params, "robot.gravity_load": bad})
