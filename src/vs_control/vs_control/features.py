"""Visual features, one class per kind, in ViSP's vocabulary: a value s and an interaction matrix L.

Every feature here stacks N points of one kind: ``value`` is the flat vector s (points one after the
other, as the seeds stack them) and ``interaction()`` the matching rows of L, so that s_dot = L v for
the velocity screw v = (vx, vy, vz, wx, wy, wz) of the feature's frame, expressed in that frame, the
scene being static. :class:`~vs_control.servo_task.ServoTask` turns a current and a desired feature
into a command.

Which seed equation each class implements is in its docstring:

* :class:`FeaturePoint2D`: an image point; seed 000 section 3 (its 8x6 matrix), seed 002 eq. 6,
  seed 003 eq. 5.
* :class:`FeaturePoint3D`: a point's estimated coordinates; seed 003 eq. 3 and eq. 8.
* :class:`FeatureStereoPoint`: a point's raw left and right pixels; seed 003 eq. 1 and eq. 4-7.
* :class:`FeatureDisparityPoint`: 2-D point plus disparity; seed 003 eq. 10-13.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike

from vs_common.camera_model import PinholeCamera
from vs_control.interaction import as_depths, as_points, pixel_interaction_matrix, point_interaction_matrix
from vs_control.stereo_rig import ParallelStereoRig


MIN_SEPARATION_PX = 2.0  # two blob centres closer than this are one blob seen twice


def check_image_points(points: np.ndarray, width: int, height: int, image: str = "image") -> None:
    """ValueError unless the (N,2) pixels all lie in a ``width`` x ``height`` image and no two of them coincide
    (``image`` names it in the messages)."""
    u, v = points[:, 0], points[:, 1]
    if np.any((u < 0) | (u > width) | (v < 0) | (v > height)):
        raise ValueError(f"features outside the {width}x{height} {image}: {np.round(points, 1).tolist()}")
    gaps = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=2)
    np.fill_diagonal(gaps, np.inf)
    if gaps.min() < MIN_SEPARATION_PX:
        raise ValueError(f"two features lie within {MIN_SEPARATION_PX} px of each other in the {image}")


MIN_SPREAD = 0.1  # the narrowest spread of a point pattern, as a share of its widest (a square seen 60 deg off: 0.5)


def check_spread(points: np.ndarray, image: str = "image") -> None:
    """ValueError if the (N,2) points lie on one line, or nearly: the interaction matrix of collinear points
    loses rank, and a law would answer noise across that line with its whole gain (``image`` names it)."""
    extent = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
    if extent[-1] < MIN_SPREAD * extent[0]:
        raise ValueError(f"the features lie on one line in the {image} (spread {extent[-1] / extent[0]:.3f} of "
                         f"their extent, at least {MIN_SPREAD}): {np.round(points, 1).tolist()}")


class Interaction(str, Enum):
    """Where a task evaluates L, with ViSP's (vpServo) meanings.

    * ``current``: L(s, Z), at the current features and their current depths.
    * ``desired``: L(s*, Z*), at the goal; constant.
    * ``mean``: (L(s, Z) + L(s*, Z*)) / 2.
    * ``current_at_desired_depth``: L(s, Z*), the current image points with the goal's depths: seed 000's
      choice (section 3, "the depth z is used as z = z_d"), for features that have a depth to replace
      (:class:`FeaturePoint2D`). It is ViSP's CURRENT fed Z*.
    """

    CURRENT = "current"
    DESIRED = "desired"
    MEAN = "mean"
    CURRENT_AT_DESIRED_DEPTH = "current_at_desired_depth"


class Feature(Protocol):
    """What a task needs of a feature."""

    @property
    def value(self) -> np.ndarray: ...

    def interaction(self) -> np.ndarray: ...


def skew(p: ArrayLike) -> np.ndarray:
    """[p]x, the matrix of the cross product p x ."""
    x, y, z = np.asarray(p, dtype=float)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def velocity_twist_matrix(R_e_j: ArrayLike, p_e_j: ArrayLike) -> np.ndarray:
    """M_e^j of seed 003 eq. 6-7: F_e's screw (in F_e) -> that of a frame F_j rigidly attached to it (in F_j).

    Args:
        R_e_j: orientation of F_j in F_e (columns: F_j's axes in F_e).
        p_e_j: origin of F_j in F_e.
    The seed writes M = (R  [t]x R; 0  R) with R the rotation from F_e to F_j (our R_e_j transposed)
    and t the origin of F_e in F_j (-R p_e_j); the two forms are equal.
    """
    R = np.asarray(R_e_j, dtype=float).T
    t = -R @ np.asarray(p_e_j, dtype=float)
    M = np.zeros((6, 6))
    M[:3, :3] = M[3:, 3:] = R
    M[:3, 3:] = skew(t) @ R
    return M


def _linear_point_interaction(A: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Rows (-A, A [P_i]x) per point for s_i = A P_i: a static point seen from a frame moving with (v, w)
    has dP/dt = -v - w x P = -v + [P]x w."""
    return np.vstack([np.hstack((-A, A @ skew(p))) for p in P])


@dataclass(frozen=True)
class FeaturePoint2D:
    """N image points: seed 000 section 3 (the 8x6 matrix of its four points), seed 002 eq. 6 (whose
    translational columns I.Ca.Ro. uses) and seed 003 eq. 5 (in pixels).

    Args:
        points: (N,2) normalized coordinates x = X/Z, y = Y/Z, or pixels when ``camera`` is given.
        depth: Z of each point (metres, scalar or (N,)); only L needs it.
        camera: the intrinsics when the points are pixels (then L maps to pixels per second).
    """

    points: np.ndarray
    depth: np.ndarray | None = None
    camera: PinholeCamera | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "points", as_points(self.points, "points"))
        if self.depth is not None:
            object.__setattr__(self, "depth", as_depths(self.depth, len(self.points)))

    @property
    def value(self) -> np.ndarray:
        return self.points.ravel()

    def with_depth(self, depth: ArrayLike) -> "FeaturePoint2D":
        """The same image points at other depths (seed 000's L(s, Z*))."""
        return FeaturePoint2D(self.points, depth, self.camera)

    def interaction(self) -> np.ndarray:
        """(2N,6): rows [-1/Z, 0, x/Z, xy, -(1+x^2), y] and [0, -1/Z, y/Z, 1+y^2, -xy, -x] per point,
        scaled by fx, fy for pixels."""
        if self.depth is None:
            raise ValueError("the interaction matrix of image points needs their depths")
        if self.camera is None:
            return point_interaction_matrix(self.points, self.depth)
        return pixel_interaction_matrix(self.points, self.depth, self.camera)


@dataclass(frozen=True)
class FeaturePoint3D:
    """N points' coordinates in the feature frame (seed 003 eq. 3, from a stereo rig), L of eq. 8:
    (-I_3  [P_i]x) per point."""

    points: np.ndarray

    def __post_init__(self) -> None:
        P = np.asarray(self.points, dtype=float)
        if P.ndim == 1 and P.size % 3 == 0:
            P = P.reshape(-1, 3)
        if P.ndim != 2 or P.shape[1] != 3 or len(P) == 0 or not np.all(np.isfinite(P)):
            raise ValueError(f"points must be finite (N,3), got shape {np.shape(self.points)}")
        object.__setattr__(self, "points", P)

    @classmethod
    def from_stereo(cls, rig: ParallelStereoRig, measurements: ArrayLike) -> "FeaturePoint3D":
        """Eq. 3: triangulated from (N,4) measurements; refuses points without a positive disparity."""
        return cls(rig.triangulate(measurements))

    @property
    def value(self) -> np.ndarray:
        return self.points.ravel()

    def interaction(self) -> np.ndarray:
        return _linear_point_interaction(np.eye(3), self.points)


@dataclass(frozen=True)
class FeatureStereoPoint:
    """N points' raw pixels in both cameras of a parallel rig, (u_l, v_l, u_r, v_r) each: seed 003 eq. 1,
    with L of eq. 4: each camera's point matrix (eq. 5, the depth from the stereo estimate of eq. 3) times
    the screw transformation M_e^j (eq. 6-7) from the rig frame F_e to that camera."""

    rig: ParallelStereoRig
    measurements: np.ndarray

    def __post_init__(self) -> None:
        m = np.asarray(self.measurements, dtype=float)
        self.rig.triangulate(m)  # validates, and refuses points without a positive disparity
        object.__setattr__(self, "measurements", m.reshape(-1, 4))

    @property
    def value(self) -> np.ndarray:
        return self.measurements.ravel()

    def interaction(self) -> np.ndarray:
        m, rig = self.measurements, self.rig
        depth = rig.triangulate(m)[:, 2]  # the same in both cameras: their axes are parallel
        L = np.empty((4 * len(m), 6))
        for side, columns, row in (("left", slice(0, 2), 0), ("right", slice(2, 4), 2)):
            M = velocity_twist_matrix(np.eye(3), rig.camera_positions()[side])
            Lj = pixel_interaction_matrix(m[:, columns], depth, rig.camera) @ M
            L[row::4], L[row + 1::4] = Lj[0::2], Lj[1::2]
        return L


class DisparityForm(str, Enum):
    """How :class:`FeatureDisparityPoint` takes its pixels.

    * ``centred``: pixels relative to the principal point and the last component in focal lengths,
      s = ((u_l-u0 + u_r-u0)/d, (v_l-v0 + v_r-v0)/d, Fu/d) = (2X/b, 2 Fv Y/(Fu b), Z/b): each component
      weighs its coordinate alike, as the 3-D points do.
    * ``printed``: seed 003's eq. 10 as printed, s = ((u_l + u_r)/d, (v_l + v_r)/d, 1/d), uncentred: depth
      enters the first two components through u0 and v0, and the third weighs it 600x less than they weigh
      X (Fu = 300): a stable equilibrium away from the goal (tests/test_disparity_equilibrium.py).
    """

    CENTRED = "centred"
    PRINTED = "printed"


@dataclass(frozen=True)
class FeatureDisparityPoint:
    """N points as 2-D coordinates plus stereo disparity d = u_l - u_r: seed 003 eq. 10-11, s_i = A P_i,
    with L of eq. 12, written compactly as eq. 13: (-A  A [A^-1 s_i]x).

    ``form`` chooses A (see :class:`DisparityForm`): ``printed`` is the seed's, whose u0, v0 terms mix each
    point's depth into its first two components; ``centred`` is diag(2/b, 2 Fv/(b Fu), 1/b). Both are
    linear in P, so eq. 13 holds for either.
    """

    rig: ParallelStereoRig
    measurements: np.ndarray
    form: DisparityForm = DisparityForm.CENTRED

    def __post_init__(self) -> None:
        object.__setattr__(self, "form", DisparityForm(self.form))
        m = np.asarray(self.measurements, dtype=float)
        object.__setattr__(self, "_points", self.rig.triangulate(m))
        object.__setattr__(self, "measurements", m.reshape(-1, 4))

    @property
    def A(self) -> np.ndarray:
        rig = self.rig
        if self.form is DisparityForm.PRINTED:
            return rig.A
        b, fu, fv = rig.baseline, rig.fu, rig.fv
        return np.diag([2.0 / b, 2.0 * fv / (b * fu), 1.0 / b])

    @property
    def value(self) -> np.ndarray:
        return (self._points @ self.A.T).ravel()

    def interaction(self) -> np.ndarray:
        return _linear_point_interaction(self.A, self._points)


class StereoFeature(str, Enum):
    """The three feature vectors of seed 003, by their parameter names."""

    STEREO_2D = "stereo_2d"
    POINTS_3D = "points_3d"
    DISPARITY = "disparity"


def stereo_feature(kind: StereoFeature | str, rig: ParallelStereoRig, measurements: ArrayLike,
                   disparity_form: DisparityForm | str = DisparityForm.CENTRED) -> Feature:
    """The feature of ``kind`` built from (N,4) stereo measurements (u_l, v_l, u_r, v_r per point)."""
    kind = StereoFeature(kind)
    if kind is StereoFeature.STEREO_2D:
        return FeatureStereoPoint(rig, measurements)
    if kind is StereoFeature.POINTS_3D:
        return FeaturePoint3D.from_stereo(rig, measurements)
    return FeatureDisparityPoint(rig, measurements, DisparityForm(disparity_form))
