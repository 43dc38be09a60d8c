"""The visual servo task: e = s - s*, v = -lambda L+ e (seed 000 section 4, seed 003 eq. 14), as ViSP's vpServo.

A task stacks one or more features (:mod:`vs_control.features`), each with its goal. Per frame the caller
gives the current features (:meth:`ServoTask.set_current`) and asks for

* :meth:`ServoTask.velocity`: the screw of the features' frame, v = -lambda L+ e (the eye-in-hand law,
  seed 003 eq. 14; seed 000's first stage), or
* :meth:`ServoTask.joint_velocity`: joint rates straight from the features, q_dot = -lambda (L J)+ e with J
  the robot's Jacobian of that frame (ViSP's L cVe eJe), through :func:`~vs_control.joint_mapping.joint_rates`,
  with its damping, null-space secondary task and limit scaling.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike

from vs_control.features import Feature, FeaturePoint2D, Interaction
from vs_control.joint_mapping import NO_DAMPING, Damping, JointRates, joint_rates, pseudo_inverse


class ServoTask:
    """e = s - s* of stacked features, and the laws on it.

    Args:
        desired: the goal feature s* (or a sequence of them, stacked in that order).
        gain: lambda, 1/s; the error decays as exp(-lambda t) where L L+ = I.
        interaction: where L is evaluated (see :class:`~vs_control.features.Interaction`).
        damping: for the pseudo-inverses (see :class:`~vs_control.joint_mapping.Damping`).
        axis_gains: optional (6,) factors on lambda per component of the screw (vx, vy, vz, wx, wy, wz) in the
            features' frame: v = -lambda W L+ e with W = diag(axis_gains). They shape the path, not the goal:
            e.g. a camera that takes out its sideways offset (vx) faster than its depth (vz) comes in along
            its optical axis. None (or all ones) is the plain law.
    """

    def __init__(self, desired: Feature | Sequence[Feature], gain: float,
                 interaction: Interaction | str = Interaction.CURRENT, damping: Damping = NO_DAMPING,
                 axis_gains: ArrayLike | None = None) -> None:
        if not (np.isfinite(gain) and gain > 0):
            raise ValueError(f"gain must be finite and positive, got {gain}")
        self.desired = _as_list(desired)
        self.gain = float(gain)
        self.interaction = Interaction(interaction)
        self.damping = damping
        self.axis_gains = None if axis_gains is None else _axis_factors(axis_gains)
        if self.interaction is Interaction.CURRENT_AT_DESIRED_DEPTH:
            for f in self.desired:
                if not isinstance(f, FeaturePoint2D) or f.depth is None:
                    raise ValueError(f"interaction '{self.interaction.value}' needs image points with their "
                                     f"desired depths, got {type(f).__name__}")
        self.s_star = np.concatenate([f.value for f in self.desired])
        # L(s*, Z*) does not change: computed once, here, so that a goal it cannot be computed for is refused now
        self._L_star = (np.vstack([f.interaction() for f in self.desired])
                        if self.interaction in (Interaction.DESIRED, Interaction.MEAN) else None)
        self.current: list[Feature] | None = None

    def set_current(self, current: Feature | Sequence[Feature]) -> None:
        """The current features, matching the desired ones kind for kind and size for size."""
        self.current = None  # a refused frame must not leave the previous one loaded
        current = _as_list(current)
        if len(current) != len(self.desired):
            raise ValueError(f"expected {len(self.desired)} features, got {len(current)}")
        for c, d in zip(current, self.desired):
            if type(c) is not type(d) or c.value.shape != d.value.shape:
                raise ValueError(f"current {type(c).__name__} of {c.value.size} values does not match the desired "
                                 f"{type(d).__name__} of {d.value.size}")
        self.current = current

    def _current(self) -> list[Feature]:
        if self.current is None:
            raise ValueError("no current features: call set_current() first")
        return self.current

    def error(self) -> np.ndarray:
        """e = s - s*, flat."""
        return np.concatenate([f.value for f in self._current()]) - self.s_star

    def interaction_matrix(self) -> np.ndarray:
        """The L the law uses, one row per component of e."""
        choice = self.interaction
        if choice is Interaction.DESIRED:
            return self._L_star
        current = self._current()
        if choice is Interaction.CURRENT_AT_DESIRED_DEPTH:
            return np.vstack([c.with_depth(d.depth).interaction() for c, d in zip(current, self.desired)])
        L = np.vstack([c.interaction() for c in current])
        return L if choice is Interaction.CURRENT else 0.5 * (L + self._L_star)

    def velocity(self, L: np.ndarray | None = None, axis_gains: ArrayLike | None = None) -> np.ndarray:
        """v = -lambda L+ e: the screw (vx, vy, vz, wx, wy, wz) of the features' frame, in that frame.

        ``L``: :meth:`interaction_matrix` when the caller already has it (it is computed otherwise).
        ``axis_gains``: this frame's factors instead of the task's (a schedule, e.g.
        :func:`vs_control.marco_kinematics.faded_axis_gains`).
        """
        L = self.interaction_matrix() if L is None else L
        w = self.axis_gains if axis_gains is None else _axis_factors(axis_gains)
        v = -self.gain * pseudo_inverse(L, self.damping) @ self.error()
        return v if w is None else w * v

    def joint_velocity(self, robot_jacobian: ArrayLike, limits: ArrayLike | None = None,
                       secondary: ArrayLike | None = None, axis_gains: ArrayLike | None = None) -> JointRates:
        """q_dot = -lambda (L J)+ e (+ the secondary motion in the null space of L J), scaled into ``limits``.

        J (6 x n) maps joint rates to the screw of the features' frame. For a robot with fewer joints than
        the screw has components this is the least-squares joint motion in feature space. The two-stage
        J+ (-lambda L+ e) minimises the screw error in the Euclidean metric of screws instead, which answers
        error components the robot cannot realise about 100x more strongly for MARCO; measurement biases
        then hold it short of the goal (tests/test_marco_closed_loop.py: 5 px in the simulated graph).
        """
        J = np.asarray(robot_jacobian, dtype=float)
        if J.ndim != 2 or J.shape[0] != 6 or not np.all(np.isfinite(J)):
            raise ValueError(f"robot_jacobian must be a finite 6xn matrix, got shape {J.shape}")
        L = self.interaction_matrix()
        w = self.axis_gains if axis_gains is None else _axis_factors(axis_gains)
        # with axis gains, the feature rate wanted is the one the shaped screw would give: L W (-lambda L+ e)
        rate = -self.gain * self.error() if w is None else L @ self.velocity(L, w)
        return joint_rates(L @ J, rate, limits, secondary, self.damping)


def _axis_factors(axis_gains: ArrayLike) -> np.ndarray | None:
    """The checked factors, or None for all ones (the plain law)."""
    w = np.asarray(axis_gains, dtype=float)
    if w.shape != (6,) or not np.all(np.isfinite(w)) or np.any(w <= 0):
        raise ValueError(f"axis_gains must be 6 positive factors, got {w.tolist()}")
    return None if np.all(w == 1.0) else w


def _as_list(features: Feature | Sequence[Feature]) -> list[Feature]:
    items = list(features) if isinstance(features, (list, tuple)) else [features]
    if not items:
        raise ValueError("a task needs at least one feature")
    return items
