"""The I.Ca.Ro. pick-and-place sequencer (vs_control.icaro_task) as a unit: its phases in order, the dwell
before the gripper closes, holds on the e-stop, a lost pattern and stale joints, time-outs, and bad
parameters refused."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vs_control.icaro_task import (CARRY, CLOSE, DONE, FAILED, LIFT, LOWER, OPEN, RETREAT, SERVO, UP_E, PickAndPlace,
                                   TaskParams)
from vs_sim.icaro_loop import IcaroScenario

SCENARIO = IcaroScenario.load()
ROBOT = SCENARIO.robot
PARAMS = TaskParams.from_params(SCENARIO.params)
T_D = np.asarray(SCENARIO.params["control.t_d"], float)
GRASP_Q = SCENARIO.goal_q()


class Plant:
    """An ideal platform for the sequencer: at each update it stands at the move goal (or the grasp while
    servoing), and the camera's estimate is ``t_d + offset``."""

    def __init__(self, task: PickAndPlace) -> None:
        self.task, self.t, self.offset = task, 0.0, np.zeros(3)
        self.q = GRASP_Q.copy()

    def run(self, seconds: float, dt: float = 0.02, follow: bool = True) -> list[str]:
        phases = []
        for _ in range(int(round(seconds / dt))):
            self.t += dt
            if follow and self.task.move_goal is not None:
                self.q = ROBOT.J @ self.task.move_goal
            self.task.joints(self.t, self.q, np.zeros(3))
            self.task.vision(self.t, T_D + self.offset)
            phases.append(self.task.update(self.t))
        return phases


def task(**overrides) -> PickAndPlace:
    return PickAndPlace(dataclasses.replace(PARAMS, **overrides), ROBOT, T_D)


def test_the_phases_follow_in_order_with_the_commands_each_needs():
    t = task()
    plant = Plant(t)
    phases = plant.run(3.0)
    order = [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]]
    assert order == [SERVO, CLOSE, LIFT, CARRY, LOWER, OPEN, RETREAT, DONE]
    assert t.gripper_closed is False and t.hold == ""
    # the lift goes straight up from the grasp; the release is the place spot minus the grasp point, above it
    plant2 = Plant(task())
    seen = {}
    for _ in range(200):
        plant2.run(0.02)
        seen.setdefault(plant2.task.phase, (None if plant2.task.move_goal is None else plant2.task.move_goal.copy(),
                                            plant2.task.gripper_closed))
    grasp_p = ROBOT.position(GRASP_Q)
    assert seen[SERVO] == (None, False) and seen[CLOSE] == (None, True)
    assert np.allclose(seen[LIFT][0], grasp_p + UP_E * PARAMS.lift) and seen[LIFT][1]
    place_p = np.asarray(PARAMS.place) - np.asarray(PARAMS.grasp_point_e)
    assert np.allclose(seen[CARRY][0], place_p + UP_E * PARAMS.lift)
    assert np.allclose(seen[LOWER][0], place_p + UP_E * PARAMS.release_height) and seen[LOWER][1]
    assert seen[OPEN][1] is False


def test_the_gripper_closes_only_after_the_error_stayed_under_the_threshold_for_the_dwell():
    t = task(dwell=0.5)
    plant = Plant(t)
    plant.offset = np.array([0.0, 0.0, 0.8 * PARAMS.grasp_error])  # under the threshold
    phases = plant.run(0.48)
    assert set(phases) == {SERVO} and not t.gripper_closed
    plant.offset = np.array([0.0, 1.2 * PARAMS.grasp_error, 0.0])  # one excursion restarts the dwell
    plant.run(0.02)
    plant.offset = np.zeros(3)
    assert set(plant.run(0.48)) == {SERVO}
    plant.run(0.04)
    assert t.phase == CLOSE and t.gripper_closed


def test_a_lost_pattern_restarts_the_dwell_and_says_so():
    t = task(dwell=0.3)
    plant = Plant(t)
    plant.run(0.2)
    plant.t += 0.02
    t.joints(plant.t, plant.q, np.zeros(3))
    t.vision(plant.t, None)
    assert t.update(plant.t) == SERVO and t.text == "servo (held: pattern lost)"
    assert set(plant.run(0.28)) == {SERVO}  # the 0.2 s before the loss do not count
    plant.run(0.04)
    assert t.phase == CLOSE


def test_the_e_stop_holds_every_phase_and_the_task_resumes_after_it():
    t = task()
    plant = Plant(t)
    while t.phase != LIFT:
        plant.run(0.02)
    goal = t.move_goal.copy()
    t.set_e_stop(True)
    # under the e-stop nothing advances, even with the platform at the goal
    assert set(plant.run(2.0)) == {LIFT} and t.text == "lift (held: e-stop)"
    assert np.allclose(t.move_goal, goal) and t.gripper_closed
    t.set_e_stop(False)
    plant.run(3.0)
    assert t.phase == DONE
    # before the servo's dwell too: no close under the e-stop
    t2 = task()
    t2.set_e_stop(True)
    assert set(Plant(t2).run(2.0)) == {SERVO} and not t2.gripper_closed


def test_stale_joint_states_hold_the_task():
    t = task()
    t.vision(0.0, T_D)
    t.joints(0.0, GRASP_Q, np.zeros(3))
    assert t.update(0.0) == SERVO and t.hold == ""
    assert t.update(PARAMS.max_age + 0.05) == SERVO and t.hold.startswith("joint state 0.2")


def test_a_servo_that_never_settles_and_a_move_that_never_arrives_fail_holding_in_place():
    t = task(servo_timeout=1.0)
    plant = Plant(t)
    plant.offset = np.array([0.01, 0.0, 0.0])
    plant.run(1.1)
    assert t.phase == FAILED and "did not stay under" in t.hold and not t.gripper_closed
    assert np.allclose(t.move_goal, ROBOT.position(plant.q))  # a move to where it stands
    t = task(move_timeout=1.0)
    plant = Plant(t)
    while t.phase != LIFT:
        plant.run(0.02)
    plant.run(1.1, follow=False)  # the platform stays at the grasp
    assert t.phase == FAILED and "lift did not arrive" in t.hold and t.gripper_closed


@pytest.mark.parametrize("field, value, match", [
    ("dwell", 0.0, "task.dwell must be positive"),
    ("grasp_error", float("nan"), "task.grasp_error must be positive"),
    ("lift", -0.01, "task.lift must be positive"),
    ("release_height", -0.001, "task.release_height"),
    ("place", (0.0, 0.0), "task.place needs 3"),
    ("place", (1.0, 0.0, 0.86), "out of reach"),
    ("place", (0.0, 0.0, 0.2), "out of reach"),
])
def test_bad_parameters_are_refused(field, value, match):
    with pytest.raises(ValueError, match=match):
        task(**{field: value})


def test_bad_inputs_are_refused():
    t = task()
    with pytest.raises(ValueError, match="t_B needs 3 finite"):
        t.vision(0.0, [0.0, np.inf, 0.25])
    with pytest.raises(ValueError, match="joint state needs 3 finite"):
        t.joints(0.0, [0.1, np.nan, 0.2], np.zeros(3))
    with pytest.raises(ValueError, match="missing: task.dwell"):
        TaskParams.from_params({k: v for k, v in SCENARIO.params.items() if k != "task.dwell"})


def test_icaro_task_fails_a_lift_out_of_reach():
    """Found by test_icaro_task_under_fuzz's strokes check: from a grasp with carriage_1 2 cm from its stroke's
    start the lift (8 cm up) needs it at -2.6 cm; the task fails, holding where it is, rather than send that goal."""
    from vs_control.icaro import IcaroRobot
    from vs_control.icaro_task import FAILED, PickAndPlace, TaskParams
    from vs_control.icaro_task_node import PARAMETERS

    robot = IcaroRobot.from_params(PARAMETERS)
    task = PickAndPlace(TaskParams.from_params(PARAMETERS), robot, PARAMETERS["control.t_d"])
    q = np.array([0.02, 0.3, 0.3])
    for i in range(100):  # 2 s at the grasp: the dwell and the valve's closing are over
        task.joints(0.02 * i, q, np.zeros(3))
        task.vision(0.02 * i, PARAMETERS["control.t_d"])
        task.update(0.02 * i)
    assert task.phase == FAILED and "lift is out of reach" in task.hold, task.text
    assert task.move_goal == pytest.approx(robot.position(q))
    robot.joints(task.move_goal)  # the hold's goal is within the strokes
