"""The simulated NXC-100 cell: the arm is the DH chain, moves are MOVJ-like, the cameras see what they should."""
from __future__ import annotations

import signal

import cv2
import numpy as np
import pybullet as pb
import pytest
from scipy.spatial.transform import Rotation

from graph_helpers import spin_until
from vs_common.camera_model import PinholeCamera
from vs_common.transforms import invert, make_transform, transform_points
from vs_control.hp3jc import Hp3jc
from vs_perception.stereo import calibrate_stereo
from vs_sim.hp3jc_model import JOINT_NAMES, Hp3jcBody
from vs_sim.nxc100_scene import JointMove, Nxc100Params, Nxc100Scene, project_world
from vs_sim.world import SimWorld

CAMERA = PinholeCamera(640, 480, 579.41, 579.41, 319.5, 239.5)
DT = 0.01
# the thesis's HSV range for its red target (section 4.1), hue capped at OpenCV's 179
HSV_LOW, HSV_HIGH = (150, 84, 130), (179, 255, 255)


@pytest.fixture
def world():
    w = SimWorld(DT, "tiny", ground=False)
    yield w
    w.close()


def make_scene(world, **params) -> Nxc100Scene:
    return Nxc100Scene(world, CAMERA, Nxc100Params(**params), seed=5)


# --------------------------------------------------------------------------- the arm


def test_tool0_of_the_bodies_is_fkine_of_the_dh_table(world):
    robot = Hp3jc()
    T_world_base = make_transform(Rotation.from_euler("zyx", [0.7, 0.1, -0.2]), (0.3, -0.2, 0.133))
    arm = Hp3jcBody(world, robot, T_world_base)
    rng = np.random.default_rng(1)
    for q in rng.uniform(robot.qlim[:, 0], robot.qlim[:, 1], (100, 6)):
        arm.set_joints(q)
        T = invert(T_world_base) @ arm.tool_pose_world()
        expected = robot.fkine(q)
        assert np.abs(T[:3, 3] - expected[:3, 3]).max() < 1e-6
        assert np.abs(T[:3, :3] - expected[:3, :3]).max() < 1e-6
    # the home pose is Table 3.4's point 01
    arm.set_joints(np.zeros(6))
    assert arm.tool_pose_world()[:3, 3] == pytest.approx(T_world_base[:3, 3] + T_world_base[:3, :3] @ [0.36, 0, 0.447],
                                                          abs=1e-6)


def joints_of(arm: Hp3jcBody) -> np.ndarray:
    return np.array([pb.getJointState(arm.body, j, physicsClientId=arm.world.client)[0] for j in range(6)])


def test_a_joint_move_is_joint_interpolated_synchronised_and_within_the_speed_caps(world):
    cell = make_scene(world, ball_mode="hidden")
    robot = cell.robot
    q0 = np.zeros(6)
    q1 = np.array([0.8, 0.9, -0.6, 1.5, -1.0, 3.0])
    speed = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 50.0])  # T far above its cap (420 deg/s): capped
    capped = np.minimum(speed, robot.qd_max)
    expected = np.max(np.abs(q1 - q0) / capped)
    assert cell.command(q1, speed) == pytest.approx(expected)
    path, t = [joints_of(cell.arm)], 0.0
    while not np.allclose(path[-1], q1, atol=1e-9):
        t += DT
        cell.update(t)
        path.append(joints_of(cell.arm))
        assert t < 2 * expected, "the move never arrives"
    path = np.array(path)
    # arrives after the slowest joint's distance / speed, to within one step
    assert expected <= t < expected + DT + 1e-9
    # every joint arrives at once: none is at its target a step earlier
    assert np.all(np.abs(path[-2] - q1) > 1e-6)
    # a straight line in joint space: q(t) - q0 is a multiple of q1 - q0
    direction = (q1 - q0) / np.linalg.norm(q1 - q0)
    offsets = path - q0
    assert np.abs(offsets - np.outer(offsets @ direction, direction)).max() < 1e-6
    rates = np.abs(np.diff(path, axis=0)) / DT
    assert np.all(rates <= capped * (1 + 1e-6))
    # the joint that sets the duration runs at its speed; the reported rate is the true one
    slowest = np.argmax(np.abs(q1 - q0) / capped)
    assert rates[1:-2, slowest] == pytest.approx(capped[slowest], rel=1e-6)

    # a new command mid-move starts from where the arm is, without a jump, and stays within the caps
    cell.command(q0, robot.qd_max)
    cell.update(t + 0.05)
    half_way = joints_of(cell.arm)
    cell.command(q1, robot.qd_max)
    cell.update(t + 0.06)
    assert np.all(np.abs(joints_of(cell.arm) - half_way) <= robot.qd_max * DT * (1 + 1e-6))


def test_bad_moves_are_refused_and_leave_the_arm_alone():
    robot = Hp3jc()
    move = JointMove(robot, np.zeros(6))
    with pytest.raises(ValueError, match="outside the joint limits"):
        move.command([0, 0, 0, 0, 3.0, 0], np.ones(6), 0.0)  # B beyond 125 deg
    with pytest.raises(ValueError, match="> 0"):
        move.command(np.full(6, 0.1), [1, 1, 0, 1, 1, 1], 0.0)
    with pytest.raises(ValueError, match="6 finite"):
        move.command([0.1] * 5, np.ones(6), 0.0)
    assert not move.moving(0.0) and np.all(move.position(1.0) == 0)


# --------------------------------------------------------------------------- the cameras


def red_mask(rgb: np.ndarray) -> np.ndarray:
    return cv2.inRange(cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV), HSV_LOW, HSV_HIGH) > 0


def test_the_ball_is_seen_where_the_cameras_project_its_centre(world):
    cell = make_scene(world, ball_mode="track", ball_path="polygon", ball_speed=1.0,
                      ball_polygon=(0.30, -0.30, 0.20, 0.30, 0.30, 0.20, 0.50, 0.25, 0.55, 0.50, -0.25, 0.55))
    cell.command([0.0, -0.3, 1.2, 0.0, 0.0, 0.0], Hp3jc().qd_max)  # the arm leans back, out of the ball's way
    cell.update(1.0)
    for s in np.linspace(0.0, cell.path.length, 7, endpoint=False):
        cell.update(s / cell.p.ball_speed + 1.0)
        centre_world = transform_points(cell.T_world_base, cell.ball_base)[0]
        for image, T in zip(cell.render(), (cell.rig.T_world_left, cell.rig.T_world_right)):
            uv = project_world(CAMERA, T, centre_world)[0]
            distance = np.linalg.norm(transform_points(invert(T), centre_world)[0])
            radius_px = CAMERA.fx * cell.p.ball_radius / np.sqrt(distance ** 2 - cell.p.ball_radius ** 2)
            # only the ball's neighbourhood: the distractors are red too
            window = np.zeros(image.shape[:2], bool)
            u0, v0, r = int(uv[0]), int(uv[1]), int(2 * radius_px)
            window[max(v0 - r, 0):v0 + r, max(u0 - r, 0):u0 + r] = True
            vs, us = np.nonzero(red_mask(image) & window)
            assert np.hypot(us.mean() - uv[0], vs.mean() - uv[1]) < 2.0, (s, uv, us.mean(), vs.mean())
            # all of the disc is inside the thesis's colour range, whatever its shading
            assert us.size == pytest.approx(np.pi * radius_px ** 2, rel=0.15)


def test_distractors_are_red_visible_and_beyond_the_robots_reach(world):
    cell = make_scene(world, ball_mode="hidden")
    robot = cell.robot
    l_axis = transform_points(cell.T_world_base, [0.0, 0.0, robot.d[0]])[0]
    for image, T in zip(cell.render(), (cell.rig.T_world_left, cell.rig.T_world_right)):
        mask = red_mask(image)
        explained = np.zeros_like(mask)
        farthest_reach = np.linalg.norm(T[:3, 3] - l_axis) + robot.reach[1] + cell.p.ball_radius
        for centre in np.reshape(cell.p.distractors_positions, (-1, 3)):
            distance = np.linalg.norm(T[:3, 3] - centre)
            assert distance - cell.p.distractors_radius > farthest_reach + 0.3
            u, v = project_world(CAMERA, T, centre)[0]
            assert mask[int(round(v)), int(round(u))], f"distractor {centre} not red at its projection {u, v}"
            r_px = CAMERA.fx * cell.p.distractors_radius / distance
            cv2.circle(explained.view(np.uint8), (int(round(u)), int(round(v))), int(np.ceil(r_px + 2)), 1, -1)
        # nothing else in the room is in the target's colour range
        assert not np.any(mask & ~explained)


def test_the_layered_frame_is_the_whole_scene_drawn_at_once(world):
    cell = make_scene(world, ball_mode="tool", calibration_board=True)
    cell.command([0.4, 0.5, 0.3, 0.5, 0.6, 0.0], Hp3jc().qd_max)
    cell.update(5.0)
    for fast, whole in zip(cell.render(), cell.render_whole()):
        assert np.array_equal(fast, whole)


def test_the_chessboard_is_found_at_its_poses_and_calibrates_the_rig(world):
    cell = make_scene(world, ball_mode="hidden", calibration_board=True)
    p = cell.p
    pattern = tuple(p.calibration_pattern)
    pairs, found, residuals = [], 0, []
    for k in range(p.calibration_poses):
        t = (k + 0.5) * p.calibration_period
        cell.update(t)
        pair = cell.render()
        pairs.append(pair)
        for image, T in zip(pair, (cell.rig.T_world_left, cell.rig.T_world_right)):
            gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
            ok, corners = cv2.findChessboardCorners(gray, pattern)
            if not ok:
                continue
            found += 1
            corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1),
                                       (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.01)).reshape(-1, 2)
            truth = project_world(CAMERA, T, cell.board_corners_world(t))
            # the corner grid is symmetric: compare each found corner with the nearest true one
            nearest = np.linalg.norm(corners[:, None, :] - truth[None, :, :], axis=2).argmin(axis=1)
            residuals.append(corners - truth[nearest])
    assert found >= 0.9 * 2 * p.calibration_poses
    # the pictures obey the camera model to a fraction of a pixel: no bias (TinyRenderer's
    # half-pixel shift, uncorrected, makes it (+0.5, -0.5)) and aliasing noise only
    residuals = np.vstack(residuals)
    assert np.abs(residuals.mean(axis=0)).max() < 0.1, residuals.mean(axis=0)
    assert np.sqrt(np.mean(np.sum(residuals ** 2, axis=1))) < 0.45
    normals = np.array([cell.board_pose((k + 0.5) * p.calibration_period)[:3, 2] for k in range(p.calibration_poses)])
    assert np.degrees(np.arccos(np.clip(normals @ normals.mean(axis=0) / np.linalg.norm(normals.mean(axis=0)),
                                        -1, 1))).max() > 20  # varied poses, as calibration needs

    calibration, _ = calibrate_stereo(pairs, pattern, p.calibration_square)
    R_true, T_true = cell.rig.extrinsics()
    assert calibration.K1[:2, :3] == pytest.approx(CAMERA.K[:2, :3], abs=3.0)
    assert calibration.K2[:2, :3] == pytest.approx(CAMERA.K[:2, :3], abs=3.0)
    assert np.linalg.norm(calibration.T) == pytest.approx(p.stereo_baseline, rel=0.02)
    assert calibration.T.ravel() == pytest.approx(T_true, abs=0.005)
    # (the corners above pin each camera's pose; this is the calibration's own accuracy, which
    # fits distortion too on aliased corners)
    assert np.degrees(Rotation.from_matrix(calibration.R @ R_true.T).magnitude()) < 0.6


# Table 3.2: the 20 (S, L, U) poses of the camera-to-base calibration (R = B = T = 0), rad
TABLE_3_2 = np.array([
    [0, 0, 0], [0, -0.5, 0.5], [0, 0.5, 0.5], [0, 0.5, 1], [0, 0.5, 1.25], [0, 0.25, 1.25], [0, 0.75, 1.25],
    [0, 1, 1.25], [0.25, 1, 1.25], [-0.25, 1, 1.25], [-0.5, 1, 1.25], [0.5, 1, 1.25], [0.25, 0.5, 0.5],
    [0.25, 0.5, 1], [0.25, 0.25, 1.25], [0.25, 0.75, 1.25], [-0.25, 0.5, 0.5], [-0.25, 0.5, 1],
    [-0.25, 0.25, 1.25], [-0.25, 0.75, 1.25]])


def test_the_default_tracks_and_the_calibration_poses_are_in_reach_and_in_view(world):
    margin = 25  # px: a whole ball (radius ~20 px at 1.1 m) inside the image
    for path in ("figure8", "polygon"):
        cell = make_scene(world, ball_mode="track", ball_path=path)
        points = np.array([cell.path.point(s) for s in np.linspace(0, cell.path.length, 60)])
        assert all(cell.robot.workspace_contains(point) for point in points), path
        for T in (cell.rig.T_world_left, cell.rig.T_world_right):
            assert np.all(CAMERA.in_view(project_world(CAMERA, T, transform_points(cell.T_world_base, points)),
                                         margin)), path
        cell.close()
    # the thesis's calibration poses of the tool, seen by both cameras (tool mode needs them)
    tools = np.array([cell.robot.fkine(np.r_[q, 0, 0, 0])[:3, 3] for q in TABLE_3_2])
    for T in (cell.rig.T_world_left, cell.rig.T_world_right):
        assert np.all(CAMERA.in_view(project_world(CAMERA, T, transform_points(cell.T_world_base, tools)), margin))


def test_bad_scene_parameters_are_refused():
    with pytest.raises(ValueError, match="ball.mode"):
        Nxc100Params(ball_mode="floating")
    with pytest.raises(ValueError, match="ball.polygon"):
        Nxc100Params(ball_polygon=(0.4, 0.0, 0.3, 0.4))
    with pytest.raises(ValueError, match="stereo.center"):
        Nxc100Params(stereo_center=(1.0, 0.0))


# --------------------------------------------------------------------------- the node


class Hand:
    """The test's node: keeps the last images and joint states, sends joint commands."""

    def __init__(self) -> None:
        from vs_runtime.interfaces import Image, JointState, PointStamped
        from vs_runtime.ros import Node, QoSProfile

        self.node = Node("test_nxc100_hand")
        self._joint_state = JointState
        self.stamps = {"left": [], "right": []}
        self.joints: list[tuple[float, np.ndarray, np.ndarray]] = []
        self.tool: list[np.ndarray] = []
        for side in self.stamps:
            self.node.create_subscription(Image, f"/nxc100/{side}/image_raw",
                                          lambda msg, s=side: self._on_image(s, msg), QoSProfile(depth=5))
        self.node.create_subscription(JointState, "/nxc100/sim/joint_states", self._on_joints, 50)
        self.node.create_subscription(PointStamped, "/nxc100/ground_truth/tool",
                                      lambda m: self.tool.append(np.array([m.point.x, m.point.y, m.point.z])), 10)
        self.command_pub = self.node.create_publisher(JointState, "/nxc100/sim/joint_command", 10)

    def _on_image(self, side: str, msg) -> None:
        assert (msg.width, msg.height, msg.encoding) == (640, 480, "rgb8")
        self.stamps[side].append((msg.header.stamp.sec, msg.header.stamp.nanosec))

    def _on_joints(self, msg) -> None:
        t = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        assert list(msg.name) == list(JOINT_NAMES)
        self.joints.append((t, np.array(msg.position), np.array(msg.velocity)))

    def command(self, names, position, velocity) -> None:
        self.command_pub.publish(self._joint_state(name=list(names), position=[float(v) for v in position],
                                                   velocity=[float(v) for v in velocity], effort=[]))

    def spin_until(self, predicate, timeout: float, what: str) -> None:
        spin_until(self.node, predicate, timeout, what)


def test_sim_node_publishes_stereo_pairs_and_moves_the_arm_on_command(start_node):
    from vs_runtime.ros import init, try_shutdown

    proc, watch = start_node(["run", "vs_sim", "sim", "--ros-args", "-r", "__ns:=/nxc100", "-p", "scene:=nxc100",
                              "-p", "renderer:=tiny", "-p", "camera.noise_std:=2.0", "-p", "ball.mode:=tool"],
                             ready="scene nxc100")
    hand = None
    try:
        init(args=[])
        hand = Hand()
        hand.spin_until(lambda: len(hand.stamps["left"]) >= 4 and len(hand.stamps["right"]) >= 4 and hand.joints,
                        15.0, "stereo pairs and joint states")
        # each left image has a right one with the very same stamp (a pair)
        common = set(hand.stamps["left"]) & set(hand.stamps["right"])
        assert len(common) >= 3 and len(set(hand.stamps["left"])) == len(hand.stamps["left"])
        assert np.all(hand.joints[-1][1] == 0)  # at home

        # names in another order than s..t: the node maps them
        robot = Hp3jc()
        target = np.array([0.3, 0.2, 0.1, 0.0, 0.4, -0.2])
        order = [5, 0, 4, 1, 3, 2]
        hand.command([JOINT_NAMES[i] for i in order], target[order], np.full(6, 1.0))
        hand.spin_until(lambda: np.abs(hand.joints[-1][1]).max() > 0, 5.0, "the arm starts moving")
        t_start = hand.joints[-1][0]
        hand.spin_until(lambda: np.allclose(hand.joints[-1][1], target, atol=1e-9), 5.0, "the arm arrives")
        # B has the longest way: 0.4 rad at 1 rad/s; the move ends at the first step at or after that
        left_home = max(t for t, q, _ in hand.joints if np.all(q == 0))
        arrived = min(t for t, q, _ in hand.joints if np.allclose(q, target, atol=1e-9))
        assert arrived - left_home == pytest.approx(0.4 + DT / 2, abs=DT / 2 + 1e-6)
        assert t_start == pytest.approx(left_home + DT)
        moving = [j for j in hand.joints if np.any(j[2] != 0)]
        assert all(v == pytest.approx(target / 0.4) for _, _, v in moving)  # all joints together, straight
        # the state of the arriving step still carries that step's rate; the next one is at rest
        hand.spin_until(lambda: np.all(hand.joints[-1][2] == 0), 1.0, "the arm is reported at rest")
        assert np.allclose(hand.joints[-1][1], target, atol=1e-9)
        n = len(hand.tool)
        hand.spin_until(lambda: len(hand.tool) >= n + 2, 5.0, "ground truth of the tool after the move")
        assert hand.tool[-1] == pytest.approx(robot.fkine(target)[:3, 3], abs=1e-9)

        # a target out of the joint limits is refused; the arm stays
        hand.command(JOINT_NAMES, [0, 0, 0, 0, 3.0, 0], np.ones(6))
        assert watch.wait_for(lambda line: "sim/joint_command refused" in line, 5.0), watch.text()
        n = len(hand.joints)
        hand.spin_until(lambda: len(hand.joints) >= n + 20, 5.0, "joint states after the refusal")
        assert all(np.allclose(j[1], target, atol=1e-9) for j in hand.joints[n:])

        assert proc.poll() is None, watch.text()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=10) == 0, watch.text()
        assert "Traceback" not in watch.text()
    finally:
        if hand is not None:
            hand.node.destroy_node()
        try_shutdown()


def test_in_lockstep_the_sim_waits_for_the_answer_to_each_stereo_pair(start_node):
    import time

    from vs_runtime.interfaces import Header, PointStamped
    from vs_runtime.ros import init, spin_once, try_shutdown

    proc, watch = start_node(["run", "vs_sim", "sim", "--ros-args", "-r", "__ns:=/nxc100", "-p", "scene:=nxc100",
                              "-p", "renderer:=tiny", "-p", "real_time_factor:=0.0",
                              "-p", "lockstep.topics:=['target/point:geometry_msgs/msg/PointStamped']",
                              "-p", "lockstep.timeout:=30.0"],
                             ready="lockstep on ['target/point")
    hand = None
    try:
        init(args=[])
        hand = Hand()
        answer = hand.node.create_publisher(PointStamped, "/nxc100/target/point", 10)
        hand.spin_until(lambda: hand.stamps["left"] and hand.stamps["right"], 15.0, "the first pair")
        for _ in range(3):
            frame = hand.stamps["left"][-1]
            # unanswered, simulated time stands still: no next pair, however fast the sim may run
            end = time.monotonic() + 0.5
            while time.monotonic() < end:
                spin_once(hand.node, timeout_sec=0.02)
            assert hand.stamps["left"][-1] == hand.stamps["right"][-1] == frame
            stamp = Header().stamp
            stamp.sec, stamp.nanosec = frame
            answer.publish(PointStamped(header=Header(stamp=stamp, frame_id="left_camera_optical_frame")))
            hand.spin_until(lambda: hand.stamps["left"][-1] != frame, 5.0, "the next pair after the answer")
            next_ns = hand.stamps["left"][-1][0] * 10 ** 9 + hand.stamps["left"][-1][1]
            assert next_ns - (frame[0] * 10 ** 9 + frame[1]) == 100_000_000  # one camera period later
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=10) == 0, watch.text()
    finally:
        if hand is not None:
            hand.node.destroy_node()
        try_shutdown()
