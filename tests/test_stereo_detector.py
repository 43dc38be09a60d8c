"""The NXC-100 stereo_detector node and ``vs calibrate stereo`` (seed 001, chapter 2).

The node runs as its own process under /nxc100 with the calibration files of test_stereo's
distorted, toed-in rig; this process plays the two webcams, publishing pairs that test_stereo's
ray caster renders, and reads what the node answers. Calibration uses test_stereo's chessboard
renderer, from saved PNG pairs and from live topics.
"""
from __future__ import annotations

import logging
import re
import signal
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest

from graph_helpers import OutputWatcher, private_env, vs_command, spin_until
from test_stereo import (BALL, C_RIGHT, D_LEFT, D_RIGHT, K_LEFT, K_RIGHT, R_RIG, RIG, STEREO_SCENE,
                         T_RIG, _board_image, _board_poses, _DistortingCamera, render_view)
from vs_perception.calibrate_stereo import main as calibrate_main
from vs_perception.stereo import Rectifier, StereoCalibration
from vs_perception.stereo_detector_node import StampPairer

LOG = logging.getLogger("test_stereo_detector")
NS = "/nxc100"
TRUE_RECTIFIER = Rectifier(RIG)


# --------------------------------------------------------------------------- pairing, in-process


def test_pairer_pairs_identical_stamps_in_either_order_and_counts_the_unmatched():
    pairer = StampPairer(timeout_s=0.5, capacity=3)
    assert pairer.add(1, 100, "R100", now_s=0.0) is None
    assert pairer.add(0, 100, "L100", now_s=0.01) == ("L100", "R100")
    assert pairer.add(0, 200, "L200", now_s=0.1) is None
    assert pairer.add(1, 201, "R201", now_s=0.1) is None  # 1 ns apart is not the same stamp
    assert pairer.waiting() == 2 and pairer.unmatched == 0
    pairer.expire(now_s=0.59)
    assert pairer.waiting() == 2
    pairer.expire(now_s=0.61)
    assert pairer.waiting() == 0 and pairer.unmatched == 2
    # a pair at t settles the waiting images older than t: in-order streams cannot pair them any more
    pairer.add(0, 300, "L300", now_s=1.0)
    pairer.add(1, 350, "R350", now_s=1.0)
    assert pairer.add(1, 400, "R400", now_s=1.0) is None
    assert pairer.add(0, 400, "L400", now_s=1.0) == ("L400", "R400")
    assert pairer.waiting() == 0 and pairer.unmatched == 4
    # at most `capacity` images wait per side: the oldest go
    for stamp in (500, 600, 700, 800):
        pairer.add(0, stamp, f"L{stamp}", now_s=2.0)
    assert pairer.waiting() == 3 and pairer.unmatched == 5
    assert pairer.add(1, 500, "R500", now_s=2.0) is None
    with pytest.raises(ValueError, match="timeout"):
        StampPairer(timeout_s=0.0, capacity=1)


# --------------------------------------------------------------------------- the node as a process


def _write_calibration(directory, calibration: StereoCalibration) -> dict[str, str]:
    paths = {name: str(directory / f"{name}.yaml") for name in ("left", "right", "extrinsics")}
    calibration.to_yaml(paths["left"], paths["right"], paths["extrinsics"])
    return paths


def _detector_command(paths: dict[str, str], *extra: str) -> list[str]:
    return vs_command("run", "vs_perception", "stereo_detector", "--ros-args", "-r", f"__ns:={NS}",
                      *(arg for name, path in paths.items() for arg in ("-p", f"calibration.{name}:={path}")), *extra)


class Webcams:
    """This process's node: publishes stereo pairs (rgb8) and keeps what the detector answers."""

    def __init__(self) -> None:
        from vs_runtime.interfaces import DiagnosticArray, DisparityImage, Image, PointStamped
        from vs_runtime.ros import Node, QoSProfile

        self.node = Node("test_stereo_webcams")
        self.left = self.node.create_publisher(Image, f"{NS}/left/image_raw", QoSProfile(depth=5))
        self.right = self.node.create_publisher(Image, f"{NS}/right/image_raw", QoSProfile(depth=5))
        self.points: dict[int, tuple[str, np.ndarray]] = {}
        self.disparities: list = []
        self.diagnostics: list[dict[str, str]] = []
        self.node.create_subscription(PointStamped, f"{NS}/target/point", self._on_point, 10)
        self.node.create_subscription(DisparityImage, f"{NS}/disparity", self.disparities.append, 2)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)

    def _on_point(self, msg) -> None:
        stamp = msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec
        self.points[stamp] = (msg.header.frame_id, np.array([msg.point.x, msg.point.y, msg.point.z]))

    def _on_diagnostics(self, msg) -> None:
        for status in msg.status:
            if status.name.startswith("stereo_detector"):
                self.diagnostics.append({kv.key: kv.value for kv in status.values})

    def publish(self, left_bgr: np.ndarray, right_bgr: np.ndarray, left_ns: int, right_ns: int) -> None:
        from vs_common.image import numpy_to_image
        from vs_runtime.interfaces import Header, Time

        for pub, bgr, stamp in ((self.left, left_bgr, left_ns), (self.right, right_bgr, right_ns)):
            header = Header(stamp=Time(sec=stamp // 10 ** 9, nanosec=stamp % 10 ** 9), frame_id="")
            pub.publish(numpy_to_image(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), "rgb8", header))

    def spin_until(self, predicate, timeout: float, what: str) -> None:
        spin_until(self.node, predicate, timeout, what, context=lambda: f"detector counts {self.counts()}")

    def counts(self) -> dict[str, int]:
        """The detector's latest counters (diagnostics); empty before the first report."""
        return {k: int(v) for k, v in self.diagnostics[-1].items() if v.isdigit()} if self.diagnostics else {}

    def wait_counts(self, expected: dict[str, int], timeout: float = 5.0) -> dict[str, int]:
        self.spin_until(lambda: all(self.counts().get(k) == v for k, v in expected.items()), timeout,
                        f"diagnostics with {expected} (last: {self.counts()})")
        return self.counts()


@pytest.fixture(scope="module")
def rendered():
    """Raw left/right views of test_stereo's ball scene through the distorted, toed-in rig."""
    return (render_view(K_LEFT, D_LEFT, np.eye(3), np.zeros(3), STEREO_SCENE),
            render_view(K_RIGHT, D_RIGHT, R_RIG, T_RIG, STEREO_SCENE))


@pytest.fixture(scope="module")
def domain():
    env = private_env()
    with pytest.MonkeyPatch.context() as patch:
        for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE"):
            patch.setenv(key, env[key])
        yield env


@pytest.fixture(scope="module")
def webcams(domain):
    from vs_runtime.ros import init, try_shutdown

    init(args=[])
    cams = Webcams()
    yield cams
    cams.node.destroy_node()
    try_shutdown()


@pytest.fixture(scope="module")
def detector(domain, webcams, tmp_path_factory):
    paths = _write_calibration(tmp_path_factory.mktemp("calibration"), RIG)
    # Reliable images: each pair must reach the node for the counts below to be exact.
    proc = subprocess.Popen(_detector_command(paths, "-p", "image_reliable:=true", "-p", "pair_timeout:=0.3"),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=domain)
    watch = OutputWatcher(proc)
    try:
        assert watch.wait_for(lambda line: "rectified f" in line, 30), watch.text()
        webcams.spin_until(lambda: webcams.left.get_subscription_count() and webcams.right.get_subscription_count()
                           and webcams.diagnostics, 15, "the detector subscribes and reports")
        yield proc, watch
        assert proc.poll() is None, watch.text()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=10) == 0, watch.text()
        assert "Traceback" not in watch.text(), watch.text()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


STAMP_NS = 1_700_000_000 * 10 ** 9


def test_ball_centre_in_the_raw_left_frame_within_2cm_and_the_disparity_image(detector, webcams, rendered):
    before = webcams.counts()
    webcams.publish(*rendered, STAMP_NS, STAMP_NS)
    webcams.spin_until(lambda: STAMP_NS in webcams.points and webcams.disparities, 5, "target/point and disparity")
    frame, point = webcams.points[STAMP_NS]
    assert frame == "left_camera_optical_frame"
    # BALL is in the raw left camera frame; the rectified frame is rotated from it by R1 (1.7 deg
    # here), which would put the point 3.4 cm off: the node must undo it
    assert np.linalg.norm(point - BALL) < 0.02, (point, BALL)
    assert np.linalg.norm(TRUE_RECTIFIER.R1 @ BALL - BALL) > 0.03

    msg = webcams.disparities[-1]
    assert msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec == STAMP_NS
    assert msg.image.encoding == "32FC1" and (msg.image.width, msg.image.height) == RIG.image_size
    assert msg.f == pytest.approx(TRUE_RECTIFIER.f, rel=1e-6)
    assert msg.t == pytest.approx(np.linalg.norm(C_RIGHT), rel=1e-6)
    assert (msg.min_disparity, msg.max_disparity, msg.delta_d) == (-32.0, 63.0, 1 / 16)  # Table 2.1
    disparity = np.frombuffer(msg.image.data, np.float32).reshape(msg.image.height, msg.image.width)
    window = msg.valid_window
    assert (window.x_offset, window.width) == (72, 640 - 72 - 9)  # 63 + 19 // 2 columns have no match
    assert np.all(disparity[:, :window.x_offset] < msg.min_disparity)  # the message's mark of invalid
    # Z = f T / d at the ball's image centre is its surface, one radius in front of the centre along the ray
    centre_rect = TRUE_RECTIFIER.R1 @ BALL
    u, v, w = TRUE_RECTIFIER.P1 @ np.append(centre_rect, 1.0)
    d = np.median(disparity[int(round(v / w)) - 2:int(round(v / w)) + 3, int(round(u / w)) - 2:int(round(u / w)) + 3])
    surface_z = centre_rect[2] * (1 - 0.038 / np.linalg.norm(centre_rect))
    assert msg.f * msg.t / d == pytest.approx(surface_z, abs=0.02)

    after = webcams.wait_counts({"pairs": before["pairs"] + 1, "detections": before["detections"] + 1})
    assert after["frames"] == before["frames"] + 2 and after["missed"] == before["missed"]
    mean_ms = float(webcams.diagnostics[-1]["mean_ms"])
    assert 0 < mean_ms < 1000
    LOG.info("ball at %s m (truth %s), error %.1f mm, %.1f ms per pair", np.round(point, 4), BALL,
             1000 * np.linalg.norm(point - BALL), mean_ms)


def test_a_pair_without_the_ball_publishes_nothing_and_counts_a_miss(detector, webcams, rendered):
    grey = [cv2.cvtColor(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), cv2.COLOR_GRAY2BGR) for image in rendered]
    before = webcams.counts()
    no_ball, ball = STAMP_NS + 10 ** 8, STAMP_NS + 2 * 10 ** 8
    webcams.publish(*grey, no_ball, no_ball)
    webcams.wait_counts({"pairs": before["pairs"] + 1, "missed": before["missed"] + 1})
    # the next pair with the ball comes after on the same ordered topic: had the ball-less pair
    # given a point, it would be here by then
    webcams.publish(*rendered, ball, ball)
    webcams.spin_until(lambda: ball in webcams.points, 5, "the point of the next pair")
    assert no_ball not in webcams.points
    webcams.wait_counts({"pairs": before["pairs"] + 2, "detections": before["detections"] + 1})


def test_a_negative_stamp_is_dropped_with_a_message_and_the_node_lives_on(detector, webcams, rendered):
    """Refused with its reason (rclpy's Time.from_msg would raise on it), counted, and the node goes on."""
    proc, watch = detector
    before = webcams.counts()
    later = STAMP_NS + 7 * 10 ** 8
    webcams.publish(*rendered, -10 ** 9, -10 ** 9)  # sec = -1
    assert watch.wait_for(lambda line: "stamp sec -1 is negative" in line, 10), watch.text()
    webcams.publish(*rendered, later, later)
    webcams.spin_until(lambda: later in webcams.points, 5, "the point of the next, good pair")
    webcams.wait_counts({"frames": before["frames"] + 4, "pairs": before["pairs"] + 1,
                         "detections": before["detections"] + 1})
    assert proc.poll() is None, watch.text()


def test_images_with_different_stamps_are_not_paired(detector, webcams, rendered):
    before = webcams.counts()
    left_stamp, right_stamp, later = STAMP_NS + 3 * 10 ** 8, STAMP_NS + 3 * 10 ** 8 + 10 ** 6, STAMP_NS + 4 * 10 ** 8
    webcams.publish(*rendered, left_stamp, right_stamp)
    # both wait, then time out (0.3 s) unpaired
    webcams.wait_counts({"frames": before["frames"] + 2, "unmatched": before["unmatched"] + 2,
                         "pairs": before["pairs"], "waiting": 0})
    webcams.publish(*rendered, later, later)
    webcams.spin_until(lambda: later in webcams.points, 5, "the point of the next, matched pair")
    assert left_stamp not in webcams.points and right_stamp not in webcams.points
    webcams.wait_counts({"pairs": before["pairs"] + 1, "unmatched": before["unmatched"] + 2})


def test_a_pair_of_the_wrong_size_is_refused_and_counted(detector, webcams, rendered):
    before = webcams.counts()
    small, later = STAMP_NS + 5 * 10 ** 8, STAMP_NS + 6 * 10 ** 8
    webcams.publish(*(image[::2, ::2] for image in rendered), small, small)
    webcams.wait_counts({"pairs": before["pairs"] + 1, "bad_pairs": before["bad_pairs"] + 1})
    webcams.publish(*rendered, later, later)
    webcams.spin_until(lambda: later in webcams.points, 5, "the point of the next pair")
    assert small not in webcams.points
    assert detector[1].wait_for(lambda line: "refused pair: left image is 320x240" in line, 5), detector[1].text()


def test_a_missing_or_invalid_calibration_file_stops_the_node_naming_it(tmp_path):
    paths = _write_calibration(tmp_path, RIG)
    missing = dict(paths, left=str(tmp_path / "nowhere" / "left.yaml"))
    invalid = dict(paths, extrinsics=str(tmp_path / "broken.yaml"))
    (tmp_path / "broken.yaml").write_text("R: {rows: 3, cols: 3, data: [1, 0, 0]}\nT: [0.1, 0, 0]\n")
    env = private_env()
    procs = [subprocess.Popen(_detector_command(p), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env)
             for p in (missing, invalid)]
    outputs = [proc.communicate(timeout=30)[0].decode() for proc in procs]
    for proc, output, culprit in zip(procs, outputs, (missing["left"], invalid["extrinsics"])):
        assert proc.returncode != 0, output
        assert culprit in output and "Traceback" not in output, output
    assert "calibration.left" in outputs[0] and "does not exist" in outputs[0]
    assert "'R' must be 3x3" in outputs[1]


# --------------------------------------------------------------------------- vs calibrate stereo


@pytest.fixture(scope="module")
def board_pairs():
    """20 (left, right) grey views of the 9x6 board through the rig, as in test_stereo."""
    image, to_metres = _board_image()
    left_camera, right_camera = _DistortingCamera(K_LEFT, D_LEFT), _DistortingCamera(K_RIGHT, D_RIGHT)
    return [(left_camera.view(image, to_metres, R, t),
             right_camera.view(image, to_metres, R_RIG @ R, R_RIG @ t + T_RIG))
            for R, t in _board_poses(20, np.random.default_rng(7))]


def _check_calibration_files(directory) -> StereoCalibration:
    loaded = StereoCalibration.from_camera_info_yaml(*(directory / f"{name}.yaml"
                                                       for name in ("left", "right", "extrinsics")))
    rectifier = Rectifier(loaded)
    assert rectifier.f == pytest.approx(TRUE_RECTIFIER.f, rel=0.01)
    assert rectifier.baseline_m == pytest.approx(np.linalg.norm(C_RIGHT), rel=0.01)
    np.testing.assert_allclose(np.diag(loaded.K1)[:2], np.diag(K_LEFT)[:2], rtol=0.01)
    return loaded


def test_calibrate_from_saved_pairs_writes_yaml_the_detector_reads(board_pairs, tmp_path, capsys):
    images = tmp_path / "pairs"
    images.mkdir()
    for index, (left, right) in enumerate(board_pairs):
        cv2.imwrite(str(images / f"left_{index:02d}.png"), left)
        cv2.imwrite(str(images / f"right_{index:02d}.png"), right)
    blank = np.full_like(board_pairs[0][0], 128)
    cv2.imwrite(str(images / "left_zz.png"), blank)
    cv2.imwrite(str(images / "right_zz.png"), board_pairs[0][1])

    assert calibrate_main(["--images", str(images), "--output", str(tmp_path / "out")]) == 0
    printed = capsys.readouterr().out
    _check_calibration_files(tmp_path / "out")
    assert "from 20 of 21 pairs (board not found in both: zz)" in printed
    rms = [float(x) for x in re.search(r"left ([\d.]+) px, right ([\d.]+) px, stereo ([\d.]+) px", printed).groups()]
    assert max(rms) < 0.3
    f, baseline = (float(x) for x in re.search(r"rectified f ([\d.]+) px, baseline ([\d.]+) m", printed).groups())
    assert f == pytest.approx(TRUE_RECTIFIER.f, rel=0.01) and baseline == pytest.approx(0.12, rel=0.01)

    (images / "right_zz.png").unlink()
    assert calibrate_main(["--images", str(images), "--output", str(tmp_path / "out2")]) == 1
    assert "left_zz.png has no right_zz.png" in capsys.readouterr().err
    assert not (tmp_path / "out2").exists()
    with pytest.raises(SystemExit):
        calibrate_main(["--images", str(images), "--board", "9by6", "--output", str(tmp_path / "out2")])


def test_calibrate_from_live_topics_keeps_board_pairs_at_the_minimum_interval(domain, webcams, board_pairs,
                                                                           tmp_path):
    from vs_common.image import numpy_to_image
    from vs_runtime.interfaces import Header, Time
    from vs_runtime.ros import spin_once

    ns, count = "/calib", 6
    command = [sys.executable, "-c", "import sys; from vs_perception.calibrate_stereo import main; "
               "sys.exit(main(sys.argv[1:]))", "--topics", "--ns", ns, "--pairs", str(count), "--min-interval", "0.5",
               "--save", str(tmp_path / "saved"), "--output", str(tmp_path / "out"), "--timeout", "30"]
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=domain)
    watch = OutputWatcher(proc)
    pubs = [webcams.node.create_publisher(type(numpy_to_image(board_pairs[0][0], "mono8")), f"{ns}/{side}/image_raw",
                                          5) for side in ("left", "right")]
    try:
        webcams.spin_until(lambda: all(p.get_subscription_count() for p in pubs), 30, "the calibrator subscribes")
        # a pair every 0.25 s of image time, every third one without the board in the right image
        sent, blank_stamps, next_send = 0, set(), 0.0
        while proc.poll() is None:
            if time.monotonic() >= next_send:
                stamp = sent * 250_000_000
                left, right = board_pairs[sent % len(board_pairs)]
                if sent % 3 == 2:
                    right = np.full_like(right, 128)
                    blank_stamps.add(stamp)
                header = Header(stamp=Time(sec=stamp // 10 ** 9, nanosec=stamp % 10 ** 9), frame_id="")
                for pub, image in zip(pubs, (left, right)):
                    pub.publish(numpy_to_image(image, "mono8", header))
                sent, next_send = sent + 1, time.monotonic() + 0.05
            spin_once(webcams.node, timeout_sec=0.01)
            assert sent < 400, watch.text()
        watch.wait_for(lambda line: "wrote" in line, 5)
        assert proc.returncode == 0, watch.text()
    finally:
        for pub in pubs:
            webcams.node.destroy_publisher(pub)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    kept = [float(t) for t in re.findall(r"pair \d+/\d+ at t = ([\d.]+) s", watch.text())]
    assert len(kept) == count, watch.text()
    assert np.all(np.diff(kept) >= 0.5 - 1e-9) and not {round(t * 1e9) for t in kept} & blank_stamps
    assert len(list((tmp_path / "saved").glob("left_*.png"))) == len(list((tmp_path / "saved").glob("right_*.png"))) \
        == count
    _check_calibration_files(tmp_path / "out")
