"""The I.Ca.Ro. vision unit's processing (seed 002, sections 2.2 and 3.2): a camera frame to the four centroids.

The seed's NI CVS-1456 blurs each frame, thresholds it between "dark" and "bright" and runs a particle
analysis to the centroids of the target's four white circles (5 mm, on a 30 mm square), which it sends
to the controller over the serial link of vs_drivers.cvs_link. The steps here are vs_perception.blobs'
(``blur_kernel``, bright polarity, binary centroids as a particle analysis computes them); the order
is the blob tracker's, TL, TR, BR, BL on screen when first seen and then followed from frame to frame,
which is the order of vs_perception.pose.circle_points that p4p_pose reads. Centroids are undistorted
with the camera_info's coefficients: P4P takes undistorted pixels.

Only four particles of a circle's size, none cut by the image border, make a result. Anything else is
a lost target with its reason, in the link's vocabulary (:class:`Status`), so three circles, merged
circles or a circle at the image edge never come out as four points. The P4P pose and the FIR filter of
t_B are the controller's (section 4.1: the CVS sends centroids, the controller solves the pose).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vs_common.camera_model import PinholeCamera
from vs_drivers.cvs_link import Status
from vs_perception.blobs import BlobDetection, BlobParams, BlobTracker, find_blobs

N_CIRCLES = 4
# The seed gives no values. A 3x3 smoothing is NI Vision's default low-pass kernel; the circles render
# at 190-246 grey on the target's black top (7), so mid-grey splits them; at the grasp (0.25 m) a
# circle covers 6400 px, at 0.15 m 18000, at 1 m 400; a binary centroid is the particle analysis'
# (the coverage-weighted one follows the renderer's highlight, up to 1.2 px off at the grasp).
CVS_BLOBS = dict(blur_kernel=3, threshold=128, polarity="bright", min_area=100.0, max_area=20000.0, centroid="mask")
# counters of the results, by kind (what :attr:`CvsResult.kind` may be)
KINDS = ("ok", "no_particle", "wrong_count", "merged", "at_border", "camera_fault")
# camera_info distortion models the unit undistorts, with their number of coefficients (ROS's image_geometry)
DISTORTION_MODELS = {"plumb_bob": 5, "rational_polynomial": 8}
# px an undistorted centroid may miss its pixel when distorted back: cv2.undistortPoints' iterations invert a
# real lens's coefficients to a few thousandths of a pixel, even in the corners (k1 -0.4, 320x240 at f 400:
# 0.005 px); coefficients no lens has (k1 = 1e6) do not converge, and their "undistorted" centroids are garbage
ROUND_TRIP_PX = 0.05


@dataclass(frozen=True)
class CvsResult:
    """The unit's verdict on one frame: the four ordered centroids (pixels, undistorted) when ``status`` is
    OK, else none; ``kind`` refines the status for the counters (``merged`` is a WRONG_COUNT)."""

    status: Status
    kind: str
    reason: str
    points: np.ndarray

    @property
    def ok(self) -> bool:
        return self.status is Status.OK


def distortion_from_info(msg) -> np.ndarray:
    """The distortion coefficients of a sensor_msgs/CameraInfo (empty when it has none); ValueError for a
    model the unit cannot undistort or coefficients that are not finite."""
    d = np.asarray(msg.d, dtype=float).reshape(-1)
    if not np.all(np.isfinite(d)):
        raise ValueError(f"CameraInfo distortion coefficients are not finite: {d.tolist()}")
    if not d.any():
        return np.zeros(0)
    expected = DISTORTION_MODELS.get(msg.distortion_model)
    if expected != len(d):
        raise ValueError(f"CameraInfo distortion {msg.distortion_model!r} with {len(d)} coefficients: the unit "
                         f"undistorts {', '.join(f'{m} ({n})' for m, n in DISTORTION_MODELS.items())}")
    return d


def undistort(points: np.ndarray, camera: PinholeCamera, distortion: np.ndarray) -> np.ndarray:
    """Pixels (N,2) of a lens with ``distortion`` to those of the pin-hole ``camera`` (unchanged without any)."""
    if len(points) == 0 or len(distortion) == 0:
        return points
    return cv2.undistortPoints(points.reshape(-1, 1, 2), camera.K, distortion, P=camera.K).reshape(-1, 2)


def distort(points: np.ndarray, camera: PinholeCamera, distortion: np.ndarray) -> np.ndarray:
    """Pixels (N,2) of the pin-hole ``camera`` to those of the lens with ``distortion``: undistort's inverse."""
    if len(points) == 0 or len(distortion) == 0:
        return points
    rays = np.column_stack([(points - [camera.cx, camera.cy]) / [camera.fx, camera.fy], np.ones(len(points))])
    pixels, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), camera.K, distortion)
    return pixels.reshape(-1, 2)


class VisionUnit:
    """The CVS's processing, frame by frame, with the blob tracker's memory of the order.

    Args:
        blobs: the pipeline's parameters (:data:`CVS_BLOBS` are the unit's).
        max_jump: see :class:`BlobTracker` (None: never re-ordered).
        reset_after_lost: lost frames in a row after which the order is worked out afresh.
    """

    def __init__(self, blobs: BlobParams, max_jump: float | None, reset_after_lost: int) -> None:
        if reset_after_lost < 1:
            raise ValueError(f"reset_after_lost must be at least 1, got {reset_after_lost}")
        self.blobs = blobs
        self.tracker = BlobTracker(N_CIRCLES, max_jump)
        self.reset_after_lost = reset_after_lost
        self.lost_run = 0

    def process(self, image: np.ndarray, camera: PinholeCamera, distortion: np.ndarray) -> CvsResult:
        """The verdict on a mono8 or rgb8 ``image`` of ``camera`` (ValueError for other arrays)."""
        height, width = image.shape[:2]
        if (width, height) != (camera.width, camera.height):
            return self.fault(f"image {width}x{height}, camera_info {camera.width}x{camera.height}")
        detection = find_blobs(image, self.blobs)
        points = undistort(detection.points, camera, distortion)
        if not np.all(np.isfinite(points)) or not np.all((points >= 0) & (points <= [width, height])):
            # sane coefficients move a circle's centre a few pixels, never off the sensor
            return self.fault(f"camera_info's distortion puts centroids at {np.round(points, 1).tolist()}")
        if len(points) and len(distortion):
            miss = float(np.abs(distort(points, camera, distortion) - detection.points).max())
            if not miss <= ROUND_TRIP_PX:
                return self.fault(f"camera_info's distortion cannot be undone at the centroids: distorted back, "
                                  f"they miss by {miss:.3g} px")
        if len(points) != N_CIRCLES:
            return self._lost(_refusal(detection, len(points), self.blobs))
        self.lost_run = 0
        return CvsResult(Status.OK, "ok", self.tracker.reason, self.tracker.update(points))

    def fault(self, reason: str) -> CvsResult:
        """A frame that could not be looked at (bad image, no camera_info): a CAMERA_FAULT, counted as lost."""
        return self._lost(CvsResult(Status.CAMERA_FAULT, "camera_fault", reason, np.zeros((0, 2))))

    def _lost(self, result: CvsResult) -> CvsResult:
        self.lost_run += 1
        if self.lost_run == self.reset_after_lost:
            self.tracker.reset()
        return result


def _refusal(detection: BlobDetection, found: int, blobs: BlobParams) -> CvsResult:
    """Why ``found`` (not 4) particles make no result; the first reason that applies."""
    none = np.zeros((0, 2))
    cut = _border_particles(detection.mask, blobs)
    if cut:
        return CvsResult(Status.AT_BORDER, "at_border", f"{cut} particle(s) of a circle's size cut by the image "
                         f"border, {found} whole", none)
    misshapen = detection.rejected["compactness"] + detection.rejected["area_large"]
    if misshapen:
        return CvsResult(Status.WRONG_COUNT, "merged", f"{found} particles and {misshapen} misshapen or too "
                         "large: circles merged", none)
    if found == 0:
        return CvsResult(Status.NO_PARTICLE, "no_particle", "no particle", none)
    return CvsResult(Status.WRONG_COUNT, "wrong_count", f"found {found} particles, expected {N_CIRCLES}", none)


def _border_particles(mask: np.ndarray, blobs: BlobParams) -> int:
    """Components of the binary ``mask`` touching the image border with an area a circle may have (a larger
    one is the background beyond the target, not a circle). Labelling the whole image costs a few ms: only
    lost frames pay it."""
    _, _, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    x, y, w, h, area = stats[1:].T
    height, width = mask.shape
    at_border = (x == 0) | (y == 0) | (x + w == width) | (y + h == height)
    return int(np.count_nonzero(at_border & (area >= blobs.min_area) & (area <= blobs.max_area)))
