"""I.Ca.Ro., the 3-CPU translating parallel robot of seed 002, and its two visual PD laws with gravity
compensation (sections 2.3 and 4).

Frames and conventions:

* F_e, the moving platform: z_e vertical pointing down, x_e and y_e horizontal (section 2.3). The
  platform only translates, so F_e keeps its orientation; its position ``p`` is given in a fixed
  frame with F_e's axes, the origin where all joints read zero.
* Joints q (m): the three carriages along the slideways. The Jacobian is a constant rotation J with
  ``q_dot = J v_e`` (v_e: platform velocity in F_e), hence ``p = J^T q`` and, by virtual work,
  ``tau = J F_e``. That is the direction eq. 8 uses (its L R_e^c J^T q_dot is the image velocity).
* F_c, the camera (optical frame), fixed to the platform: ``v_c = R_e^c v_e`` (eq. 1 and eq. 8).
* Dynamics, lumped: the platform (with camera, gripper and its share of the legs) of mass m_p and
  each carriage (with its leg's share) of mass m_i, so ``M = diag(m_p + m_i)`` (J is a rotation) and
  the gravity load ``g = -(m_p + m_i) a_i . g_e`` with a_i the slideway axes in F_e. Leg rotation is
  not modelled.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from vs_control.features import FeaturePoint2D, Interaction
from vs_control.joint_mapping import pseudo_inverse
from vs_control.servo_task import ServoTask

GRAVITY_E = np.array([0.0, 0.0, 9.81])  # z_e points down
# The three actuated prismatic joints, carriage i on slideway i (row i of J), in the order of q and tau:
# the names of joint_states and effort_cmd.
JOINT_NAMES = ("carriage_1", "carriage_2", "carriage_3")
# m a carriage may read beyond its stroke (an encoder's offset at the end stop), as icaro_driver allows; further
# off, the reading is a fault
STROKE_MARGIN = 0.01
# times a carriage's top speed (full force and the gravity load against the viscous friction) beyond which a
# reported rate is a sensor fault: fed to the damping it would ask for full force
SPEED_SANITY = 2.0


def read_joint_state(robot: "IcaroRobot", names, position, velocity, effort=None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(q, q_dot, applied effort or None) in JOINT_NAMES order from a JointState's arrays.

    Raises ValueError saying why they tell nothing of where the robot is: a carriage missing or named twice,
    arrays of other lengths than the names (``effort`` checked only if given), a value not finite, a carriage
    outside its stroke by more than STROKE_MARGIN, a rate beyond SPEED_SANITY times its top speed, an applied
    effort beyond ``robot.force_max``."""
    names = list(names)
    if len(set(names)) != len(names) or not set(JOINT_NAMES) <= set(names):
        raise ValueError(f"names {names}, need each of {list(JOINT_NAMES)} once")
    fields = [position, velocity] + ([] if effort is None else [effort])
    if any(len(f) != len(names) for f in fields):
        raise ValueError(f"{[len(f) for f in fields]} values (position, velocity{', effort' if effort is not None else ''})"
                         f" for {len(names)} names")
    index = [names.index(n) for n in JOINT_NAMES]
    values = np.array(fields, float)[:, index]
    if not np.all(np.isfinite(values)):
        raise ValueError(f"not finite: {values.tolist()}")
    q = values[0]
    if np.any(q < robot.q_min - STROKE_MARGIN) or np.any(q > robot.q_max + STROKE_MARGIN):
        raise ValueError(f"carriages at {q.tolist()} m, outside their strokes")
    top = SPEED_SANITY * (robot.force_max + np.abs(robot.gravity())) / robot.friction
    if np.any(np.abs(values[1]) > top):
        raise ValueError(f"carriage rates {values[1].tolist()} m/s, beyond {top.round(1).tolist()}")
    applied = values[2] if effort is not None else None
    if applied is not None and np.any(np.abs(applied) > robot.force_max * (1 + 1e-6)):  # float32 rounding
        raise ValueError(f"efforts applied {applied.tolist()} N, beyond what the drives give (robot.force_max)")
    return q, values[1], applied


def nearest_rotation(M: ArrayLike) -> np.ndarray:
    """The rotation closest to M in the Frobenius norm (orthogonal Procrustes, via the SVD)."""
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=float))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def check_rotation(R: ArrayLike, name: str, tol: float = 1e-6) -> np.ndarray:
    R = np.asarray(R, dtype=float)
    if R.shape == (9,):
        R = R.reshape(3, 3)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise ValueError(f"{name} must be a finite 3x3 matrix, got shape {np.shape(R)}")
    if np.abs(R @ R.T - np.eye(3)).max() > tol or np.linalg.det(R) < 0:
        raise ValueError(f"{name} is not a rotation (R R^T = I, det +1): {np.round(R, 4).tolist()}")
    return R


@dataclass(frozen=True)
class IcaroRobot:
    """Kinematic and lumped dynamic model.

    Args:
        J: 3x3 rotation, q_dot = J v_e.
        q_min, q_max: carriage strokes (m).
        platform_mass, carriage_masses: kg (see the module docstring).
        friction: viscous friction per carriage, N s/m.
        force_max: actuator force limit per carriage, N.
        gravity_load: the carriage forces that hold the robot still (N) as identified on the robot
            (vs_control.icaro_calibration); None: from the lumped model's masses.
    """

    J: np.ndarray
    q_min: np.ndarray
    q_max: np.ndarray
    platform_mass: float
    carriage_masses: np.ndarray
    friction: np.ndarray
    force_max: np.ndarray
    gravity_load: np.ndarray | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "J", check_rotation(self.J, "J"))
        for name in ("q_min", "q_max", "carriage_masses", "friction", "force_max"):
            value = np.broadcast_to(np.asarray(getattr(self, name), dtype=float), (3,)).copy()
            if not np.all(np.isfinite(value)):
                raise ValueError(f"{name} must be finite, got {value.tolist()}")
            object.__setattr__(self, name, value)
        if not np.all(self.q_min < self.q_max):
            raise ValueError(f"strokes need q_min < q_max, got {self.q_min.tolist()} and {self.q_max.tolist()}")
        if self.platform_mass <= 0 or np.any(self.carriage_masses < 0) or np.any(self.force_max <= 0):
            raise ValueError("masses must be positive (carriages may be 0) and force limits positive")
        if self.gravity_load is not None:
            load = np.asarray(self.gravity_load, dtype=float)
            if load.shape != (3,) or not np.all(np.isfinite(load)) or np.any(np.abs(load) > self.force_max):
                raise ValueError(f"gravity_load must be 3 finite forces within force_max {self.force_max.tolist()} N, "
                                 f"got {np.round(load, 3).tolist()}")
            object.__setattr__(self, "gravity_load", load)

    @classmethod
    def from_params(cls, p: dict, prefix: str = "robot.") -> "IcaroRobot":
        """From flat parameters (config/icaro.yaml): robot.J (9 values, row-major), robot.q_min, ...

        robot.gravity_load (optional), 3 forces from a calibration file, overrides the model's; absent,
        empty or all NaN means from the model (NaN, because rclpy cannot declare an empty list as a
        double array that a file's values could then override).
        """
        load = p.get(prefix + "gravity_load")
        if load is not None and (len(load) == 0 or np.all(np.isnan(np.asarray(load, float)))):
            load = None
        try:
            return cls(np.asarray(p[prefix + "J"], float).reshape(3, 3), p[prefix + "q_min"], p[prefix + "q_max"],
                       float(p[prefix + "platform_mass"]), p[prefix + "carriage_masses"], p[prefix + "friction"],
                       p[prefix + "force_max"], load)
        except KeyError as exc:
            raise ValueError(f"I.Ca.Ro. parameter missing: {exc.args[0]}") from None

    @property
    def mass_matrix(self) -> np.ndarray:
        return np.diag(self.platform_mass + self.carriage_masses)

    def gravity(self, q: ArrayLike | None = None) -> np.ndarray:
        """g(q), the carriage forces that hold the robot still (constant for this lumped model): the
        identified load if one was given, else the model's."""
        if self.gravity_load is not None:
            return self.gravity_load.copy()
        return self.model_gravity()

    def model_gravity(self) -> np.ndarray:
        """The lumped model's gravity load, -(m_p + m_i) a_i . g_e, whatever was identified."""
        return -(self.platform_mass + self.carriage_masses) * (self.J @ GRAVITY_E)

    def position(self, q: ArrayLike) -> np.ndarray:
        """Platform position p = J^T q (F_e axes)."""
        return self.J.T @ np.asarray(q, dtype=float)

    def joints(self, p: ArrayLike) -> np.ndarray:
        """Inverse kinematics q = J p; raises if a carriage would leave its stroke."""
        q = self.J @ np.asarray(p, dtype=float)
        out = np.flatnonzero((q < self.q_min) | (q > self.q_max))
        if out.size:
            raise ValueError(f"carriages {out.tolist()} out of stroke at p = {np.round(p, 4).tolist()}: "
                             f"q = {np.round(q, 4).tolist()}")
        return q

    def acceleration(self, q: ArrayLike, q_dot: ArrayLike, tau: ArrayLike) -> np.ndarray:
        """Forward dynamics q_ddot = M^-1 (tau - g - f q_dot), with tau saturated at the force limits; g is the
        model's (the physics of its masses), not an identified load, which is what a controller believes."""
        tau = np.clip(np.asarray(tau, dtype=float), -self.force_max, self.force_max)
        g = self.model_gravity()
        return (tau - g - self.friction * np.asarray(q_dot, dtype=float)) / np.diag(self.mass_matrix)


def rotation_from_axis_moves(moves_e: ArrayLike, target_shift_c: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """R_e^c from platform moves and the target displacements the camera saw (eq. 1), made orthonormal.

    Args:
        moves_e: (K,3) platform displacements in F_e (the seed: one along each axis, K = 3).
        target_shift_c: (K,3) displacement of the target's estimated position in F_c for each move.
    Returns:
        (raw, R): the least-squares matrix (for axis moves exactly eq. 1, r_ij = -c_delta_i / e_delta_j)
        and the nearest rotation to it (the seed's Matlab optimisation).
    """
    D = np.asarray(moves_e, dtype=float)
    C = np.asarray(target_shift_c, dtype=float)
    if D.shape != C.shape or D.ndim != 2 or D.shape[1] != 3:
        raise ValueError(f"need matching (K,3) moves and shifts, got {D.shape} and {C.shape}")
    if np.linalg.matrix_rank(D, tol=1e-9) < 3:
        raise ValueError("the moves must span all three axes")
    # the target moves opposite to the camera: c_delta = -R_e^c e_delta, for every move
    raw = -np.linalg.lstsq(D, C, rcond=None)[0].T
    return raw, nearest_rotation(raw)


def translation_interaction_matrix(xy: ArrayLike, depth: ArrayLike) -> np.ndarray:
    """L_s of eq. 6: the point interaction matrix's three translational columns (the camera cannot turn)."""
    return FeaturePoint2D(xy, depth).interaction()[:, :3]


class PositionPD:
    """PBVS of section 4.1: tau = g^ + J R_c^e F_c, F_c = K_P (t_B - t_d) - K_D v_c, all in F_c.

    t_d is the target centre's position in F_c when grasping. The seed's error is c_e = t_d - t_B; the
    force is along -c_e because the target moves opposite to the camera (its rate is -v_c).
    """

    def __init__(self, robot: IcaroRobot, R_e_c: ArrayLike, t_d: ArrayLike, kp: ArrayLike, kd: ArrayLike,
                 gravity_compensation: bool = True) -> None:
        self.robot, self.R_e_c = robot, check_rotation(R_e_c, "R_e_c", tol=1e-4)
        self.t_d = np.asarray(t_d, dtype=float)
        self.kp, self.kd = _positive_gains(kp, 3, "kp"), _positive_gains(kd, 3, "kd")
        self.gravity_compensation = gravity_compensation

    def torque(self, t_B: ArrayLike, q_dot: ArrayLike) -> np.ndarray:
        v_c = self.R_e_c @ self.robot.J.T @ np.asarray(q_dot, dtype=float)
        F_c = self.kp * (np.asarray(t_B, dtype=float) - self.t_d) - self.kd * v_c
        g = self.robot.gravity() if self.gravity_compensation else 0.0
        return g + self.robot.J @ self.R_e_c.T @ F_c


class ImagePD:
    """IBVS of section 4.2, eq. 8: tau = g^ + J R_c^e M (K_P (s_d - s) - K_D L R_e^c J^T q_dot).

    L is the constant L_s(s_d, Z_d) of eq. 6; s are metric (normalised) image coordinates, (N,2).
    ``mapping`` chooses M: ``pinv``, the L^+ of eq. 7 that the text calls "the matrix of interest" and
    says is used, constant at (s_d, Z_d); or ``transpose``, the L^T that eq. 8 prints. With L^T the
    stiffness along the optical axis is about 1/300 of the lateral one for a 30 mm target seen by a
    16 mm lens (the points lie close to the axis), so the approach in depth crawls; with L^+ the
    loop near the goal is the Cartesian PD K_P, K_D in F_c. The gains are per image coordinate.
    """

    def __init__(self, robot: IcaroRobot, R_e_c: ArrayLike, s_d: ArrayLike, z_d: ArrayLike, kp: ArrayLike,
                 kd: ArrayLike, gravity_compensation: bool = True, mapping: str = "pinv") -> None:
        self.robot, self.R_e_c = robot, check_rotation(R_e_c, "R_e_c", tol=1e-4)
        # the seed's constant L_s(s_d, Z_d) is the task's DESIRED interaction; the PD gains replace lambda
        self.task = ServoTask(FeaturePoint2D(s_d, z_d), gain=1.0, interaction=Interaction.DESIRED)
        self.s_d = self.task.desired[0].points
        self.L = self.task.interaction_matrix()[:, :3]  # the platform only translates
        if mapping not in ("pinv", "transpose"):
            raise ValueError(f"mapping must be 'pinv' or 'transpose', got {mapping!r}")
        self.M = pseudo_inverse(self.L) if mapping == "pinv" else self.L.T
        n = self.L.shape[0]
        self.kp, self.kd = _positive_gains(kp, n, "kp"), _positive_gains(kd, n, "kd")
        self.gravity_compensation = gravity_compensation

    def torque(self, s: ArrayLike, q_dot: ArrayLike) -> np.ndarray:
        s = np.asarray(s, dtype=float).reshape(-1, 2)
        if s.shape != self.s_d.shape:
            raise ValueError(f"expected {len(self.s_d)} points, got {len(s)}")
        self.task.set_current(FeaturePoint2D(s))
        v_c = self.R_e_c @ self.robot.J.T @ np.asarray(q_dot, dtype=float)
        F_c = self.M @ (-self.kp * self.task.error() - self.kd * (self.L @ v_c))
        g = self.robot.gravity() if self.gravity_compensation else 0.0
        return g + self.robot.J @ self.R_e_c.T @ F_c


def _positive_gains(k: ArrayLike, n: int, name: str) -> np.ndarray:
    k = np.broadcast_to(np.asarray(k, dtype=float), (n,)).copy()
    if not np.all(np.isfinite(k)) or np.any(k <= 0):
        raise ValueError(f"{name} must be positive (the seed: positive diagonal gains), got {k.tolist()}")
    return k
