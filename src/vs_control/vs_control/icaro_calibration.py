"""I.Ca.Ro. calibration as seed 002 does it (section 2.3): R_e^c from platform moves along the axes of F_e
(eq. 1, made a rotation), and the gravity load from the robot held at rest in several poses (the forces of
section 4's "gravity compensation", identified on the robot instead of read from the model).

No middleware here: :class:`CalibrationRun` is stepped by a host (vs_control.icaro_calibrator_node) with
the carriages' state and the target's position t_B in F_c (p4p_pose), and answers with carriage forces.
It holds each pose with a joint PID (no gravity feed-forward: the integral, at rest, is the load) until
the platform is at rest, averages the forces and t_B over a window there, and goes on to the next pose:
the base, one move per axis from it (eq. 1 needs three that span F_e), and the base again.

The model (vs_control.icaro) says the load is constant (J is a constant rotation, the legs' rotation is
not modelled): :func:`fit_gravity` fits that constant and reports each pose's residual, so that a
load that depends on the pose, which would be a model error, shows.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime, timezone

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from vs_control.icaro import GRAVITY_E, IcaroRobot, check_rotation, rotation_from_axis_moves


class CalibrationError(RuntimeError):
    """The procedure cannot give a trustworthy result, and says why."""


def rotation_angle_deg(A: ArrayLike, B: ArrayLike) -> float:
    """The angle of the rotation A B^T (deg): how far apart two rotations are."""
    return float(np.degrees(Rotation.from_matrix(np.asarray(A) @ np.asarray(B).T).magnitude()))


class JointPID:
    """Per-carriage PID toward a reference that moves at most ``speed`` (m/s) to its goal, without gravity
    feed-forward. The integral is clamped at the force limits (no wind-up while a carriage saturates)."""

    def __init__(self, robot: IcaroRobot, kp: ArrayLike, ki: ArrayLike, kd: ArrayLike, speed: float,
                 initial_force: ArrayLike = (0.0, 0.0, 0.0)) -> None:
        self.robot = robot
        self.kp, self.ki, self.kd = (np.broadcast_to(np.asarray(k, float), (3,)).copy() for k in (kp, ki, kd))
        if not all(np.all(np.isfinite(k)) and np.all(k > 0) for k in (self.kp, self.ki, self.kd)):
            raise ValueError(f"PID gains must be positive, got kp {self.kp}, ki {self.ki}, kd {self.kd}")
        if not (np.isfinite(speed) and speed > 0):
            raise ValueError(f"the reference speed must be positive (m/s), got {speed}")
        self.speed = float(speed)
        # of the position error, m s; starting at initial_force, the brakes let go onto it (bumpless)
        self.integral = np.broadcast_to(np.asarray(initial_force, float), (3,)) / self.ki
        self.reference: np.ndarray | None = None  # carriages, m
        self.goal: np.ndarray | None = None
        self._t: float | None = None

    def set_goal(self, q_goal: ArrayLike) -> None:
        self.goal = np.asarray(q_goal, float)

    def step(self, t: float, q: np.ndarray, q_dot: np.ndarray) -> np.ndarray:
        if self.reference is None:
            self.reference = q.copy()
        dt = 0.0 if self._t is None else max(t - self._t, 0.0)
        self._t = t
        if self.goal is not None:
            remaining = self.goal - self.reference
            distance = float(np.linalg.norm(remaining))
            if distance > 0:
                self.reference = self.reference + remaining * min(1.0, self.speed * dt / distance)
        error = self.reference - q
        limit = self.robot.force_max / self.ki
        self.integral = np.clip(self.integral + error * dt, -limit, limit)
        return self.kp * error + self.ki * self.integral - self.kd * q_dot

    @property
    def at_goal(self) -> bool:
        return self.goal is not None and self.reference is not None and np.array_equal(self.reference, self.goal)


@dataclass
class RestWindow:
    """What one pose gives at rest, averaged over the frames of its window."""

    q: list[np.ndarray] = field(default_factory=list)
    q_dot: list[np.ndarray] = field(default_factory=list)
    force: list[np.ndarray] = field(default_factory=list)
    t_B: list[np.ndarray | None] = field(default_factory=list)

    def add(self, q: np.ndarray, q_dot: np.ndarray, force: np.ndarray, t_B: np.ndarray | None) -> None:
        self.q.append(q.copy())
        self.q_dot.append(q_dot.copy())
        self.force.append(force.copy())
        self.t_B.append(None if t_B is None else np.asarray(t_B, float).copy())

    def __len__(self) -> int:
        return len(self.q)


@dataclass(frozen=True)
class PoseSample:
    """A pose at rest: mean carriages (m), mean holding force (N) with its spread, mean t_B in F_c (m)."""

    q: np.ndarray
    force: np.ndarray
    force_std: np.ndarray
    speed: float  # the largest carriage speed in the window, m/s
    t_B: np.ndarray
    t_B_std: np.ndarray
    frames: int


def rest_sample(window: RestWindow, max_speed: float) -> PoseSample:
    """The pose's averages; CalibrationError if the platform moved or the pattern was lost in the window."""
    if len(window) < 2:
        raise CalibrationError(f"a rest window needs at least 2 frames, got {len(window)}")
    speed = float(np.abs(np.array(window.q_dot)).max())
    if speed > max_speed:
        raise CalibrationError(f"the robot is not at rest: a carriage moved at {speed * 1000:.2f} mm/s "
                               f"(limit {max_speed * 1000:.2f} mm/s)")
    lost = sum(t is None for t in window.t_B)
    if lost:
        raise CalibrationError(f"the pattern was lost in {lost} of the {len(window)} frames at rest: "
                               "the camera must see the target at every pose")
    force, t_B = np.array(window.force), np.array(window.t_B)
    return PoseSample(np.mean(window.q, axis=0), force.mean(axis=0), force.std(axis=0), speed, t_B.mean(axis=0),
                      t_B.std(axis=0), len(window))


@dataclass(frozen=True)
class GravityFit:
    """The load the model's structure implies (one constant force per carriage) fitted to the poses."""

    load: np.ndarray  # N per carriage
    residuals: np.ndarray  # (K,3) N: each pose's holding force minus the fit
    model: np.ndarray  # the model's load, for comparison
    effective_mass: np.ndarray  # kg per carriage, m_p + m_i as the load implies (g_i = -(m_p + m_i) a_i . g_e)

    @property
    def relative_error(self) -> np.ndarray:
        """(identified - model) / |model| per carriage."""
        return (self.load - self.model) / np.abs(self.model)


def fit_gravity(robot: IcaroRobot, q: ArrayLike, force: ArrayLike, min_poses: int = 3) -> GravityFit:
    """Fit the constant load g = -(m_p + m_i) a_i . g_e of the lumped model (J constant) to holding forces
    at rest: its least-squares value is the mean; the per-pose residuals show what a constant cannot
    explain (a load that changes with the pose, i.e. a model error)."""
    q, force = np.asarray(q, float), np.asarray(force, float)
    if q.ndim != 2 or q.shape[1] != 3 or force.shape != q.shape:
        raise ValueError(f"need matching (K,3) poses and forces, got {q.shape} and {force.shape}")
    if len(q) < min_poses:
        raise CalibrationError(f"the gravity load needs at least {min_poses} poses at rest, got {len(q)}")
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(force))):
        raise CalibrationError("poses and forces must be finite")
    load = force.mean(axis=0)
    axis_weight = robot.J @ GRAVITY_E  # a_i . g_e
    return GravityFit(load, force - load, robot.model_gravity(), -load / axis_weight)


@dataclass(frozen=True)
class RotationFit:
    raw: np.ndarray  # eq. 1's matrix, least squares over the moves
    R_e_c: np.ndarray  # the rotation nearest to it
    moves_e: np.ndarray  # (K,3) platform moves as the joints measured them, F_e, m
    shifts_c: np.ndarray  # (K,3) target shifts the camera saw, F_c, m
    residuals: np.ndarray  # (K,3) shifts_c + R_e_c moves_e: what the rotation does not explain, m


def fit_rotation(robot: IcaroRobot, base: PoseSample, moved: list[PoseSample]) -> RotationFit:
    """R_e^c (eq. 1) from the base pose and the poses moved from it: platform moves from the joints through
    the kinematics (the seed: "it is necessary to know the actual robot kinematics"), target shifts from t_B."""
    moves = np.array([robot.position(s.q) - robot.position(base.q) for s in moved]).reshape(-1, 3)
    shifts = np.array([s.t_B - base.t_B for s in moved]).reshape(-1, 3)
    if len(moves) < 3 or np.linalg.svd(moves, compute_uv=False)[-1] < 1e-3 * max(np.abs(moves).max(), 1e-12):
        raise CalibrationError("the moves must span the three axes of F_e, got "
                               f"{np.round(moves * 1000, 3).tolist()} mm")
    raw, R = rotation_from_axis_moves(moves, shifts)
    return RotationFit(raw, R, moves, shifts, shifts + moves @ R.T)


@dataclass(frozen=True)
class CalibrationSettings:
    """The procedure's parameters (calibration.* of icaro_calibrator_node)."""

    moves: np.ndarray  # (K,3) platform moves from the base, F_e, m
    kp: float
    ki: float
    kd: float
    speed: float  # m/s of the reference between poses
    position_tolerance: float  # m, reference to carriage, for "at rest"
    velocity_tolerance: float  # m/s per carriage, for "at rest"
    force_tolerance: float  # N, applied to commanded: the drives hold the platform, not the brakes
    settle: float  # s at rest before the window starts
    window: float  # s of averaging
    pose_timeout: float  # s a pose may take to come to rest


class CalibrationRun:
    """The poses one after another: base, base + each move, base again. ``step`` takes the time (s), the
    carriages (q, q_dot), the forces the drives applied (the robot's report) and t_B (None: no valid pose
    of the target this step) and returns the forces to command, or raises CalibrationError. ``done`` once
    every pose has its sample; then :meth:`result`. The load is the applied force at rest, so a braked
    robot (applied zero) or a command the driver refused never passes for a measurement.

    ``initial_load`` starts the PID's integral (N per carriage): with none, the platform drops under its
    weight when the brakes let go until the integral has caught it (58 mm at 30 Hz gains). The model's load
    is a good start; what is measured is the integral at rest, whatever it started from.
    """

    def __init__(self, robot: IcaroRobot, settings: CalibrationSettings,
                 initial_load: ArrayLike = (0.0, 0.0, 0.0)) -> None:
        moves = np.asarray(settings.moves, float).reshape(-1, 3)
        if len(moves) < 3 or np.linalg.matrix_rank(moves, tol=1e-6) < 3:
            raise ValueError(f"calibration.moves must hold at least 3 moves that span F_e, got {moves.tolist()}")
        self.robot, self.settings, self.moves = robot, settings, moves
        self.pid = JointPID(robot, settings.kp, settings.ki, settings.kd, settings.speed, initial_load)
        self.targets: list[np.ndarray] = []  # platform positions of the poses, fixed once the base is known
        self.samples: list[PoseSample] = []
        self._window = RestWindow()
        self._rest_since: float | None = None
        self._pose_since: float | None = None
        self._last: np.ndarray | None = None  # the forces commanded at the previous step
        self._span: list[float] = []  # the first and the last step's time, s

    @property
    def done(self) -> bool:
        return bool(self.targets) and len(self.samples) == len(self.targets)

    @property
    def pose(self) -> int:
        return len(self.samples)

    def step(self, t: float, q: ArrayLike, q_dot: ArrayLike, applied: ArrayLike,
             t_B: ArrayLike | None) -> np.ndarray:
        q, q_dot, applied = np.asarray(q, float), np.asarray(q_dot, float), np.asarray(applied, float)
        self._span = [self._span[0] if self._span else t, t]
        if not self.targets:
            base = self.robot.position(q)
            self.targets = [base, *(base + m for m in self.moves), base]
            for p in self.targets:
                self.robot.joints(p)  # every pose within the strokes, or ValueError before anything moves
            self._start_pose(t)
        commanded, force = self._last, self.pid.step(t, q, q_dot)
        self._last = force
        if self.done:
            return force
        s = self.settings
        at_rest = (self.pid.at_goal and np.abs(self.pid.reference - q).max() < s.position_tolerance
                   and np.abs(q_dot).max() < s.velocity_tolerance and commanded is not None
                   and np.abs(applied - commanded).max() < s.force_tolerance)
        if not at_rest:  # the rest, and the window in it, start again
            if t - self._pose_since > s.pose_timeout:
                raise CalibrationError(
                    f"pose {self.pose} not at rest after {s.pose_timeout:g} s: carriages "
                    f"{np.round((self.pid.reference - q) * 1000, 3).tolist()} mm from the reference, moving at "
                    f"{np.round(q_dot * 1000, 3).tolist()} mm/s, applying {np.round(applied, 2).tolist()} N for "
                    f"{np.round(commanded, 2).tolist() if commanded is not None else 'nothing yet'} commanded")
            self._window, self._rest_since = RestWindow(), None
        elif self._rest_since is None:
            self._rest_since = t
        elif t - self._rest_since >= s.settle:
            self._window.add(q, q_dot, applied, None if t_B is None else np.asarray(t_B, float))
            if t - self._rest_since >= s.settle + s.window:
                self.samples.append(rest_sample(self._window, s.velocity_tolerance))
                if not self.done:
                    self._start_pose(t)
        return force

    def _start_pose(self, t: float) -> None:
        self.pid.set_goal(self.robot.joints(self.targets[self.pose]))
        self._window, self._rest_since, self._pose_since = RestWindow(), None, t

    def result(self) -> "CalibrationResult":
        if not self.done:
            raise CalibrationError(f"only {len(self.samples)} of {len(self.targets)} poses measured")
        base, moved, back = self.samples[0], self.samples[1:-1], self.samples[-1]
        return CalibrationResult(fit_rotation(self.robot, base, moved),
                                 fit_gravity(self.robot, [s.q for s in self.samples], [s.force for s in self.samples]),
                                 self.samples, back.t_B - base.t_B, self._span[1] - self._span[0])


@dataclass(frozen=True)
class CalibrationResult:
    rotation: RotationFit
    gravity: GravityFit
    samples: list[PoseSample]
    repeat_shift: np.ndarray  # t_B back at the base minus t_B at the start, m: the repeatability of a pose
    duration: float  # s the procedure took (the robot's clock)

    def angle_error_deg(self, R_true: ArrayLike) -> float:
        return rotation_angle_deg(self.rotation.R_e_c, check_rotation(R_true, "the true R_e_c", 1e-6))

    def to_yaml(self, source: str, R_true: ArrayLike | None = None, when: datetime | None = None) -> str:
        """A ROS 2 parameter file (``/**``: camera.R_e_c, robot.gravity_load) with what was measured and
        when in its comments."""
        when = when or datetime.now(timezone.utc)
        rot, grav = self.rotation, self.gravity

        def row(v) -> str:
            return "[" + ", ".join(f"{x:.6g}" for x in np.ravel(v)) + "]"

        lines = [f"# I.Ca.Ro. calibration (seed 002, section 2.3), {when.isoformat(timespec='seconds')}",
                 f"# from {source} over {self.duration:.2f} s, by vs_control.icaro_calibrator_node; the "
                 "controller loads it after",
                 "# config/icaro.yaml (its camera.R_e_c and robot.gravity_load win).",
                 "# poses at rest (carriages mm | holding force N, std | t_B in F_c mm, std | frames):"]
        for i, s in enumerate(self.samples):
            lines.append(f"#   {i}: {row(s.q * 1000)} | {row(s.force)} {row(s.force_std)} | "
                         f"{row(s.t_B * 1000)} {row(s.t_B_std * 1000)} | {s.frames}")
        lines += [f"# R_e^c: moves in F_e (mm) {row(rot.moves_e * 1000)},",
                  f"#   target shifts in F_c (mm) {row(rot.shifts_c * 1000)}",
                  f"#   eq. 1's matrix {row(rot.raw)}, made a rotation: "
                  f"{rotation_angle_deg(rot.R_e_c, np.eye(3)):.3f} deg from the nominal mounting; residual shifts up "
                  f"to {np.abs(rot.residuals).max() * 1000:.3f} mm",
                  f"#   back at the base, t_B moved {row(self.repeat_shift * 1000)} mm"]
        if R_true is not None:
            lines.append(f"#   against the simulator's truth: {self.angle_error_deg(R_true):.3f} deg")
        lines += [f"# gravity load (constant, as the model's structure implies): {row(grav.load)} N;",
                  f"#   model's {row(grav.model)} N, relative error {row(grav.relative_error * 100)} %;",
                  f"#   effective masses m_p + m_i {row(grav.effective_mass)} kg;",
                  f"#   per-pose residuals up to {np.abs(grav.residuals).max():.3f} N: {row(grav.residuals)}",
                  "/**:",
                  "  ros__parameters:",
                  f"    camera.R_e_c: [{', '.join(repr(float(x)) for x in rot.R_e_c.ravel())}]",
                  f"    robot.gravity_load: [{', '.join(repr(float(x)) for x in grav.load)}]",
                  ""]
        return "\n".join(lines)
