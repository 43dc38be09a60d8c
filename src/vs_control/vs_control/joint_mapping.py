"""From a task-space rate to joint rates: one function for every robot of the project.

``joint_rates(A, rate)`` solves A q_dot = rate in the least-squares sense, where A is a robot Jacobian
(rate: a screw) or the composite L J of a visual task (rate: -lambda e). Three things are done the same
way for every robot:

* a pseudo-inverse that drops singular values below ``PINV_RCOND`` of the largest (numpy's default would
  invert round-off into huge commands) and, below ``damping.threshold``, damps the small ones
  (selective damped least squares, Chiaverini 1997), so that near a singularity the command stays bounded
  instead of growing as 1/sigma;
* an optional secondary joint motion z, projected into the null space of A (gradient projection,
  Liegeois 1977): it changes nothing that A sees;
* one uniform scale into the joint speed limits, which keeps the command's direction (clipping each joint
  would not).

``limit_change`` does the same for the change between two commands: a robot whose joints accelerate at
different rates (a wheeled base against a camera head) follows a command only as fast as its slowest
joint, and joints that must move in step (base yaw against pan) then drift apart unless the command
itself changes no faster than each joint can follow.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

# Singular values of A below this fraction of the largest count as zero: numpy's default (1e-15) inverts
# round-off, so that at a singular configuration (the MEAN matrix at a 180 deg rotation about the optical
# axis loses its vz and wz columns) the law would command an arbitrary, huge motion instead of none.
PINV_RCOND = 1e-6


@dataclass(frozen=True)
class Damping:
    """Damped least squares near singularities, relative to the largest singular value sigma_max.

    A singular value sigma below ``threshold`` sigma_max is inverted as sigma / (sigma^2 + mu^2) with
    mu^2 = (max_damping sigma_max)^2 (1 - (sigma / (threshold sigma_max))^2): no damping at the
    threshold, the most at sigma = 0. ``threshold = 0`` is the plain pseudo-inverse.
    """

    threshold: float = 0.0
    max_damping: float = 0.0

    def __post_init__(self) -> None:
        for name in ("threshold", "max_damping"):
            value = getattr(self, name)
            if not (np.isfinite(value) and 0.0 <= value < 1.0):
                raise ValueError(f"damping {name} must be in [0, 1), got {value}")


NO_DAMPING = Damping()


@dataclass(frozen=True)
class JointRates:
    """The answer of :func:`joint_rates`."""

    q_dot: np.ndarray         # joint rates, scaled into the limits
    scale: float              # the factor applied by the limits (1.0: none)
    rank: int                 # singular values kept
    condition: float          # sigma_min / sigma_max of the kept ones (0 when A is zero)


def damped_pinv(A: ArrayLike, damping: Damping = NO_DAMPING) -> tuple[np.ndarray, np.ndarray]:
    """(A+, N): the (damped) pseudo-inverse of A (m x n) and the projector onto A's null space (n x n)."""
    pinv, null, _ = _decompose(A, damping, null_space=True)
    return pinv, null


def pseudo_inverse(A: ArrayLike, damping: Damping = NO_DAMPING) -> np.ndarray:
    """The (damped) pseudo-inverse of A alone: what a law needs when it has no secondary task."""
    return _decompose(A, damping, null_space=False)[0]


def _decompose(A: ArrayLike, damping: Damping, null_space: bool) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """A+, the null-space projector (None unless asked for: it needs the full SVD), and the singular values kept."""
    A = np.asarray(A, dtype=float)
    if A.ndim != 2 or 0 in A.shape or not np.all(np.isfinite(A)):
        raise ValueError(f"A must be a finite, non-empty matrix, got shape {A.shape}")
    U, S, Vt = np.linalg.svd(A, full_matrices=null_space)
    keep = S > PINV_RCOND * S[0] if S[0] > 0 else np.zeros(S.shape, bool)
    inv = np.zeros_like(S)
    inv[keep] = 1.0 / S[keep]
    if damping.threshold > 0 and S[0] > 0:
        eps = damping.threshold * S[0]
        low = keep & (S < eps)
        mu2 = (damping.max_damping * S[0]) ** 2 * (1.0 - (S[low] / eps) ** 2)
        inv[low] = S[low] / (S[low] ** 2 + mu2)
    k = S.size
    pinv = (Vt[:k].T * inv) @ U[:, :k].T
    if not null_space:
        return pinv, None, S[keep]
    null = Vt[int(np.count_nonzero(keep)):]
    return pinv, null.T @ null, S[keep]


def scale_to_limits(q_dot: ArrayLike, limits: ArrayLike) -> tuple[np.ndarray, float]:
    """``q_dot`` divided by one factor so that no component exceeds its limit, and that factor (>= 1)."""
    q = np.asarray(q_dot, dtype=float)
    lim = np.asarray(limits, dtype=float)
    if q.shape != lim.shape or not np.all(np.isfinite(q)):
        raise ValueError(f"joint rates must be finite with one limit each, got {q.tolist()} for {lim.tolist()}")
    if not np.all(lim > 0):
        raise ValueError(f"joint speed limits must be positive, got {lim.tolist()}")
    factor = max(1.0, float(np.max(np.abs(q) / lim)))
    return q / factor, factor


def limit_change(q_dot: ArrayLike, previous: ArrayLike, accel_limits: ArrayLike, dt: float) -> tuple[np.ndarray, float]:
    """``previous`` plus the change to ``q_dot`` divided by one factor, so that no joint's rate changes by
    more than its acceleration limit (``inf``: as fast as asked) allows in ``dt`` seconds, and that
    factor (>= 1; ``inf`` when nothing may change). The change keeps its direction: joints that move
    together stay in step."""
    q = np.asarray(q_dot, dtype=float)
    before = np.asarray(previous, dtype=float)
    accel = np.asarray(accel_limits, dtype=float)
    if not (q.shape == before.shape == accel.shape and np.all(np.isfinite(q)) and np.all(np.isfinite(before))):
        raise ValueError(f"joint rates must be finite with one acceleration limit each, got {q.tolist()} after "
                         f"{before.tolist()} for {accel.tolist()}")
    if not (np.all(accel > 0) and np.isfinite(dt) and dt >= 0):
        raise ValueError(f"acceleration limits must be positive and dt finite and >= 0, got {accel.tolist()}, {dt}")
    change = q - before
    moving = change != 0
    if not moving.any():
        return q, 1.0
    bound = np.full(accel.shape, np.inf)
    finite = np.isfinite(accel)
    bound[finite] = accel[finite] * dt
    bound = bound[moving]
    if np.any(bound == 0):
        return before.copy(), np.inf
    factor = max(1.0, float(np.max(np.abs(change[moving]) / bound)))
    return before + change / factor, factor


def followed(measured: ArrayLike, command: ArrayLike, accel_limits: ArrayLike, elapsed: ArrayLike) -> np.ndarray:
    """The rates joints reach from ``measured`` after ``elapsed`` s (one per joint, or one for all) of
    following ``command`` at their acceleration limits (``inf``: at once, for any time > 0): where they are
    now when the measurement is that old."""
    m = np.asarray(measured, dtype=float)
    c = np.asarray(command, dtype=float)
    accel = np.asarray(accel_limits, dtype=float)
    age = np.broadcast_to(np.asarray(elapsed, dtype=float), m.shape)
    if not (m.shape == c.shape == accel.shape and np.all(np.isfinite(m)) and np.all(np.isfinite(c))):
        raise ValueError(f"rates must be finite with one acceleration limit each, got {m.tolist()} toward "
                         f"{c.tolist()} for {accel.tolist()}")
    if not (np.all(accel > 0) and np.all(np.isfinite(age)) and np.all(age >= 0)):
        raise ValueError(f"acceleration limits must be positive and times finite and >= 0, got {accel.tolist()}, "
                         f"{age.tolist()}")
    reach = np.where(age > 0, accel, 0.0) * np.where(np.isinf(accel), 1.0, age)  # inf * 0 is not 0 in floats
    return m + np.clip(c - m, -reach, reach)


def joint_rates(A: ArrayLike, rate: ArrayLike, limits: ArrayLike | None = None,
                secondary: ArrayLike | None = None, damping: Damping = NO_DAMPING) -> JointRates:
    """q_dot = A+ rate + N secondary, scaled uniformly into ``limits``.

    Args:
        A: (m,n) robot Jacobian or composite task matrix L J.
        rate: (m,) wanted rate of what A maps to.
        limits: (n,) joint speed limits; None: no scaling.
        secondary: (n,) joint motion wanted besides, e.g. -k grad H(q) of a joint-limit cost; only its
            component in A's null space is kept.
        damping: see :class:`Damping`.
    """
    A = np.asarray(A, dtype=float)
    r = np.asarray(rate, dtype=float)
    if A.ndim != 2:
        raise ValueError(f"A must be a matrix, got shape {A.shape}")
    if r.shape != (A.shape[0],) or not np.all(np.isfinite(r)):
        raise ValueError(f"rate must be a finite ({A.shape[0]},) vector, got {r.tolist()}")
    pinv, null, kept = _decompose(A, damping, null_space=secondary is not None)
    q = pinv @ r
    if secondary is not None:
        z = np.asarray(secondary, dtype=float)
        if z.shape != (A.shape[1],) or not np.all(np.isfinite(z)):
            raise ValueError(f"secondary must be a finite ({A.shape[1]},) vector, got {z.tolist()}")
        q = q + null @ z
    scale = 1.0
    if limits is not None:
        q, scale = scale_to_limits(q, limits)
    return JointRates(q, scale, int(kept.size), float(kept[-1] / kept[0]) if kept.size else 0.0)
