"""The I.Ca.Ro. vision unit (seed 002, section 3.2): on views of the pybullet scene, in-process, then the node as
a process with its serial backend on a pty, fed good, degenerate and hostile images and camera_info."""
from __future__ import annotations

import os
import random
import subprocess
import time

import cv2
import numpy as np
import pytest

import fuzz_messages as fm
from graph_helpers import OutputWatcher, spin_until, vs_command
from vs_common.camera_model import camera_info_msg
from vs_drivers.cvs_link import FrameParser, Status
from vs_drivers.cvs_unit import CVS_BLOBS, VisionUnit, distortion_from_info, undistort
from vs_perception.blobs import BlobParams, order_points
from vs_perception.pose import circle_points, square_centre, target_pose
from vs_sim.icaro_loop import IcaroScenario
from vs_sim.icaro_scene import R_WORLD_E, CylinderTarget, EyeInHandCamera, IcaroBody
from vs_sim.nxc100_scene import rendering_camera
from vs_sim.world import SimWorld

SCENARIO = IcaroScenario.load()
CAMERA = SCENARIO.camera
BASE = np.array([0.0, 0.0, 1.3])
NO_DISTORTION = np.zeros(0)
# the rendered circles are 16-gons, and the binary centroid of their pixels is measured 0.77 px off the
# projected centre at worst (EGL and TinyRenderer alike, blur 3, goal and start views)
CENTROID_PX = 1.0


def expected_pixels(q: np.ndarray) -> np.ndarray:
    """The circle centres' projections with the platform at q, in the unit's order."""
    return order_points(CAMERA.project(SCENARIO.points_in_camera(q)))


def edge_q() -> np.ndarray:
    """Carriages at the grasp height that put the leftmost circle's centre 10 px from the image's left edge."""
    q = SCENARIO.goal_q()
    pixels = CAMERA.project(SCENARIO.points_in_camera(q))
    depth = SCENARIO.points_in_camera(q)[:, 2].mean()
    shift_c = np.array([(pixels[:, 0].min() - 10.0) * depth / CAMERA.fx, 0.0, 0.0])  # camera along +x_c
    return SCENARIO.robot.joints(SCENARIO.robot.position(q) + SCENARIO.R_e_c_true.T @ shift_c)


@pytest.fixture(scope="module")
def views() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """name -> (q, rgb8 image) of the eye-in-hand camera: at the grasp, at the start, a circle cut by the edge."""
    world = SimWorld(1e-3, "auto")
    try:
        body = IcaroBody(world, SCENARIO.robot, BASE, SCENARIO.goal_q())
        CylinderTarget(world, BASE + SCENARIO.target_points @ R_WORLD_E.T, SCENARIO.params["target.circle_diameter"])
        eye = EyeInHandCamera(CAMERA, SCENARIO.R_e_c_true, SCENARIO.camera_position_e)
        out = {}
        for name, q in (("goal", SCENARIO.goal_q()), ("start", SCENARIO.q0), ("edge", edge_q())):
            body.reset(q)
            pose = eye.pose_world(body.platform_pose_world())
            out[name] = q, world.render(rendering_camera(CAMERA, world.renderer), pose)
        return out
    finally:
        world.close()


def unit() -> VisionUnit:
    return VisionUnit(BlobParams(**CVS_BLOBS), 60.0, 5)


def degenerate(views) -> dict[str, tuple[np.ndarray, Status, str, str]]:
    """name -> (image, status, kind, how the reason begins) of views that must give no features."""
    q, goal = views["goal"]
    pixels = np.round(expected_pixels(q)).astype(int)
    radius = int(SCENARIO.params["target.circle_diameter"] * CAMERA.fx / SCENARIO.points_in_camera(q)[:, 2].min())
    three = goal.copy()
    cv2.circle(three, tuple(pixels[2]), radius, (7, 7, 7), -1)  # one circle hidden (the gripper, a shadow)
    merged = goal.copy()
    cv2.line(merged, tuple(pixels[0]), tuple(pixels[1]), (250, 250, 250), 20)  # a glare joins two circles
    return {"three circles": (three, Status.WRONG_COUNT, "wrong_count", "found 3 particles, expected 4"),
            "merged circles": (merged, Status.WRONG_COUNT, "merged", "2 particles and 1 misshapen"),
            "a circle at the edge": (views["edge"][1], Status.AT_BORDER, "at_border", "1 particle(s) of a circle"),
            "no circle": (np.full_like(goal, 7), Status.NO_PARTICLE, "no_particle", "no particle")}


# --------------------------------------------------------------------------- in-process


def test_centroids_are_the_circles_projections_in_p4p_s_order_and_give_the_true_t_B(views):
    vision = unit()
    for name in ("goal", "start"):
        q, image = views[name]
        result = vision.process(image, CAMERA, NO_DISTORTION)
        assert result.ok, result.reason
        error = np.linalg.norm(result.points - expected_pixels(q), axis=1)
        assert error.max() < CENTROID_PX, (name, error)
        # p4p_pose's pose from them: t_B (eq. 5) where the scene has the target's centre. Measured 0.43-0.48 mm
        # nearer along the optical axis at 0.25 and 0.36 m (the rendered square is 0.18% larger than projected)
        t_B = square_centre(target_pose(result.points, CAMERA, circle_points(SCENARIO.side)), SCENARIO.side)
        truth = SCENARIO.points_in_camera(q).mean(axis=0)
        assert np.linalg.norm(t_B - truth) < 1e-3, (name, t_B, truth)


def test_degenerate_views_give_no_points_and_say_why_and_tracking_resumes(views):
    vision = unit()
    for name, (image, status, kind, reason) in degenerate(views).items():
        result = vision.process(image, CAMERA, NO_DISTORTION)
        assert (result.status, result.kind, len(result.points)) == (status, kind, 0), (name, result)
        assert result.reason.startswith(reason), (name, result.reason)
    small = vision.process(views["goal"][1][:480, :640], CAMERA, NO_DISTORTION)
    assert (small.status, small.reason) == (Status.CAMERA_FAULT, "image 640x480, camera_info 1024x768")
    q, goal = views["goal"]
    resumed = vision.process(goal, CAMERA, NO_DISTORTION)
    assert resumed.ok and np.linalg.norm(resumed.points - expected_pixels(q), axis=1).max() < CENTROID_PX


def test_centroids_are_undistorted_with_the_camera_info_s_coefficients():
    info = camera_info_msg(CAMERA, distortion=[-0.25, 0.12, 0.001, -0.0005, 0.0])
    d = distortion_from_info(info)
    true = SCENARIO.points_in_camera(SCENARIO.q0)
    seen, _ = cv2.projectPoints(true, np.zeros(3), np.zeros(3), CAMERA.K, d)
    assert np.abs(undistort(seen.reshape(-1, 2), CAMERA, d) - CAMERA.project(true)).max() < 1e-3
    info.distortion_model = "equidistant"
    with pytest.raises(ValueError, match="'equidistant' with 5 coefficients"):
        distortion_from_info(info)


# --------------------------------------------------------------------------- the node


def test_node_answers_every_image_streams_the_same_results_on_serial_and_survives_hostile_input(views, start_node):
    from vs_common.image import numpy_to_image
    from vs_runtime.interfaces import CameraInfo, DiagnosticArray, Image, PolygonStamped
    from vs_runtime.ros import Node, init, try_shutdown

    master, slave = os.openpty()
    ns = "/cvs_test"
    proc = subprocess.Popen(vs_command("run", "vs_drivers", "cvs", "--ros-args", "-r", f"__ns:={ns}",
                                       "-p", "backend:=serial", "-p", f"serial.port:={os.ttyname(slave)}",
                                       "-p", "image_reliable:=true"),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=start_node.env)
    start_node.procs.append(proc)
    watch = OutputWatcher(proc)
    os.set_blocking(master, False)
    parser, frames = FrameParser(image_size=(CAMERA.width, CAMERA.height)), []
    line_cut = []  # the controller's end closed: the unit must go on without its line
    init(args=[])
    node = Node("cvs_camera")
    try:
        image_pub = node.create_publisher(Image, f"{ns}/camera/image_raw", 10)
        info_pub = node.create_publisher(CameraInfo, f"{ns}/camera/camera_info", 10)
        answers: list = []
        node.create_subscription(PolygonStamped, f"{ns}/features", answers.append, 10)
        counts: dict[str, str] = {}
        node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: counts.update(
            {kv.key: kv.value for s in m.status if s.name == "cvs: vision unit" for kv in s.values}), 10)

        def read_serial() -> None:
            if line_cut:
                return
            try:
                frames.extend(parser.feed(os.read(master, 65536)))
            except BlockingIOError:
                pass

        spin_until(node, lambda: image_pub.get_subscription_count() and info_pub.get_subscription_count(), 30.0,
                   "the unit subscribes", every=read_serial, context=watch.text)
        stamps = iter(range(1, 10 ** 9))

        def gray(image: np.ndarray):
            msg = numpy_to_image(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY), "mono8")
            msg.header.stamp.sec = next(stamps)
            return msg

        def send(pub, msg, answered) -> None:
            """Publish until ``answered()``: the first samples after a match may reach a reader not matched back."""
            sent = [0.0]

            def again() -> None:
                read_serial()
                if time.monotonic() - sent[0] > 0.5:
                    pub.publish(msg)
                    sent[0] = time.monotonic()
            spin_until(node, answered, 10.0, "an answer", every=again, context=watch.text)

        def answer_to(msg):
            stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
            return [a for a in answers if (a.header.stamp.sec, a.header.stamp.nanosec) == stamp]

        def ask(msg) -> int:
            send(image_pub, msg, lambda: answer_to(msg))
            return len(answer_to(msg)[-1].polygon.points)

        goal = views["goal"][1]
        assert ask(gray(goal)) == 0  # no camera_info yet
        info_pub.publish(camera_info_msg(CAMERA))
        good = gray(goal)
        send(image_pub, good, lambda: any(len(a.polygon.points) == 4 for a in answer_to(good)))
        first = answer_to(good)[-1]
        assert first.header.frame_id == good.header.frame_id
        features = np.array([[p.x, p.y] for p in first.polygon.points])
        assert np.linalg.norm(features - expected_pixels(views["goal"][0]), axis=1).max() < CENTROID_PX
        for name, (image, *_) in degenerate(views).items():
            assert ask(gray(image)) == 0, name
        rng = random.Random(fm.seed())
        invented = []
        for case, what, msg in [*fm.images(lambda: gray(goal), rng),
                                *fm.with_stamps(lambda: gray(goal), lambda: node.get_clock().now().nanoseconds)]:
            before = len(answers)
            send(image_pub, msg, lambda: len(answers) > before)
            valid_stamp = msg.header.stamp.sec >= 0 and msg.header.stamp.nanosec < 10 ** 9
            readable = what in ("big-endian flag on 8-bit data", "random bytes") or (case == "stamp" and valid_stamp)
            if answers[-1].polygon.points and not readable:
                invented.append(what)
        assert invented == [], f"features from images that cannot be read, or under invalid stamps: {invented}"
        for _, _, info in fm.camera_infos(lambda: camera_info_msg(CAMERA), rng):
            info_pub.publish(info)
            ask(gray(goal))
        info_pub.publish(camera_info_msg(CAMERA))
        last = gray(goal)
        send(image_pub, last, lambda: any(len(a.polygon.points) == 4 for a in answer_to(last)))

        # one frame on the line per answer, in the same order, with the same centroids (float32) or none
        spin_until(node, lambda: len(frames) >= len(answers), 10.0, f"{len(answers)} frames", every=read_serial,
                   context=lambda: f"{len(frames)} frames, {parser.counters()}, {counts}")
        assert len(frames) == len(answers) and parser.counters()["dropped"] == 0, parser.counters()
        for answer, frame in zip(answers, frames):
            points = [(p.x, p.y) for p in answer.polygon.points]
            assert frame.ok == bool(points) and np.allclose(frame.points, points, atol=1e-3), (frame, points)
        statuses = [f.status for f in frames]
        assert statuses[0] is Status.CAMERA_FAULT and {Status.AT_BORDER, Status.NO_PARTICLE} <= set(statuses)
        spin_until(node, lambda: counts.get("frames_sent") == str(len(frames)), 5.0,
                   f"every result counted on /diagnostics (last: {counts})")
        kinds = ("wrong_count", "merged", "at_border", "no_particle", "bad_camera_info")
        assert all(int(counts[k]) >= 1 for k in kinds), counts

        os.close(master)
        line_cut.append(True)
        after = gray(goal)
        assert ask(after) == 4
        spin_until(node, lambda: int(counts.get("send_errors", 0)) >= 1 and int(counts["port_errors"]) >= 1, 5.0,
                   f"the failed line counted on /diagnostics (last: {counts})")
        assert proc.poll() is None and "Traceback" not in watch.text(), watch.text()
        assert "a callback failed" not in watch.text(), "a refusal must be the node's own, not the spin loop's"
    finally:
        node.destroy_node()
        try_shutdown()
        os.close(slave)
        if not line_cut:
            os.close(master)
