"""The I.Ca.Ro. pick and place (seed 002, sections 1 and 2.2): servo to the grasp, close the gripper once
the error has stayed under a threshold for a set time, lift, carry to the place spot, lower, open, and
retreat. No middleware here: vs_control.icaro_task_node is its shell.

The sequencer chooses the torque loop's mode (vs_control.icaro_torque_loop): visual servoing while it
approaches the grasp, moves (a goal for the platform) for lift and place, which are not visual. It
takes the P4P estimate t_B (the error is ||t_B - t_d||, whichever law servos: both aim at t_d), the
carriages' state and the e-stop.

It holds, advancing no phase and starting no timer, under the e-stop and while it has no fresh joint
state; the torque loop holds the robot then. While servoing, a lost pattern or a stale estimate
restarts the dwell: the gripper closes only on an error that stayed under the threshold, seen, for the
whole dwell. A timed phase (the valve closing or opening) that was held starts its wait again.
A servo or a move that takes longer than its time-out ends the task in ``failed``: the platform then
holds where it is (a move to its position), the gripper as it was.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from vs_control.icaro import IcaroRobot

SERVO, CLOSE, LIFT, CARRY, LOWER, OPEN, RETREAT, DONE, FAILED = (
    "servo", "close", "lift", "carry", "lower", "open", "retreat", "done", "failed")
PHASES = (SERVO, CLOSE, LIFT, CARRY, LOWER, OPEN, RETREAT, DONE, FAILED)
MOVES = (LIFT, CARRY, LOWER, RETREAT)
UP_E = np.array([0.0, 0.0, -1.0])  # z_e points down


@dataclass(frozen=True)
class TaskParams:
    """The task's parameters (``task.*`` of config/icaro.yaml); lengths in m, times in s.

    grasp_error: ||t_B - t_d|| under which the dwell counts. dwell: how long it must stay under it before
    the gripper closes. close_time, open_time: the valve's. lift: height of the lift and of the carry
    above the place. place: the part's top centre at the place spot (fixed frame, F_e axes).
    release_height: above the spot, where the gripper opens. arrive, settle_speed: a move is done within
    ``arrive`` of its goal below ``settle_speed`` (m/s). max_age: a joint state or estimate older than
    this is none. servo_timeout, move_timeout: s. grasp_point_e: where the fingers hold the part's top
    centre on the platform (F_e).
    """

    grasp_error: float
    dwell: float
    close_time: float
    open_time: float
    lift: float
    place: tuple[float, float, float]
    release_height: float
    arrive: float
    settle_speed: float
    max_age: float
    servo_timeout: float
    move_timeout: float
    grasp_point_e: tuple[float, float, float]

    def __post_init__(self) -> None:
        for name in ("grasp_error", "dwell", "close_time", "open_time", "lift", "arrive", "settle_speed",
                     "max_age", "servo_timeout", "move_timeout"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"task.{name} must be positive, got {value}")
        if not (np.isfinite(self.release_height) and self.release_height >= 0):
            raise ValueError(f"task.release_height must be >= 0 (m above the spot), got {self.release_height}")
        for name in ("place", "grasp_point_e"):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != (3,) or not np.all(np.isfinite(value)):
                raise ValueError(f"task.{name} needs 3 finite coordinates, got {getattr(self, name)}")

    @classmethod
    def from_params(cls, p: dict) -> "TaskParams":
        names = [f for f in cls.__dataclass_fields__ if f != "grasp_point_e"]
        try:
            values = {f: p[f"task.{f}"] for f in names}
            values["grasp_point_e"] = p["gripper.grasp_point_e"]
        except KeyError as exc:
            raise ValueError(f"pick-and-place parameter missing: {exc.args[0]}") from None
        values = {k: tuple(float(x) for x in v) if isinstance(v, (list, tuple)) else float(v)
                  for k, v in values.items()}
        return cls(**values)


class PickAndPlace:
    """The sequencer. Feed it ``vision``, ``joints`` and ``set_e_stop``; call ``update(t)``: it returns the
    phase, and ``move_goal`` (None: servo) and ``gripper_closed`` say what the robot must do.

    Raises ValueError at construction for bad parameters, or for a place whose moves leave the strokes.
    """

    def __init__(self, params: TaskParams, robot: IcaroRobot, t_d: ArrayLike) -> None:
        self.p, self.robot = params, robot
        self.t_d = np.asarray(t_d, dtype=float)
        if self.t_d.shape != (3,) or not np.all(np.isfinite(self.t_d)):
            raise ValueError(f"control.t_d needs 3 finite coordinates, got {t_d}")
        grasp = np.asarray(params.grasp_point_e, float)
        place = np.asarray(params.place, float) - grasp  # the platform where the part is on the spot
        self.release_at = place + UP_E * params.release_height
        self.above_place = place + UP_E * params.lift
        for name, goal in (("the release", self.release_at), ("the carry above the place", self.above_place)):
            try:
                robot.joints(goal)
            except ValueError as exc:
                raise ValueError(f"task.place: {name} is out of reach: {exc}") from None
        self.phase = SERVO
        self.move_goal: np.ndarray | None = None
        self.gripper_closed = False
        self.hold = "no valid joint state"  # why no phase advances now; "" while it runs
        self.e_stopped = False
        self._estimate: tuple[float, np.ndarray | None] | None = None  # (stamp, t_B or None: lost)
        self._joints: tuple[float, np.ndarray, np.ndarray] | None = None  # (stamp, p, v)
        self._phase_start: float | None = None
        self._dwell_start: float | None = None

    # -- inputs -------------------------------------------------------------------------------
    def vision(self, stamp: float, t_B: ArrayLike | None) -> None:
        """A P4P estimate t_B (m, camera frame) or None: the pattern is lost. ValueError for a bad value."""
        if t_B is not None:
            t_B = np.asarray(t_B, dtype=float)
            if t_B.shape != (3,) or not np.all(np.isfinite(t_B)):
                raise ValueError(f"t_B needs 3 finite coordinates, got {np.asarray(t_B).tolist()}")
        self._estimate = (float(stamp), t_B)

    def joints(self, stamp: float, q: ArrayLike, q_dot: ArrayLike) -> None:
        q, q_dot = np.asarray(q, dtype=float), np.asarray(q_dot, dtype=float)
        if q.shape != (3,) or q_dot.shape != (3,) or not (np.all(np.isfinite(q)) and np.all(np.isfinite(q_dot))):
            raise ValueError(f"joint state needs 3 finite positions and velocities, got {q.tolist()}, "
                             f"{q_dot.tolist()}")
        self._joints = (float(stamp), self.robot.position(q), self.robot.J.T @ q_dot)

    def no_joints(self) -> None:
        """A joint state came that tells nothing of where the robot is: hold until a good one."""
        self._joints = None

    def set_e_stop(self, on: bool) -> None:
        self.e_stopped = bool(on)

    # -- the sequence -------------------------------------------------------------------------
    def error(self, t: float) -> float | None:
        """||t_B - t_d|| (m) of a fresh estimate, None without one (lost, stale or none yet)."""
        if self._estimate is None or self._estimate[1] is None or abs(t - self._estimate[0]) > self.p.max_age:
            return None  # one stamped ahead is no fresher than an old one (a wrong clock, a hostile sender)
        return float(np.linalg.norm(self._estimate[1] - self.t_d))

    @property
    def text(self) -> str:
        """The phase as the task publishes it: ``lift``, or ``lift (held: e-stop)``."""
        return f"{self.phase} (held: {self.hold})" if self.hold else self.phase

    def update(self, t: float) -> str:
        if self.phase in (DONE, FAILED):
            return self.phase
        hold = self._hold_reason(t)
        if hold:
            self.hold, self._phase_start, self._dwell_start = hold, None, None
            return self.phase
        self.hold = ""
        if self._phase_start is None:
            self._phase_start = t
        elapsed = t - self._phase_start
        _, p, v = self._joints
        if self.phase == SERVO:
            self._servo(t, elapsed)
        elif self.phase in (CLOSE, OPEN):
            if elapsed >= (self.p.close_time if self.phase == CLOSE else self.p.open_time):
                self._enter(LIFT if self.phase == CLOSE else RETREAT, t, p + UP_E * self.p.lift)
        elif self.phase in MOVES:
            if np.linalg.norm(p - self.move_goal) <= self.p.arrive and np.linalg.norm(v) <= self.p.settle_speed:
                if self.phase == LIFT:
                    self._enter(CARRY, t, self.above_place)
                elif self.phase == CARRY:
                    self._enter(LOWER, t, self.release_at)
                elif self.phase == LOWER:
                    self.gripper_closed = False
                    self._enter(OPEN, t, self.move_goal)
                else:
                    self._enter(DONE, t, self.move_goal)
            elif elapsed > self.p.move_timeout:
                self._fail(t, p, f"{self.phase} did not arrive within {self.p.move_timeout:g} s")
        return self.phase

    def _servo(self, t: float, elapsed: float) -> None:
        error = self.error(t)
        if error is None or error >= self.p.grasp_error:
            self._dwell_start = None
            if error is None:
                self.hold = "pattern lost" if self._estimate and self._estimate[1] is None else "no fresh estimate"
        elif self._dwell_start is None:
            self._dwell_start = t
        elif t - self._dwell_start >= self.p.dwell:
            self.gripper_closed = True
            self._enter(CLOSE, t, None)
            return
        if elapsed > self.p.servo_timeout:
            self._fail(t, self._joints[1], f"the error did not stay under {self.p.grasp_error:g} m for "
                                           f"{self.p.dwell:g} s within {self.p.servo_timeout:g} s")

    def _hold_reason(self, t: float) -> str:
        if self.e_stopped:
            return "e-stop"
        if self._joints is None:
            return "no valid joint state"
        if t - self._joints[0] > self.p.max_age:
            return f"joint state {t - self._joints[0]:.3f} s old"
        if self._joints[0] - t > self.p.max_age:
            return f"joint state stamped {self._joints[0] - t:.3f} s ahead"
        return ""

    def _enter(self, phase: str, t: float, goal: np.ndarray | None) -> None:
        if phase in MOVES:
            try:  # a lift or retreat from near a stroke's end: the torque loop would refuse it, the gripper closed
                self.robot.joints(goal)
            except ValueError as exc:
                self._fail(t, self._joints[1], f"{phase} is out of reach: {exc}")
                return
        self.phase, self.move_goal, self._phase_start, self._dwell_start = phase, goal, t, None

    def _fail(self, t: float, p: np.ndarray, why: str) -> None:
        self._enter(FAILED, t, np.array(p, dtype=float))
        self.hold = why
