"""The I.Ca.Ro. torque loop (seed 002, sections 4.1-4.2): one step per period of the dSPACE board.

Each step takes the time and the carriages' state (q, q_dot), and the latest vision sample it has been
given: t_B from P4P for ``pbvs``, the four circle centroids (pixels) for ``ibvs``, each with its stamp.
It filters the samples (the FIR low-pass, at the camera rate), runs the chosen law of vs_control.icaro
(gravity compensation included), saturates per carriage and returns the forces and whether the brakes
must hold. No middleware here: the host, the simulator or the driver's board link, runs it where the
plant is, as gz_ros2_control runs its controllers inside the simulator (1 kHz does not cross Python
processes in lockstep, see the README).

Two modes, chosen by the task (vs_control.icaro_task) while it runs: visual servoing, the default, and a
move (``set_move``): a Cartesian PD with gravity compensation to a platform goal, whose reference runs
towards the goal on a straight line at a bounded speed, so that a lift or a transfer is smooth whatever
its length. A move is not visual: the vision samples keep coming but do not drive it.

It holds, zero force and the brakes on, and says why (``TorqueCommand.reason``): under the e-stop in
either mode; while servoing also while no sample has come, while the pattern is lost, and while the last
sample is older than ``max_age``. A move held by the e-stop starts again from where the platform stands.
A sample stamped ``t`` is taken at ``t + delay``: the simulator models with it the vision unit's
processing and serial link, which on hardware are real (delay 0 there).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.signal import firwin

from vs_common.camera_model import PinholeCamera
from vs_common.stamps import ahead_problem
from vs_control.features import check_image_points, check_spread
from vs_control.icaro import IcaroRobot, ImagePD, PositionPD, _positive_gains, check_rotation

LAWS = ("pbvs", "ibvs")
NO_SAMPLE, LOST, E_STOP = "no vision sample yet", "pattern lost", "e-stop"
SERVO, MOVE = "servo", "move"
# move/goal (geometry_msgs/PointStamped), how the task chooses the mode: a platform position in the fixed
# frame with F_e's axes (origin O_q), or a NaN point for visual servoing
MOVE_FRAME = "base_link"


def move_goal(frame_id: str, point: ArrayLike) -> np.ndarray | None:
    """The goal a move/goal message asks for: a position, or None (servo); ValueError for another frame or a
    point partly NaN or infinite."""
    point = np.asarray(point, dtype=float)
    if frame_id != MOVE_FRAME:
        raise ValueError(f"a move goal is in {MOVE_FRAME}, got frame {frame_id!r}")
    if np.all(np.isnan(point)):
        return None
    if not np.all(np.isfinite(point)):
        raise ValueError(f"a move goal is finite (or all NaN: servo), got {point.tolist()}")
    return point


class FirFilter:
    """Causal FIR low-pass of a vector signal (taps from scipy.signal.firwin), primed with its first sample."""

    def __init__(self, taps: int, cutoff_hz: float, rate_hz: float) -> None:
        if taps < 1 or taps % 2 == 0:
            raise ValueError(f"FIR taps must be a positive odd number, got {taps}")
        self.h = np.array([1.0]) if taps == 1 else firwin(taps, cutoff_hz, fs=rate_hz)
        self.window: deque[np.ndarray] = deque(maxlen=taps)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if not self.window:
            self.window.extend([x] * self.window.maxlen)
        self.window.append(x)
        return np.tensordot(self.h[::-1], np.array(self.window), axes=1)

    def reset(self) -> None:
        self.window.clear()


def camera_from_params(p: dict) -> PinholeCamera:
    return PinholeCamera(int(p["camera.width"]), int(p["camera.height"]), float(p["camera.fx"]),
                         float(p["camera.fy"]), float(p["camera.cx"]), float(p["camera.cy"]))


def make_law(p: dict, robot: IcaroRobot, law: str, s_d: ArrayLike | None = None,
             z_d: ArrayLike | None = None) -> PositionPD | ImagePD:
    """The PD law ``law`` from the flat control.* parameters (config/icaro.yaml); IBVS needs the taught
    s_d (normalised, (4,2)) and Z_d."""
    R_e_c = check_rotation(p["camera.R_e_c"], "camera.R_e_c", 1e-4)
    g_comp = bool(p["control.gravity_compensation"])
    if law == "pbvs":
        return PositionPD(robot, R_e_c, p["control.t_d"], p["control.pbvs.kp"], p["control.pbvs.kd"], g_comp)
    if law == "ibvs":
        return ImagePD(robot, R_e_c, s_d, z_d, p["control.ibvs.kp"], p["control.ibvs.kd"], g_comp,
                       p["control.ibvs.mapping"])
    raise ValueError(f"the law must be one of {LAWS}, got {law!r}")


class CartesianMove:
    """PD with gravity compensation to a platform position (F_e axes, m), tau = g + J (K_P (p_r - p) -
    K_D (v - v_r)), where the reference p_r runs from the start to the goal at ``speed`` (m/s).

    Args:
        robot: the model (strokes, gravity load).
        kp, kd: positive gains per F_e axis, N/m and N s/m.
        speed: the reference's speed, m/s: the motion's speed bound once the platform follows it.

    The reference waits while it is more than ``MAX_LEAD`` ahead of the platform: a platform held by
    something the loop does not see (icaro_driver's brakes under its e-stop or watchdog, an obstacle)
    then starts again from 2 mm behind its reference, not from a jump to where the
    reference would have run.
    """

    MAX_LEAD = 0.002  # m; following at move.speed, the platform lags its reference by about 1.3 mm

    def __init__(self, robot: IcaroRobot, kp: ArrayLike, kd: ArrayLike, speed: float) -> None:
        self.robot = robot
        self.kp, self.kd = _positive_gains(kp, 3, "move.kp"), _positive_gains(kd, 3, "move.kd")
        if not (np.isfinite(speed) and speed > 0):
            raise ValueError(f"move.speed must be a positive speed (m/s), got {speed}")
        self.speed = float(speed)
        self.goal: np.ndarray | None = None
        self._reference: np.ndarray | None = None
        self._t: float | None = None

    def set_goal(self, goal: ArrayLike) -> None:
        """Move to ``goal`` (platform position, F_e axes, m); ValueError if a carriage would leave its
        stroke there or the goal is not finite. The reference starts where the platform is at the next step."""
        goal = np.asarray(goal, dtype=float)
        if goal.shape != (3,) or not np.all(np.isfinite(goal)):
            raise ValueError(f"a move goal is 3 finite coordinates (m), got {np.round(goal, 4).tolist()}")
        self.robot.joints(goal)
        self.goal, self._reference = goal, None

    def restart(self) -> None:
        """The next step starts the reference afresh from the platform's position (after a hold)."""
        self._reference = None

    def torque(self, t: float, q: ArrayLike, q_dot: ArrayLike) -> np.ndarray:
        p, v = self.robot.position(q), self.robot.J.T @ np.asarray(q_dot, dtype=float)
        if self._reference is None:
            self._reference, self._t = p, t
        dt, self._t = max(t - self._t, 0.0), t
        remaining = self.goal - self._reference
        distance = float(np.linalg.norm(remaining))
        step = 0.0 if np.linalg.norm(self._reference - p) > self.MAX_LEAD else min(self.speed * dt, distance)
        v_r = remaining / distance * self.speed if distance > step > 0 else np.zeros(3)
        if distance > 0:
            self._reference = self._reference + remaining / distance * step
        return self.robot.gravity() + self.robot.J @ (self.kp * (self._reference - p) - self.kd * (v - v_r))


@dataclass(frozen=True)
class TorqueCommand:
    torque: np.ndarray  # N per carriage, saturated
    brakes: bool
    reason: str  # why it holds; "" while servoing
    saturated: bool = False


class TorqueLoop:
    """The controller as a plugin: the law chosen by name, the FIR filter, the hold rules.

    Args:
        robot: the model (force limits, gravity load through the law).
        law: ``pbvs`` (samples: t_B, m, camera frame) or ``ibvs`` (samples: the four centroids, pixels).
        controller: the law's PD (make_law).
        fir: the filter the samples go through.
        camera: the intrinsics that make IBVS's pixels normalised coordinates.
        max_age: s; a sample older than this (by its stamp) no longer drives the robot.
        delay: s from a sample's stamp to the step that takes it.
        move: the move mode's PD (None: servoing only; ``set_move`` then refuses).
        circle_diameter: the target's circles (m), for PBVS: a t_B so far off that they would span less than a
            pixel is no view the vision unit has (None: that is not checked).
    """

    def __init__(self, robot: IcaroRobot, law: str, controller: PositionPD | ImagePD, fir: FirFilter,
                 camera: PinholeCamera, max_age: float, delay: float = 0.0,
                 move: CartesianMove | None = None, circle_diameter: float | None = None) -> None:
        if law not in LAWS:
            raise ValueError(f"the law must be one of {LAWS}, got {law!r}")
        if not (max_age > 0 and np.isfinite(max_age)) or not (delay >= 0 and np.isfinite(delay)):
            raise ValueError(f"need max_age > 0 and delay >= 0 (s), got {max_age} and {delay}")
        self.robot, self.law, self.controller, self.fir, self.camera = robot, law, controller, fir, camera
        self.max_age, self.delay = float(max_age), float(delay)
        self.circle_diameter = circle_diameter
        self.size = 3 if law == "pbvs" else 8
        self._queue: deque[tuple[float, np.ndarray | None]] = deque()
        self._measurement: np.ndarray | None = None
        self._stamp: float | None = None
        self._lost = False
        self.e_stopped, self._e_stop_why = False, E_STOP
        self.move, self.mode = move, SERVO
        self._t: float | None = None  # the last step's time

    @classmethod
    def from_params(cls, p: dict, law: str | None = None) -> "TorqueLoop":
        """From the flat parameters of config/icaro.yaml (robot.*, camera.*, control.*, vision.*)."""
        law = law or p["control.law"]
        robot = IcaroRobot.from_params(p)
        camera = camera_from_params(p)
        s_d = z_d = None
        if law == "ibvs":
            pixels = np.asarray(p["control.ibvs.s_d"], float).reshape(-1, 2)
            s_d, z_d = camera.normalize(pixels), np.asarray(p["control.ibvs.z_d"], float)
        return cls(robot, law, make_law(p, robot, law, s_d, z_d),
                   FirFilter(int(p["control.fir.taps"]), float(p["control.fir.cutoff"]), float(p["camera.rate"])),
                   camera, float(p["vision.max_age"]), float(p["vision.delay"]),
                   CartesianMove(robot, p["move.kp"], p["move.kd"], float(p["move.speed"])),
                   float(p["target.circle_diameter"]))

    def vision(self, stamp: float, value: ArrayLike | None, now: float | None = None) -> None:
        """A sample stamped ``stamp`` (s): t_B (pbvs) or 4 centroids in pixels (ibvs); None: the pattern is
        lost. ``now``: the caller's clock (s), the loop's time base.

        Raises ValueError, taking nothing, for a stamp further than ``max_age`` ahead of ``now``: samples are
        taken in their order, each once its time comes, so it would hold back every later one until then (a
        wall-clock stamp on a simulated clock: for ever). Raises ValueError, taking the pattern as lost at that
        stamp (no view it can trust: it holds), for a value that cannot be what the camera saw: the wrong
        size, not finite, centroids outside the image, on one another or on one line; a t_B not in front of
        the lens, projected outside the image, or so far that the circles would span less than a pixel. A
        finite sample beyond those would drive the platform with full force."""
        stamp = float(stamp)
        if now is not None:
            problem = ahead_problem(int(round(stamp * 1e9)), int(round(now * 1e9)), int(round(self.max_age * 1e9)),
                                    "the vision sample is")
            if problem:
                raise ValueError(problem)
        if value is not None:
            try:
                value = np.asarray(value, dtype=float).ravel()
                if value.size != self.size or not np.all(np.isfinite(value)):
                    raise ValueError(f"{self.law} takes {self.size} finite values, got "
                                     f"{np.round(value, 4).tolist()}")
                self._check_view(value)
            except ValueError:
                self._queue.append((stamp, None))
                raise
            if self.law == "ibvs":
                value = self.camera.normalize(value.reshape(-1, 2)).ravel()
        self._queue.append((stamp, value))

    def _check_view(self, value: np.ndarray) -> None:
        camera = self.camera
        if self.law == "ibvs":
            points = value.reshape(-1, 2)
            check_image_points(points, camera.width, camera.height)
            check_spread(points)
            return
        if not value[2] > 0:
            raise ValueError(f"t_B {value.tolist()} m is not in front of the lens")
        check_image_points(camera.project(value), camera.width, camera.height, "image (t_B projected)")
        if self.circle_diameter is not None and self.circle_diameter * camera.fx / value[2] < 1.0:
            raise ValueError(f"t_B {value.tolist()} m: the target's circles would span less than a pixel")

    @property
    def stamp(self) -> float | None:
        """The stamp (s) of what the torques answer: the vision sample while servoing (None before the
        first), the last step's time while moving."""
        return self._t if self.mode == MOVE else self._stamp

    def set_e_stop(self, on: bool, why: str = E_STOP) -> None:
        """Hold (``on``) for ``why``: the e-stop, or its state not known yet."""
        self.e_stopped, self._e_stop_why = bool(on), why

    def set_move(self, goal: ArrayLike | None) -> None:
        """Move the platform to ``goal`` (F_e axes, m), or servo visually again (None). Raises ValueError
        (and keeps the mode) for a goal out of the strokes or not finite, or without a move PD."""
        if goal is None:
            self.mode = SERVO
            return
        if self.move is None:
            raise ValueError("this torque loop has no move mode (no move PD)")
        self.move.set_goal(goal)
        self.mode = MOVE

    def step(self, t: float, q: ArrayLike, q_dot: ArrayLike) -> TorqueCommand:
        self._take(t)
        self._t = t
        reason = self.hold_reason(t)
        if reason:
            if self.mode == MOVE:
                self.move.restart()
            return TorqueCommand(np.zeros(3), True, reason)
        if self.mode == MOVE:
            tau = self.move.torque(t, q, q_dot)
        else:
            value = self._measurement if self.law == "pbvs" else self._measurement.reshape(-1, 2)
            tau = self.controller.torque(value, q_dot)
        if not np.all(np.isfinite(tau)):  # clip would make inf full force and pass NaN on
            return TorqueCommand(np.zeros(3), True, f"the {self.mode} law gave forces {np.asarray(tau).tolist()} N")
        out = np.clip(tau, -self.robot.force_max, self.robot.force_max)
        return TorqueCommand(out, False, "", bool(np.any(out != tau)))

    def hold_reason(self, t: float) -> str:
        if self.e_stopped:
            return self._e_stop_why
        if self.mode == MOVE:
            return ""  # not visual: the vision rules do not hold a move
        if self._lost:
            return LOST
        if self._measurement is None:
            return NO_SAMPLE
        age = t - self._stamp
        if age > self.max_age:
            return f"vision sample {age:.3f} s old (limit {self.max_age:g} s)"
        return ""

    def _take(self, t: float) -> None:
        while self._queue and self._queue[0][0] + self.delay <= t + 1e-9:
            stamp, value = self._queue.popleft()
            if self._stamp is not None and stamp <= self._stamp:
                continue  # a repeated or reordered sample is no news
            if value is None or (self._stamp is not None and stamp - self._stamp > self.max_age):
                self.fir.reset()  # the filter starts afresh: old samples would drag a new view
            self._stamp, self._lost = stamp, value is None
            self._measurement = None if value is None else self.fir(value)
