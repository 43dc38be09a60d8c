"""The I.Ca.Ro. p4p_pose node (seed 002, section 3.2, eq. 4-5): its checks in-process, then the node as a process.

The test process plays the vision unit: it publishes I.Ca.Ro.'s camera_info (1024x768, 16 mm lens)
and the four circle centroids of a target at a known pose, projected through that camera, and reads
what the node answers on target/pose, target/point and /diagnostics.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from graph_helpers import spin_until
from vs_common.camera_model import PinholeCamera, camera_info_msg
from vs_common.transforms import make_transform, pose_msg_to_matrix, transform_points
from vs_perception.p4p_pose_node import pose_problem
from vs_perception.pose import circle_points, square_centre

CAMERA = PinholeCamera(1024, 768, 3441.0, 3441.0, 511.5, 383.5)
SIDE = 0.03
OBJECT = circle_points(SIDE)
CAMERA_FRAME = "icaro_camera_optical_frame"
# 0.3 m ahead, tilted 15 and 10 deg, turned 25 deg about the optical axis: all circles in view
T_TRUE = make_transform(Rotation.from_euler("xyz", [15.0, -10.0, 25.0], degrees=True), [-0.01, -0.012, 0.3])


def project(T: np.ndarray) -> np.ndarray:
    return CAMERA.project(transform_points(T, OBJECT))


# --------------------------------------------------------------------------- in-process


def test_circle_points_follow_the_features_order_and_the_centre_is_eq_5():
    assert OBJECT == pytest.approx(np.array([[0, 0, 0], [SIDE, 0, 0], [SIDE, SIDE, 0], [0, SIDE, 0]]))
    assert square_centre(T_TRUE, SIDE) == pytest.approx(transform_points(T_TRUE, OBJECT).mean(axis=0))
    assert np.all(CAMERA.in_view(project(T_TRUE), margin=20))


def test_pose_problem_accepts_the_true_pose_and_names_what_is_wrong_otherwise():
    reason, error = pose_problem(T_TRUE, CAMERA, OBJECT, project(T_TRUE), 2.0, 3.0)
    assert reason is None and error < 1e-9
    behind = make_transform(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, -0.3])  # facing the camera, from behind it
    assert pose_problem(behind, CAMERA, OBJECT, project(T_TRUE), 2.0, 3.0)[0].startswith("target behind the camera")
    far = make_transform(T_TRUE[:3, :3], [0.0, 0.0, 2.1])
    assert pose_problem(far, CAMERA, OBJECT, project(far), 2.0, 3.0)[0] == "target 2.107 m away (limit 2.0 m)"
    moved = project(T_TRUE) + [[0.0, 0.0], [0.0, 0.0], [4.0, 0.0], [0.0, 0.0]]
    reason, error = pose_problem(T_TRUE, CAMERA, OBJECT, moved, 2.0, 3.0)
    assert error == pytest.approx(4.0) and reason == "reprojection error 4.00 px (limit 3.0 px)"


# --------------------------------------------------------------------------- the node as a process


class VisionUnit:
    """This process's node: publishes camera_info and features, keeps what p4p_pose answers."""

    def __init__(self) -> None:
        from vs_runtime.interfaces import CameraInfo, DiagnosticArray, PointStamped, PolygonStamped, PoseStamped
        from vs_runtime.ros import Node

        self.node = Node("test_p4p_vision_unit")
        self.info_pub = self.node.create_publisher(CameraInfo, "camera/camera_info", 10)
        self.features_pub = self.node.create_publisher(PolygonStamped, "features", 10)
        self.poses: dict[int, tuple[str, np.ndarray]] = {}
        self.points: dict[int, tuple[str, np.ndarray]] = {}
        self.diagnostics: dict[str, str] = {}
        self.pose_sub = self.node.create_subscription(PoseStamped, "target/pose", self._on_pose, 10)
        self.point_sub = self.node.create_subscription(PointStamped, "target/point", self._on_point, 10)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)
        self.stamp_ns = 1_700_000_000 * 10 ** 9

    def _on_pose(self, msg) -> None:
        self.poses[_ns(msg.header.stamp)] = (msg.header.frame_id, pose_msg_to_matrix(msg.pose))

    def _on_point(self, msg) -> None:
        self.points[_ns(msg.header.stamp)] = (msg.header.frame_id, np.array([msg.point.x, msg.point.y, msg.point.z]))

    def _on_diagnostics(self, msg) -> None:
        for status in msg.status:
            if status.name.startswith("p4p_pose"):
                self.diagnostics = {"message": status.message, **{kv.key: kv.value for kv in status.values}}

    def connected(self) -> None:
        self.spin_until(lambda: self.info_pub.get_subscription_count() and self.features_pub.get_subscription_count()
                        and self.pose_sub.get_publisher_count() and self.point_sub.get_publisher_count()
                        and self.diagnostics, 15.0, "p4p_pose and the vision unit see each other")

    def camera_info(self) -> None:
        from vs_runtime.interfaces import Header

        self.info_pub.publish(camera_info_msg(CAMERA, Header(frame_id=CAMERA_FRAME)))

    def features(self, pixels, frame_id: str = "") -> int:
        """Publish ``pixels`` (Nx2) as features with a new stamp; that stamp in ns."""
        from vs_runtime.interfaces import Header, Point32, Polygon, PolygonStamped, Time

        self.stamp_ns += 33_000_000
        header = Header(stamp=Time(sec=self.stamp_ns // 10 ** 9, nanosec=self.stamp_ns % 10 ** 9), frame_id=frame_id)
        polygon = Polygon(points=[Point32(x=float(u), y=float(v), z=0.0) for u, v in np.reshape(pixels, (-1, 2))])
        self.features_pub.publish(PolygonStamped(header=header, polygon=polygon))
        return self.stamp_ns

    def counts(self) -> dict[str, int]:
        return {k: int(v) for k, v in self.diagnostics.items() if v.isdigit()}

    def wait_counts(self, expected: dict[str, int], timeout: float = 5.0) -> dict[str, str]:
        self.spin_until(lambda: all(self.counts().get(k) == v for k, v in expected.items()), timeout,
                        f"diagnostics with {expected}")
        return self.diagnostics

    def answer(self, stamp_ns: int) -> tuple[str, np.ndarray, np.ndarray]:
        """(frame_id, pose, point) the node published for the features stamped ``stamp_ns``."""
        self.spin_until(lambda: stamp_ns in self.poses and stamp_ns in self.points, 5.0, f"the answer to {stamp_ns}")
        (frame, T), (point_frame, point) = self.poses[stamp_ns], self.points[stamp_ns]
        assert point_frame == frame
        return frame, T, point

    def spin_until(self, predicate, timeout: float, what: str) -> None:
        spin_until(self.node, predicate, timeout, what, context=lambda: f"diagnostics {self.diagnostics}")


def _ns(stamp) -> int:
    return stamp.sec * 10 ** 9 + stamp.nanosec


@pytest.fixture
def p4p(start_node):
    """start(*params) -> (vision unit, node output), the node running in the test's private domain."""
    from vs_runtime.ros import init, try_shutdown

    units: list[VisionUnit] = []

    def start(*params: str):
        args = ["run", "vs_perception", "p4p_pose", "--ros-args"]
        for p in params:
            args += ["-p", p]
        proc, watch = start_node(args, ready="P4P pose")
        init(args=[])
        units.append(VisionUnit())
        units[-1].connected()
        return units[-1], proc, watch

    yield start
    for unit in units:
        unit.node.destroy_node()
    try_shutdown()


def rotation_error_deg(A: np.ndarray, B: np.ndarray) -> float:
    return float(np.degrees(Rotation.from_matrix(A[:3, :3].T @ B[:3, :3]).magnitude()))


def test_pose_and_centre_of_a_known_target_once_the_camera_is_known(p4p):
    unit, proc, watch = p4p()
    early = unit.features(project(T_TRUE))
    diag = unit.wait_counts({"frames": 1, "refused": 1, "poses": 0})
    assert diag["last_reason"] == "no camera_info yet" and diag["message"] == "no camera_info yet"

    unit.camera_info()
    unit.spin_until(lambda: "camera 1024x768" in watch.text(), 5.0, "the node takes the camera_info")
    stamp = unit.features(project(T_TRUE))
    frame, T, point = unit.answer(stamp)
    assert frame == CAMERA_FRAME  # the features have no frame: the camera's
    assert np.linalg.norm(T[:3, 3] - T_TRUE[:3, 3]) < 0.5e-3, (T, T_TRUE)
    assert rotation_error_deg(T, T_TRUE) < 0.2
    assert np.linalg.norm(point - square_centre(T_TRUE, SIDE)) < 0.5e-3, point

    # the features' own frame wins; 0.2 px of noise stays within a millimetre and passes the checks
    noisy = project(T_TRUE) + np.random.default_rng(2).normal(0.0, 0.2, (4, 2))
    frame, T, point = unit.answer(unit.features(noisy, frame_id="cvs_camera"))
    assert frame == "cvs_camera"
    assert np.linalg.norm(point - square_centre(T_TRUE, SIDE)) < 1e-3, point
    diag = unit.wait_counts({"frames": 3, "poses": 2, "refused": 1, "lost": 0})
    assert diag["message"] == "tracking" and 0.0 < float(diag["mean_reprojection_px"]) < 1.0
    assert early not in unit.poses and early not in unit.points


def test_lost_patterns_and_bad_features_publish_nothing_and_are_counted(p4p):
    unit, proc, watch = p4p("max_distance:=1.0")
    unit.camera_info()
    unit.spin_until(lambda: "camera 1024x768" in watch.text(), 5.0, "the node takes the camera_info")
    good = project(T_TRUE)
    nan = good.copy()
    nan[2, 1] = np.nan
    moved = good.copy()
    moved[1, 0] += 20.0  # the pose absorbs most of it: 4.8 px are left at this pose
    far = make_transform(T_TRUE[:3, :3], [0.0, 0.0, 1.2])

    bad = [unit.features(good[:3]), unit.features(np.zeros((0, 2)))]
    unit.wait_counts({"frames": 2, "lost": 2, "refused": 0})
    assert unit.diagnostics["last_reason"] == "pattern lost (0 of 4 points)"
    bad.append(unit.features(nan))
    assert unit.wait_counts({"frames": 3, "refused": 1})["last_reason"] == "features are not finite"
    bad.append(unit.features(moved))
    reason = unit.wait_counts({"frames": 4, "refused": 2})["last_reason"]
    assert reason.startswith("reprojection error ") and reason.endswith(" px (limit 3.0 px)")
    assert float(reason.split()[2]) > 4.0
    bad.append(unit.features(project(far)))
    assert unit.wait_counts({"frames": 5, "refused": 3})["last_reason"].startswith("target 1.2")
    assert unit.diagnostics["message"] == unit.diagnostics["last_reason"]

    # a good frame after them is answered: nothing was published for the bad ones
    stamp = unit.features(good)
    unit.answer(stamp)
    assert set(unit.poses) == set(unit.points) == {stamp}
    assert unit.wait_counts({"frames": 6, "poses": 1, "lost": 2, "refused": 3})["message"] == "tracking"
    assert "pattern lost (3 of 4 points)" in watch.text() and "Traceback" not in watch.text()
    assert not set(bad) & set(unit.poses)


def test_bad_parameters_stop_the_node_at_start_with_their_name(start_node):
    proc, watch = start_node(["run", "vs_perception", "p4p_pose", "--ros-args", "-p", "max_reprojection_error:=0.0"],
                             ready="cannot start")
    assert proc.wait(timeout=10) == 1
    assert "max_reprojection_error must be positive" in watch.text()
