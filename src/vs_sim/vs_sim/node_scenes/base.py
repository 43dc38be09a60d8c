"""The scene interface of the simulator node (vs_sim.sim_node), and the camera publishing scenes share.

The node owns what every scene has: the world and its physics step, simulated time and /clock, the
camera frames' schedule, lockstep, the blackout and sensor noise, and /diagnostics. A scene owns its
bodies, its parameters, its topics, and what it does around a physics step and on a camera frame. The
node calls, in this order each step: :meth:`SimScene.before_physics`, the world's step,
:meth:`SimScene.after_physics`, :meth:`SimScene.publish_state`, and on a frame
:meth:`SimScene.publish_frame`. A new scene is a module here and one entry in ``SCENES``; the node and
the other scenes do not change.
"""
from __future__ import annotations

import time
from typing import Callable, ClassVar

import cv2
import numpy as np

from vs_common.camera_model import PinholeCamera, camera_info_msg
from vs_common.image import numpy_to_image
from vs_common.transforms import invert, transform_points
from vs_runtime.interfaces import (CameraInfo, Header, Image, JointState, Point, Point32, Polygon, PolygonStamped,
                                   TimeReference)
from vs_runtime.ros import Node, QoSProfile, Time

AwaitAnswers = Callable[[object], None]  # the node's lockstep: called with a frame's stamp before it goes out


class SimScene:
    """One scene of the simulator. ``PARAMETERS``: every parameter it declares beyond the node's own (its
    values replace the node's defaults of the same name). Made with the simulator node and the declared
    parameters ``p``; of the node it uses what a Node has (publishers, subscriptions, logger) and
    ``world``, ``tf``, ``step_count``, ``camera_image(rgb)``, ``frame_time_pub`` and
    ``answered(entry, stamp)`` (vs_sim.sim_node.SimNode), so it never imports the node."""

    PARAMETERS: ClassVar[dict] = {}
    lays_ground = True  # the world's plain floor; False: the scene lays its own
    clock_every_step = True  # /clock every physics step; False: every frame only
    answer_lead = 0  # physics steps a frame's answer may take before the scene needs it

    def __init__(self, node: Node, p: dict) -> None:
        self.node, self.world, self.p = node, node.world, p
        self.camera = PinholeCamera(p["camera.width"], p["camera.height"], p["camera.fx"], p["camera.fy"],
                                    p["camera.cx"], p["camera.cy"])
        # lockstep entries whose answers the scene's own subscriptions take (the frame counts as answered
        # once the scene has the sample, not when another reader of the topic has it; the scene then calls
        # node.answered), and the entries it adds to lockstep.topics (its own controller's inputs)
        self.answer_subscriptions: dict = {}
        self.answers_added: list[str] = []

    def camera_publishers(self) -> list:
        """The image publishers: in lockstep, time starts once each has a reader."""
        return []

    def fixed_transforms(self, stamp) -> list:
        """What goes on /tf_static (TransformStamped messages)."""
        return []

    def before_physics(self, dt: float) -> None:
        """Apply the commands for the coming physics step (forces, velocities)."""

    def after_physics(self, dt: float) -> None:
        """Follow the physics step (kinematic joints, motions)."""

    def publish_state(self, stamp, frame_due: bool) -> None:
        """The robot's state after a step of time ``stamp`` (``frame_due``: a camera frame follows)."""

    def publish_frame(self, stamp, await_answers: AwaitAnswers) -> None:
        """Render and publish a camera frame of time ``stamp``, calling ``await_answers(stamp)`` once the
        rendering is done and before anything goes out."""
        raise NotImplementedError

    def diagnostics(self, now: float) -> dict:
        """The scene's values for the simulator's /diagnostics (``now``: wall time, monotonic)."""
        return {}

    def close(self) -> None:
        """Free what the world does not (a second rendering client)."""


def joint_state_msg(names, position, velocity, effort, stamp, frame_id: str) -> JointState:
    msg = JointState(name=list(names), position=[float(v) for v in position], velocity=[float(v) for v in velocity],
                     effort=[float(v) for v in effort])
    msg.header.stamp, msg.header.frame_id = stamp, frame_id  # the robot's joints
    return msg


def polygon_msg(points, header: Header) -> PolygonStamped:
    return PolygonStamped(header=header, polygon=Polygon(points=[Point32(x=float(u), y=float(v), z=0.0)
                                                                 for u, v in points]))


def point(xyz) -> Point:
    return Point(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]))


def publish_frame_time(node, header: Header) -> None:
    """The frame's wall time (time_ref, the system clock) as it goes out, stamped with its simulated time:
    what a latency from the camera to a command, transport included, is measured from."""
    node.frame_time_pub.publish(TimeReference(header=header, time_ref=Time(nanoseconds=time.time_ns()).to_msg(),
                                              source="sim: frame published"))


class MonoCamera:
    """One camera's topics: ``camera/image_raw`` and ``camera_info``, and the true projections of the
    target's points on ``ground_truth/features`` (an empty polygon when a point is behind the camera)."""

    def __init__(self, node, camera: PinholeCamera, frame_id: str, encoding: str = "rgb8") -> None:
        self.node, self.camera, self.frame_id, self.encoding = node, camera, frame_id, encoding
        self.image_pub = node.create_publisher(Image, "camera/image_raw", QoSProfile(depth=5))
        self.info_pub = node.create_publisher(CameraInfo, "camera/camera_info", QoSProfile(depth=5))
        self.truth_pub = node.create_publisher(PolygonStamped, "ground_truth/features", 10)

    def truth(self, T_world_cam: np.ndarray, points_world: np.ndarray) -> np.ndarray:
        points_cam = transform_points(invert(T_world_cam), points_world)
        return self.camera.project(points_cam) if np.all(points_cam[:, 2] > 0) else np.zeros((0, 2))

    def publish(self, stamp, rgb: np.ndarray, truth: np.ndarray) -> None:
        """Publish a rendered frame (rgb8) as the camera delivers it (node.camera_image), with its truth."""
        image = self.node.camera_image(rgb)
        if self.encoding == "mono8":
            image = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
        header = Header(stamp=stamp, frame_id=self.frame_id)
        self.truth_pub.publish(polygon_msg(truth, header))
        self.info_pub.publish(camera_info_msg(self.camera, header))
        msg = numpy_to_image(image, self.encoding, header)
        publish_frame_time(self.node, header)
        self.image_pub.publish(msg)


class StereoCameras:
    """A stereo pair's topics: ``left/`` and ``right/image_raw`` and ``camera_info``, identically stamped;
    one frame time a pair (the left image goes out first)."""

    def __init__(self, node, camera: PinholeCamera) -> None:
        self.node, self.camera = node, camera
        self.pubs = {side: (node.create_publisher(Image, f"{side}/image_raw", QoSProfile(depth=5)),
                            node.create_publisher(CameraInfo, f"{side}/camera_info", QoSProfile(depth=5)))
                     for side in ("left", "right")}

    def image_publishers(self) -> list:
        return [image_pub for image_pub, _ in self.pubs.values()]

    def publish(self, stamp, side: str, frame_id: str, rgb: np.ndarray) -> None:
        header = Header(stamp=stamp, frame_id=frame_id)
        image_pub, info_pub = self.pubs[side]
        info_pub.publish(camera_info_msg(self.camera, header))
        image = numpy_to_image(self.node.camera_image(rgb), "rgb8", header)
        if side == "left":
            publish_frame_time(self.node, header)
        image_pub.publish(image)
