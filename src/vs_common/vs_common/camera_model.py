"""Pin-hole camera model (one class, Corke style) and its sensor_msgs/CameraInfo form.

Pixel coordinates follow OpenCV and ROS: the centre of the top-left pixel is (0, 0), u to the
right, v down; the camera optical frame has z forward, x right, y down (REP 103).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PinholeCamera:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.fx) and np.isfinite(self.fy) and self.fx > 0 and self.fy > 0):
            raise ValueError(f"focal lengths must be finite and positive, got fx={self.fx}, fy={self.fy}")
        if not (np.isfinite(self.cx) and np.isfinite(self.cy)):
            raise ValueError(f"principal point must be finite, got ({self.cx}, {self.cy})")
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"image size must be positive, got {self.width}x{self.height}")

    @classmethod
    def from_vertical_fov(cls, width: int, height: int, vfov_deg: float) -> "PinholeCamera":
        """Square pixels, principal point at the image centre (what an OpenGL symmetric frustum renders)."""
        if not 0 < vfov_deg < 180:
            raise ValueError(f"vertical field of view must be in (0, 180) degrees, got {vfov_deg}")
        f = (height / 2.0) / np.tan(np.radians(vfov_deg) / 2.0)
        return cls(width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Nx3 points in the optical frame (m) -> Nx2 pixels. Points at or behind the camera raise."""
        pts = np.atleast_2d(np.asarray(points_cam, dtype=float))
        if np.any(pts[:, 2] <= 0):
            raise ValueError("cannot project points at or behind the camera (z <= 0)")
        return np.column_stack((self.fx * pts[:, 0] / pts[:, 2] + self.cx,
                                self.fy * pts[:, 1] / pts[:, 2] + self.cy))

    def normalize(self, pixels: np.ndarray) -> np.ndarray:
        """Nx2 pixels -> Nx2 normalised image coordinates (x, y) = ((u - cx)/fx, (v - cy)/fy)."""
        uv = np.atleast_2d(np.asarray(pixels, dtype=float))
        return np.column_stack(((uv[:, 0] - self.cx) / self.fx, (uv[:, 1] - self.cy) / self.fy))

    def denormalize(self, xy: np.ndarray) -> np.ndarray:
        """Nx2 normalised image coordinates -> Nx2 pixels."""
        p = np.atleast_2d(np.asarray(xy, dtype=float))
        return np.column_stack((self.fx * p[:, 0] + self.cx, self.fy * p[:, 1] + self.cy))

    def in_view(self, pixels: np.ndarray, margin: float = 0.0) -> np.ndarray:
        uv = np.atleast_2d(np.asarray(pixels, dtype=float))
        return ((uv[:, 0] >= margin) & (uv[:, 0] <= self.width - 1 - margin)
                & (uv[:, 1] >= margin) & (uv[:, 1] <= self.height - 1 - margin))

    def opengl_projection(self, near: float, far: float) -> np.ndarray:
        """4x4 OpenGL projection that renders exactly this K (any principal point), image row 0 on top.

        OpenGL pixel centres sit at half-integers, OpenCV's at integers, hence the +0.5.
        """
        w, h = self.width, self.height
        cxg, cyg = self.cx + 0.5, self.cy + 0.5
        return np.array([
            [2 * self.fx / w, 0.0, 1 - 2 * cxg / w, 0.0],
            [0.0, 2 * self.fy / h, 2 * cyg / h - 1, 0.0],
            [0.0, 0.0, -(far + near) / (far - near), -2 * far * near / (far - near)],
            [0.0, 0.0, -1.0, 0.0],
        ])


def camera_info_msg(camera: PinholeCamera, header=None, distortion: list[float] | None = None,
                    projection: np.ndarray | None = None):
    """sensor_msgs/CameraInfo of a camera (plumb_bob distortion, identity rectification)."""
    from vs_runtime.interfaces import CameraInfo

    P = np.hstack((camera.K, np.zeros((3, 1)))) if projection is None else np.asarray(projection, float)
    msg = CameraInfo(height=camera.height, width=camera.width, distortion_model="plumb_bob",
                     d=list(distortion or [0.0] * 5), k=[float(x) for x in camera.K.ravel()],
                     r=[float(x) for x in np.eye(3).ravel()], p=[float(x) for x in P.ravel()])
    if header is not None:
        msg.header = header
    return msg


def camera_from_info(msg) -> PinholeCamera:
    """The pin-hole model of a CameraInfo (its K), refusing one that cannot be a camera."""
    k = np.asarray(msg.k, dtype=float).reshape(3, 3)
    if msg.width <= 0 or msg.height <= 0:
        raise ValueError(f"CameraInfo has no image size ({msg.width}x{msg.height})")
    if not (k[0, 0] > 0 and k[1, 1] > 0 and k[2, 2] == 1.0):
        raise ValueError(f"CameraInfo K is not a camera matrix: {k.tolist()}")
    return PinholeCamera(int(msg.width), int(msg.height), k[0, 0], k[1, 1], k[0, 2], k[1, 2])
