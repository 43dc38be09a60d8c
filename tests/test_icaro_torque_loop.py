"""The I.Ca.Ro. torque loop (vs_control.icaro_torque_loop): its hold rules with their reasons, saturation, and
gravity compensation and brakes on the pybullet platform (vs_sim.icaro_scene)."""
from __future__ import annotations

import numpy as np
import pytest

from vs_control.icaro_torque_loop import E_STOP, LOST, NO_SAMPLE, TorqueLoop
from vs_perception.blobs import order_points
from vs_sim.icaro_loop import IcaroScenario
from vs_sim.icaro_scene import IcaroBody
from vs_sim.world import SimWorld

SCENARIO = IcaroScenario.load()
BASE = np.array([0.0, 0.0, 1.3])
ROBOT = SCENARIO.robot


def loop(law: str = "pbvs", delay: float = 0.033, **overrides) -> TorqueLoop:
    return TorqueLoop.from_params({**SCENARIO.params, "vision.delay": delay, **overrides}, law)


def test_holds_with_the_reason_until_a_sample_is_due_and_when_it_is_stale_lost_or_e_stopped():
    tl = loop()
    still = np.zeros(3)
    first = tl.step(0.0, SCENARIO.q0, still)
    assert (first.reason, first.brakes, first.torque.tolist()) == (NO_SAMPLE, True, [0.0, 0.0, 0.0])
    t_d = np.asarray(SCENARIO.params["control.t_d"])
    tl.vision(0.100, t_d + [0.0, 0.0, 0.01])
    assert tl.step(0.132, SCENARIO.q0, still).reason == NO_SAMPLE  # due at 0.133: the vision unit's delay
    servo = tl.step(0.133, SCENARIO.q0, still)
    assert servo.reason == "" and not servo.brakes and tl.stamp == pytest.approx(0.100)
    # 10 mm too far along z_c: pushed along the optical axis, on top of the gravity load
    assert np.allclose(ROBOT.J.T @ (servo.torque - ROBOT.gravity()), np.eye(3)[2] * 4.0, atol=0.2)
    stale = tl.step(0.201, SCENARIO.q0, still)
    assert stale.brakes and stale.reason == "vision sample 0.101 s old (limit 0.1 s)"
    tl.vision(0.200, t_d)
    tl.vision(0.150, t_d + [0.02, 0.02, 0.05])  # older than the last one taken: no news, not taken
    assert tl.step(0.240, SCENARIO.q0, still).reason == ""
    tl.vision(0.233, None)
    assert tl.step(0.266, SCENARIO.q0, still).reason == LOST
    tl.vision(0.266, t_d)
    assert tl.step(0.299, SCENARIO.q0, still).reason == ""
    tl.set_e_stop(True)
    held = tl.step(0.300, SCENARIO.q0, still)
    assert (held.reason, held.brakes, held.torque.tolist()) == (E_STOP, True, [0.0, 0.0, 0.0])
    tl.set_e_stop(False)
    assert tl.step(0.301, SCENARIO.q0, still).reason == ""
    for bad in ([0.0, 0.0], [0.0, np.nan, 0.25]):
        with pytest.raises(ValueError, match="takes 3 finite values"):
            tl.vision(0.4, bad)


def test_forces_saturate_per_carriage_at_the_drives_limit():
    tl = loop(delay=0.0, **{"control.pbvs.kp": [40000.0] * 3})
    tl.vision(0.0, [0.03, -0.03, 0.28])  # 30 mm off along each axis, in view: 1200 N each in F_c at 40000 N/m
    command = tl.step(0.0, SCENARIO.q0, np.zeros(3))
    # each carriage clipped on its own, the sign kept (scaling the vector down would drop the gravity hold)
    demand = ROBOT.gravity() + ROBOT.J @ SCENARIO.R_e_c.T @ (40000.0 * np.array([0.03, -0.03, 0.03]))
    assert command.saturated and np.all(np.abs(demand) > ROBOT.force_max)
    assert np.allclose(command.torque, np.sign(demand) * ROBOT.force_max)


def test_gravity_compensation_alone_holds_the_platform_still_and_the_brakes_hold_it_without_force():
    world = SimWorld(1e-3, "tiny")
    try:
        body = IcaroBody(world, ROBOT, BASE, SCENARIO.goal_q())
        tl = loop(delay=0.0)
        body.brake(True)  # no sample: the loop holds with zero force, the brakes carry the load
        for k in range(100):
            command = tl.step(k * 1e-3, *body.joint_state())
            body.brake(command.brakes)
            body.apply(command.torque)
            world.step()
        assert command.reason == NO_SAMPLE and np.abs(body.joint_state()[0] - SCENARIO.goal_q()).max() < 1e-5
        for k in range(100, 600):  # at the grasp the target is where t_d says: the PD adds nothing
            if k % 33 == 0:
                tl.vision(k * 1e-3, SCENARIO.points_in_camera(body.joint_state()[0]).mean(axis=0))
            command = tl.step(k * 1e-3, *body.joint_state())
            body.brake(command.brakes)
            body.apply(command.torque)
            world.step()
        assert command.reason == "" and not body.braked
        assert np.allclose(command.torque, ROBOT.gravity(), atol=1.0)
        assert np.abs(body.joint_state()[0] - SCENARIO.goal_q()).max() < 1e-4
    finally:
        world.close()


def test_ibvs_goal_in_the_config_is_what_the_camera_reads_at_the_grasp_in_the_vision_unit_s_order():
    s_d, z_d = SCENARIO.desired_features()
    pixels = SCENARIO.camera.project(np.column_stack([s_d, np.ones(4)]))
    order = [int(np.argmin(np.linalg.norm(pixels - p, axis=1))) for p in order_points(pixels)]
    taught = np.asarray(SCENARIO.params["control.ibvs.s_d"]).reshape(-1, 2)
    assert np.abs(taught - pixels[order]).max() < 0.01
    assert np.abs(np.asarray(SCENARIO.params["control.ibvs.z_d"]) - z_d[order]).max() < 1e-4
    tl = loop("ibvs", delay=0.0)
    tl.vision(0.0, taught)  # at the goal, at rest: gravity only
    assert np.allclose(tl.step(0.0, SCENARIO.goal_q(), np.zeros(3)).torque, ROBOT.gravity(), atol=1.0)
    with pytest.raises(ValueError, match="ibvs takes 8"):
        tl.vision(0.1, taught[:3])


def _run(world, body, tl, t0: float, steps: int, on_step=None) -> float:
    """The loop closed through the pybullet platform for ``steps`` 1 ms steps from ``t0``; the top speed (m/s)."""
    top = 0.0
    for k in range(steps):
        t = t0 + k * 1e-3
        command = tl.step(t, *body.joint_state())
        body.brake(command.brakes)
        body.apply(command.torque)
        world.step()
        top = max(top, float(np.linalg.norm(ROBOT.J.T @ body.joint_state()[1])))
        if on_step:
            on_step(t, command)
    return top


def test_move_mode_reaches_its_goal_at_a_bounded_speed_without_vision_and_refuses_goals_out_of_stroke():
    world = SimWorld(1e-3, "tiny")
    try:
        body = IcaroBody(world, ROBOT, BASE, SCENARIO.goal_q())
        tl = loop(delay=0.0)
        start = ROBOT.position(SCENARIO.goal_q())
        goal = start + [0.06, -0.04, -0.08]  # 0.108 m: 1.08 s at move.speed
        tl.set_move(goal)
        assert tl.mode == "move" and tl.hold_reason(0.0) == ""  # no vision sample has come, and none is needed
        top = _run(world, body, tl, 0.0, 2500)
        p = ROBOT.position(body.joint_state()[0])
        assert np.linalg.norm(p - goal) < 1e-4, (p - goal) * 1000
        # the reference runs at move.speed; the PD follows it within a few per cent
        assert 0.09 < top < 1.1 * float(SCENARIO.params["move.speed"]), top
        with pytest.raises(ValueError, match="out of stroke"):
            tl.set_move(start + [0.0, 0.0, 1.0])
        with pytest.raises(ValueError, match="3 finite"):
            tl.set_move([0.0, np.nan, 0.5])
        assert tl.mode == "move" and np.allclose(tl.move.goal, goal)  # the mode and goal kept
        tl.set_move(None)  # servoing again: the vision rules are back
        assert tl.step(2.5, *body.joint_state()).reason == NO_SAMPLE
    finally:
        world.close()


def test_a_move_stops_on_the_e_stop_and_goes_on_from_where_it_stands_after_the_release():
    world = SimWorld(1e-3, "tiny")
    try:
        body = IcaroBody(world, ROBOT, BASE, SCENARIO.goal_q())
        tl = loop(delay=0.0)
        goal = ROBOT.position(SCENARIO.goal_q()) + [0.0, 0.0, -0.1]
        tl.set_move(goal)
        _run(world, body, tl, 0.0, 400)  # under way at full speed
        tl.set_e_stop(True)
        held: list = []
        _run(world, body, tl, 0.4, 300, lambda t, c: held.append(c))
        assert all(c.reason == E_STOP and c.brakes and not np.any(c.torque) for c in held)
        q_held = body.joint_state()[0]
        _run(world, body, tl, 0.7, 200)
        assert np.abs(body.joint_state()[0] - q_held).max() < 1e-6, "the platform moved under the e-stop"
        tl.set_e_stop(False)
        # the reference starts where the platform stands: no jump towards where it would have been
        top = _run(world, body, tl, 0.9, 2000)
        assert top < 1.1 * float(SCENARIO.params["move.speed"]), top
        assert np.linalg.norm(ROBOT.position(body.joint_state()[0]) - goal) < 1e-4
    finally:
        world.close()


def test_a_move_braked_by_what_the_loop_does_not_see_goes_on_without_a_jump():
    """icaro_controller does not hear the e-stop (icaro_driver brakes the robot): its reference must not run
    away while the platform stands."""
    world = SimWorld(1e-3, "tiny")
    try:
        body = IcaroBody(world, ROBOT, BASE, SCENARIO.goal_q())
        tl = loop(delay=0.0)
        goal = ROBOT.position(SCENARIO.goal_q()) + [0.0, 0.0, -0.1]
        tl.set_move(goal)
        top = 0.0
        for k in range(3000):
            command = tl.step(k * 1e-3, *body.joint_state())
            body.brake(300 <= k < 1300)  # the driver's brakes for 1 s, whatever the loop says
            body.apply(np.zeros(3) if body.braked else command.torque)
            world.step()
            top = max(top, float(np.linalg.norm(ROBOT.J.T @ body.joint_state()[1])))
        assert top < 1.1 * float(SCENARIO.params["move.speed"]), top
        assert np.linalg.norm(ROBOT.position(body.joint_state()[0]) - goal) < 1e-4
    finally:
        world.close()


def test_a_sample_the_camera_cannot_have_seen_is_refused_by_either_law_wherever_the_loop_runs():
    """The loop itself judges its samples, so the simulator's loop and the icaro_controller node refuse the same:
    a finite sample beyond what the camera sees would drive the platform with full force."""
    ibvs, pbvs = loop("ibvs"), loop("pbvs")
    square = np.array([[400.0, 300.0], [600.0, 300.0], [600.0, 500.0], [400.0, 500.0]])
    ibvs.vision(0.0, square)  # a view it can have
    pbvs.vision(0.0, [0.01, -0.02, 0.25])
    cam = SCENARIO.camera
    for bad, why in ((square + [cam.width, 0.0], "outside"),
                     (np.array([[400.0, 300.0], [400.5, 300.0], [600.0, 500.0], [400.0, 500.0]]), "within"),
                     (np.array([[400.0, 300.0], [500.0, 300.5], [600.0, 301.0], [700.0, 301.5]]), "one line")):
        with pytest.raises(ValueError, match=why):
            ibvs.vision(0.1, bad)
    for bad, why in (([0.0, 0.0, -0.25], "in front of the lens"), ([0.0, 0.0, 0.0], "in front of the lens"),
                     ([0.5, 0.0, 0.25], "outside"), ([0.0, 0.0, 50.0], "less than a pixel")):
        with pytest.raises(ValueError, match=why):
            pbvs.vision(0.1, bad)
    # each refused one is the pattern lost at its stamp (no view the loop can trust: it holds), after the good one
    assert [v is None for _, v in ibvs._queue] == [False, True, True, True]
    assert [v is None for _, v in pbvs._queue] == [False, True, True, True, True]
    held = pbvs.step(0.2, SCENARIO.q0, np.zeros(3))
    assert held.brakes and held.reason == LOST


def test_a_stamp_far_ahead_of_the_clock_is_refused_and_taken_for_nothing():
    """Samples are taken in their order: one stamped ahead would hold back every later one until its time (a
    wall-clock stamp on simulated time: for ever)."""
    tl = loop("pbvs", delay=0.0)
    t_d = np.asarray(SCENARIO.params["control.t_d"])
    with pytest.raises(ValueError, match="in the future"):
        tl.vision(1.8e9, t_d, now=2.0)
    with pytest.raises(ValueError, match="in the future"):
        tl.vision(2.2, None, now=2.0)  # a loss too: it would block as well
    assert not tl._queue
    tl.vision(2.05, t_d + [0.0, 0.0, 0.01], now=2.0)  # within max_age ahead: taken when its time comes
    assert tl.step(2.04, SCENARIO.q0, np.zeros(3)).reason == NO_SAMPLE
    assert tl.step(2.05, SCENARIO.q0, np.zeros(3)).reason == ""
