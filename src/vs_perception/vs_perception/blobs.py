"""Blob features of the MARCO target (seed 000, section 6).

The seed's pipeline, one function per step: binarisation (threshold 100),
noise removal, region segmentation by area and compactness, blob centres,
ordering of the blobs.  Image coordinates are pixels, u to the right, v down,
with pixel centres at integer coordinates (OpenCV's convention).

The seed does not say whether its blobs are darker or brighter than the
background; ``Polarity`` makes it a parameter.  The default, DARK, is the
usual printed target (black discs on white paper).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from functools import lru_cache

import cv2
import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import linear_sum_assignment


class Polarity(str, Enum):
    """Whether blobs are darker (DARK) or brighter (BRIGHT) than the threshold."""

    DARK = "dark"
    BRIGHT = "bright"


class CentroidMethod(str, Enum):
    """How a blob's centre is measured.

    COVERAGE weighs every pixel near the blob by its estimated coverage,
    ``(I - background) / (blob level - background)`` clipped to [0, 1], so the
    anti-aliased rim counts by how much of each pixel the blob covers: about
    0.05 px worst case on an anti-aliased disc of radius 4-20 px, where the
    binary MASK moments err up to 0.2 px (measured in tests/test_blobs.py).
    """

    COVERAGE = "coverage"
    MASK = "mask"


@dataclass(frozen=True)
class BlobParams:
    """Parameters of :func:`detect_blobs`.

    Attributes:
        blur_kernel: size in pixels (odd) of the Gaussian blur before the binarisation, as the I.Ca.Ro.
            vision unit does it (seed 002, section 3.2); 1 = no blur (MARCO's pipeline has none).
            Everything after it, the centroids too, sees the blurred image.
        threshold: grey level of the binarisation, 0-255 (seed: 100).  DARK
            blobs are the pixels below it, BRIGHT blobs the pixels above it.
        polarity: see :class:`Polarity`.
        opening_kernel: diameter in pixels of the elliptic structuring element of
            the morphological opening that removes specks (1 = no filtering).
        min_area, max_area: accepted blob area, pixels (after opening).
        min_compactness, max_compactness: accepted compactness (see :func:`compactness`).
            The default 0.8 keeps digital discs (0.87-0.92 for radii of 3-40 px)
            and discs seen obliquely down to an aspect of 0.65 (0.83), and drops
            2:1 ellipses (0.75) and bars.
        reject_border: drop blobs touching the image border (their centre is biased).
        centroid: see :class:`CentroidMethod`.
    """

    blur_kernel: int = 1
    threshold: int = 100
    polarity: Polarity = Polarity.DARK
    opening_kernel: int = 3
    min_area: float = 20.0
    max_area: float = 50000.0
    min_compactness: float = 0.8
    max_compactness: float = 1.0
    reject_border: bool = True
    centroid: CentroidMethod = CentroidMethod.COVERAGE

    def __post_init__(self) -> None:
        if not 0 <= self.threshold <= 255:
            raise ValueError(f"threshold must be in 0..255, got {self.threshold}")
        if int(self.blur_kernel) != self.blur_kernel or self.blur_kernel < 1 or self.blur_kernel % 2 == 0:
            raise ValueError(f"blur_kernel must be a positive odd integer, got {self.blur_kernel}")
        object.__setattr__(self, "polarity", Polarity(self.polarity))
        object.__setattr__(self, "centroid", CentroidMethod(self.centroid))
        if int(self.opening_kernel) != self.opening_kernel or self.opening_kernel < 1:
            raise ValueError(f"opening_kernel must be a positive integer, got {self.opening_kernel}")
        if not 0 <= self.min_area <= self.max_area:
            raise ValueError(f"need 0 <= min_area <= max_area, got {self.min_area}, {self.max_area}")
        if not 0 <= self.min_compactness <= self.max_compactness:
            raise ValueError("need 0 <= min_compactness <= max_compactness, got "
                             f"{self.min_compactness}, {self.max_compactness}")


@dataclass(frozen=True)
class Blob:
    """One accepted blob.

    Attributes:
        centroid: (u, v) sub-pixel centre, pixels.
        area: pixel count of the component after opening.
        compactness: 4 pi A / P^2 of its outer boundary polygon.
        bbox: (x, y, width, height) of the component, pixels.
    """

    centroid: tuple[float, float]
    area: float
    compactness: float
    bbox: tuple[int, int, int, int]


@dataclass
class BlobDetection:
    """Everything :func:`find_blobs` measured, for diagnostics.

    Attributes:
        blobs: accepted blobs, in raster order of their first pixel (not yet ordered).
        candidates: connected components after noise removal.
        rejected: how many candidates each criterion rejected; a candidate is
            counted under the first criterion it fails, in the order
            ``border``, ``area_small``, ``area_large``, ``compactness``.
        mask: the binary image after noise removal (uint8, 0/255).
    """

    blobs: list[Blob]
    candidates: int
    rejected: dict[str, int] = field(default_factory=dict)
    mask: np.ndarray | None = None

    @property
    def points(self) -> np.ndarray:
        """Blob centres as an (N,2) array, pixels."""
        return np.array([b.centroid for b in self.blobs], dtype=float).reshape(-1, 2)

    @property
    def areas(self) -> np.ndarray:
        """Blob areas (N,), pixels, in the order of :attr:`points`."""
        return np.array([b.area for b in self.blobs], dtype=float)


def to_gray(image: np.ndarray) -> np.ndarray:
    """mono8 (H,W) or (H,W,1), or rgb8 (H,W,3), uint8 -> mono8 (H,W)."""
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise ValueError(f"image must be uint8 (mono8 or rgb8), got {img.dtype}")
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 3 and img.shape[2] == 3:
        return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    if img.ndim != 2 or img.size == 0:
        raise ValueError(f"image must be (H,W) mono8 or (H,W,3) rgb8, got shape {img.shape}")
    return img


def blur(gray: np.ndarray, kernel: int) -> np.ndarray:
    """Gaussian blur with a ``kernel`` x ``kernel`` window (OpenCV's sigma for that size); 1 leaves ``gray``."""
    return gray if kernel <= 1 else cv2.GaussianBlur(gray, (kernel, kernel), 0)


def binarize(gray: np.ndarray, threshold: int, polarity: Polarity | str = Polarity.DARK) -> np.ndarray:
    """Foreground mask (uint8 0/255): pixels below (DARK) or above (BRIGHT) ``threshold``."""
    return cv2.compare(gray, float(threshold), cv2.CMP_LT if Polarity(polarity) is Polarity.DARK else cv2.CMP_GT)


@lru_cache(maxsize=8)
def _ellipse(diameter: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (diameter, diameter))


_SQUARE3, _SQUARE5 = np.ones((3, 3), np.uint8), np.ones((5, 5), np.uint8)


def remove_noise(mask: np.ndarray, kernel: int) -> np.ndarray:
    """Morphological opening with an elliptic ``kernel`` x ``kernel`` element: removes specks thinner than it."""
    if kernel <= 1:
        return mask
    return cv2.morphologyEx(mask, cv2.MORPH_OPEN, _ellipse(kernel))


def compactness(component: np.ndarray) -> float:
    """4 pi A / P^2 of the outer boundary of a binary component (1 for a disc, pi/4 for a square).

    A and P are the area and length of the same polygon (the 8-connected
    boundary through pixel centres), so by the isoperimetric inequality the
    value is in (0, 1]; a one-pixel-wide component has zero area and gets 0.
    """
    contours, _ = cv2.findContours(component, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        raise ValueError("component is empty")
    return _boundary_compactness(max(contours, key=len))


def _boundary_compactness(contour: np.ndarray) -> float:
    perimeter = cv2.arcLength(contour, True)
    return 0.0 if perimeter == 0 else float(4.0 * np.pi * cv2.contourArea(contour) / perimeter ** 2)


def find_blobs(image: np.ndarray, params: BlobParams = BlobParams()) -> BlobDetection:
    """Run the seed's pipeline on a mono8 or rgb8 image and report every step.

    The components are those of 8-connected labelling, met through their outer boundaries
    (``findContours``): the boundary gives the bounding box, the compactness and a pixel of the
    component, and only a component that may pass the criteria is labelled, in a window around it.
    Labelling the whole image with statistics would cost more than all the rest together.
    """
    gray = blur(to_gray(image), params.blur_kernel)
    binary = binarize(gray, params.threshold, params.polarity)
    # Outside the foreground's bounding box all is background, and the opening reads pixels at
    # most kernel // 2 away: it and the contours are the same on that box with such a margin.
    bx, by, bw, bh = cv2.boundingRect(binary)
    pad = params.opening_kernel // 2
    left, top = max(bx - pad, 0), max(by - pad, 0)
    box = np.s_[top:by + bh + pad, left:bx + bw + pad]
    mask = np.zeros_like(binary)
    mask[box] = remove_noise(binary[box], params.opening_kernel)
    # RETR_CCOMP puts the outer boundary of every component at the top level, one each (a
    # component inside another's hole too); the boundaries of holes are below them.
    contours, hierarchy = cv2.findContours(mask[box], cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE, offset=(left, top))
    outer = [] if hierarchy is None else [c for c, h in zip(contours, hierarchy[0]) if h[3] < 0]
    outer.sort(key=lambda c: (c[0, 0, 1], c[0, 0, 0]))  # raster order of the first pixel met
    height, width = gray.shape
    # the centroid's window around a component: the rim that the threshold and the opening cut
    # off lies within a few pixels of it
    margin = params.opening_kernel // 2 + params.blur_kernel // 2 + 3
    rejected = {"border": 0, "area_small": 0, "area_large": 0, "compactness": 0}
    blobs = []
    for contour in outer:
        x, y, w, h = cv2.boundingRect(contour)
        if params.reject_border and (x == 0 or y == 0 or x + w == width or y + h == height):
            rejected["border"] += 1
            continue
        if w * h < params.min_area:  # the area is at most the box's
            rejected["area_small"] += 1
            continue
        x0, y0 = max(x - margin, 0), max(y - margin, 0)
        window = mask[y0:y + h + margin, x0:x + w + margin]
        _, labels = cv2.connectedComponents(window, connectivity=8)
        u, v = contour[0, 0]  # a boundary pixel belongs to the component
        is_blob = labels == labels[v - y0, u - x0]
        area = np.count_nonzero(is_blob)
        if area < params.min_area:
            rejected["area_small"] += 1
            continue
        if area > params.max_area:
            rejected["area_large"] += 1
            continue
        k = _boundary_compactness(contour)
        if not params.min_compactness <= k <= params.max_compactness:
            rejected["compactness"] += 1
            continue
        centroid = _centroid(gray, labels, is_blob, (x0, y0), margin, (x, y, w, h), params)
        blobs.append(Blob(centroid, float(area), k, (x, y, w, h)))
    return BlobDetection(blobs=blobs, candidates=len(outer), rejected=rejected, mask=mask)


def detect_blobs(image: np.ndarray, params: BlobParams = BlobParams()) -> list[Blob]:
    """Accepted blobs of a mono8 or rgb8 image (see :func:`find_blobs` for the diagnostics)."""
    return find_blobs(image, params).blobs


def _centroid(gray: np.ndarray, labels: np.ndarray, is_blob: np.ndarray, origin: tuple[int, int], margin: int,
              bbox: tuple[int, int, int, int], params: BlobParams) -> tuple[float, float]:
    """Centre of the blob ``is_blob`` of the window at ``origin`` whose components are ``labels``;
    the window reaches ``margin`` pixels around the blob's ``bbox`` (less at the image border)."""
    x0, y0 = origin
    blob = is_blob.view(np.uint8)
    if params.centroid is CentroidMethod.MASK:
        moments = cv2.moments(blob, binaryImage=True)
    else:
        img = gray[y0:y0 + labels.shape[0], x0:x0 + labels.shape[1]]
        near = cv2.dilate(blob, _ellipse(2 * margin - 1))  # 0/1, as all the masks here
        if labels.max() > 1:  # another component in the window: its pixels are not this blob's rim
            near &= (labels == 0) | is_blob
        ring = cv2.subtract(near, cv2.dilate(blob, _SQUARE5))
        level = _masked_median(img, cv2.erode(blob, _SQUARE3))  # the core; a blob too thin has none
        if level is None:
            level = _masked_median(img, blob)
        background = _masked_median(img, ring)
        if background is None:
            background = float(params.threshold)
        contrast = level - background
        if abs(contrast) < 1.0:
            raise ValueError(f"blob at {bbox} has no contrast against its surroundings")
        # each pixel's estimated coverage, looked up by grey level
        coverage = np.clip((_LEVELS - background) / contrast, 0.0, 1.0)
        moments = cv2.moments(cv2.LUT(img, coverage) * near)
    return float(x0 + moments["m10"] / moments["m00"]), float(y0 + moments["m01"] / moments["m00"])


_LEVELS = np.arange(256.0)


def _masked_median(img: np.ndarray, mask: np.ndarray) -> float | None:
    """``np.median(img[mask])`` for a 0/1 uint8 ``mask``, by a partial sort; None if the mask is empty."""
    values = img[mask.view(bool)]
    n = len(values)
    if n == 0:
        return None
    middle = np.partition(values, ((n - 1) // 2, n // 2))
    return (int(middle[(n - 1) // 2]) + int(middle[n // 2])) / 2


def canonical_order(points: ArrayLike, sizes: ArrayLike | None = None) -> np.ndarray:
    """Indices that order points clockwise on screen (u right, v down) around their centroid.

    The first point is the first one met sweeping clockwise from the 9 o'clock
    direction, so an upright square comes out top-left, top-right,
    bottom-right, bottom-left, with 45 degrees of margin either way.  Beyond
    that the start point jumps: use :class:`BlobTracker` across frames, or mark
    the first point by its size: with ``sizes`` (blob areas) the sweep starts at
    the largest point, whatever the rotation.  A point near the centroid (the
    centre of the stereo IBVS target's square) has no direction: it comes last.
    """
    p = _as_points(points)
    d = p - p.mean(axis=0)
    r = np.linalg.norm(d, axis=1)
    central = r < 0.3 * r.max() if len(p) > 2 else np.zeros(len(p), bool)
    angle = np.arctan2(d[:, 1], d[:, 0])  # clockwise on screen, because v points down
    if sizes is not None:
        area = np.asarray(sizes, dtype=float).reshape(-1)
        if area.shape != (len(p),):
            raise ValueError(f"need one size per point, got {area.shape[0]} for {len(p)}")
        ring = np.flatnonzero(~central)
        angle = angle - angle[ring[np.argmax(area[ring])]]
    else:
        angle = angle + np.pi
    ring_order = [i for i in np.argsort(np.mod(angle, 2.0 * np.pi), kind="stable") if not central[i]]
    return np.array(ring_order + sorted(np.flatnonzero(central), key=lambda i: r[i]), dtype=int)


def order_points(points: ArrayLike, sizes: ArrayLike | None = None) -> np.ndarray:
    """Points (N,2) in the canonical order of :func:`canonical_order`."""
    p = _as_points(points)
    return p[canonical_order(p, sizes)]


class BlobTracker:
    """Keeps the identity of the target points from frame to frame.

    The first complete detection is put in canonical order; each later one is
    matched to the previous ordered points by minimal total displacement
    (Hungarian assignment), so the order follows the target through any
    rotation that moves each point less than half the distance to its neighbours
    per frame.  A frame with the wrong number of points returns None (the seed
    sends a null command when the pattern is lost) and keeps the previous
    points, so tracking resumes when the pattern is complete again.

    Args:
        n_points: expected number of points (4 for the MARCO target, 5 for stereo IBVS's).
        max_jump: if the largest matched displacement exceeds this (pixels) the
            association is not trusted and the points are re-ordered canonically;
            None never re-orders.
        anchor: ``none``, or ``largest``: the target marks its first point by a larger
            blob, so every frame is ordered from it (:func:`canonical_order`) and no
            history is needed; two cameras then agree on the order of what they see.
    """

    def __init__(self, n_points: int = 4, max_jump: float | None = None, anchor: str = "none") -> None:
        if n_points < 1:
            raise ValueError(f"n_points must be positive, got {n_points}")
        if max_jump is not None and not max_jump > 0:
            raise ValueError(f"max_jump must be positive, got {max_jump}")
        if anchor not in ("none", "largest"):
            raise ValueError(f"anchor must be 'none' or 'largest', got {anchor!r}")
        self.n_points = n_points
        self.max_jump = max_jump
        self.anchor = anchor
        self.previous: np.ndarray | None = None
        self.reason = "no frame yet"

    def reset(self) -> None:
        """Forget the previous points: the next complete detection is ordered canonically."""
        self.previous = None
        self.reason = "reset"

    def update(self, points: ArrayLike, sizes: ArrayLike | None = None) -> np.ndarray | None:
        """Ordered (n_points, 2) array for this frame's detections, or None (see ``reason``).

        ``sizes`` (blob areas, one per point) are needed with ``anchor='largest'``.
        """
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        if not np.all(np.isfinite(p)):
            raise ValueError("points contain NaN or infinite values")
        if len(p) != self.n_points:
            self.reason = f"found {len(p)} blobs, expected {self.n_points}"
            return None
        if self.anchor == "largest":
            if sizes is None:
                raise ValueError("anchor 'largest' needs the blob sizes")
            self.previous, self.reason = order_points(p, sizes), "ordered from the largest blob"
            return self.previous.copy()
        if self.previous is None:
            ordered, self.reason = order_points(p), "initialised in canonical order"
        else:
            cost = np.linalg.norm(self.previous[:, None, :] - p[None, :, :], axis=2)
            rows, cols = linear_sum_assignment(cost)
            if self.max_jump is not None and cost[rows, cols].max() > self.max_jump:
                ordered, self.reason = order_points(p), "jump too large: re-initialised in canonical order"
            else:
                ordered, self.reason = p[cols[np.argsort(rows)]], "tracked"
        self.previous = ordered
        return ordered.copy()


def _as_points(points: ArrayLike) -> np.ndarray:
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) == 0:
        raise ValueError(f"points must be a non-empty (N,2) array, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("points contain NaN or infinite values")
    return p
