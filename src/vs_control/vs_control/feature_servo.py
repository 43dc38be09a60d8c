"""The part of an image-based servo node that every such node shares: its task, fed by topics.

Declares the ``control.*`` parameters, keeps the task's intrinsics from camera_info, publishes s* on
``desired_features`` (latched, for viewers and reports) and turns a features message into the task's
current state, or into the reason the robot must get the null command instead (pattern lost,
features stale or not finite, no camera_info yet, depth not estimable).
"""
from __future__ import annotations

import numpy as np

from vs_common.camera_model import camera_from_info
from vs_runtime.interfaces import CameraInfo, Point32, Polygon, PolygonStamped
from vs_common.params_util import declare_params
from vs_runtime.ros import Time, qos_profile_latched
from vs_control.ibvs import ImageBasedTask
from vs_control.interaction import DepthChoice
from vs_perception.pose import point_depths, square_target

DEFAULTS = {
    "control.gain": 0.5,
    "control.depth_choice": "desired",
    "control.desired_depth": 1.0,
    "control.desired_features": [298.85, 202.85, 468.15, 202.85, 468.15, 372.15, 298.85, 372.15],
    "control.max_feature_age": 0.2,
    "target.side": 0.2,
}


class FeatureServo:
    def __init__(self, node) -> None:
        self.node = node
        p = declare_params(node, DEFAULTS)
        desired = np.asarray(p["control.desired_features"], float)
        if desired.size < 8 or desired.size % 2:
            raise ValueError(f"control.desired_features needs u, v of at least 4 points, got {desired.size} numbers")
        self.s_star = desired.reshape(-1, 2)
        self.depth_choice = DepthChoice(p["control.depth_choice"])
        self.gain = p["control.gain"]
        self.z_star = p["control.desired_depth"]
        self.max_age_ns = int(p["control.max_feature_age"] * 1e9)
        self.object_points = square_target(p["target.side"]) if len(self.s_star) == 4 else None
        if self.depth_choice in (DepthChoice.CURRENT, DepthChoice.MEAN) and self.object_points is None:
            raise ValueError("depth choices 'current' and 'mean' estimate depth from the 4-point square target")
        self.task: ImageBasedTask | None = None
        self.camera = None
        desired_pub = node.create_publisher(PolygonStamped, "desired_features", qos_profile_latched)
        msg = PolygonStamped(polygon=Polygon(points=[Point32(x=float(u), y=float(v), z=0.0) for u, v in self.s_star]))
        msg.header.stamp = node.get_clock().now().to_msg()
        desired_pub.publish(msg)
        node.create_subscription(CameraInfo, "camera/camera_info", self._on_camera_info, 10)

    def describe(self) -> str:
        return (f"gain {self.gain}, depth {self.depth_choice.value}, Z* {self.z_star} m, "
                f"{len(self.s_star)} points")

    def _on_camera_info(self, msg: CameraInfo) -> None:
        try:
            camera = camera_from_info(msg)
        except ValueError as exc:
            self.node.get_logger().error(f"refused camera_info: {exc}", throttle_duration_sec=2.0)
            return
        if camera != self.camera:
            self.camera = camera
            self.task = ImageBasedTask(self.s_star, self.z_star, self.gain, self.depth_choice, camera=camera)

    def update(self, msg: PolygonStamped) -> str | None:
        """Load ``msg`` into the task; None when it can drive the robot, else why it cannot."""
        if self.task is None:
            return "no camera_info yet"
        if len(msg.polygon.points) != len(self.s_star):
            return f"pattern lost ({len(msg.polygon.points)} of {len(self.s_star)} points)"
        age = self.node.get_clock().now().nanoseconds - Time.from_msg(msg.header.stamp).nanoseconds
        if age > self.max_age_ns:
            return f"features are {age / 1e9:.3f} s old (limit {self.max_age_ns / 1e9} s)"
        points = np.array([[p.x, p.y] for p in msg.polygon.points])
        if not np.all(np.isfinite(points)):
            return "features contain NaN"
        try:
            depth = None
            if self.depth_choice in (DepthChoice.CURRENT, DepthChoice.MEAN):
                depth = point_depths(points, self.camera, self.object_points)
            self.task.set_features(points, depth)
        except ValueError as exc:
            return str(exc)
        return None
