"""``vs calibrate stereo``: calibrate the NXC-100 webcam pair from chessboard views (seed 001, section 2.1).

    vs calibrate stereo (--images DIR | --topics [--ns /nxc100] [--pairs N] [--min-interval S]
                        [--save DIR] [--timeout S]) [--board 9x6] [--square 0.03] [--alpha A] --output DIR

Sources of the pairs, one of:

``--images DIR``
    saved pairs ``DIR/left_<id>.png`` with ``DIR/right_<id>.png`` (any ``<id>``; every left needs its right
    and every right its left).
``--topics``
    live images on ``<ns>/left/image_raw`` and ``<ns>/right/image_raw`` (``--ns``, default ``/nxc100``;
    rgb8, bgr8 or mono8), paired by identical stamps. A pair is kept when the board is found in both
    images and its stamp is at least ``--min-interval`` seconds (default 2.0, image time: the simulator's
    ``calibration.period``, so one pair per board pose) after the last kept one, until ``--pairs`` pairs
    (default 20, the thesis's count) are kept; ``--save DIR`` also writes them as ``left_NNN.png`` /
    ``right_NNN.png``, for ``--images`` later. ``--timeout`` (default 300 s, wall clock) stops waiting
    and calibrates from the pairs kept so far. ROS_DOMAIN_ID and
    ROS_AUTOMATIC_DISCOVERY_RANGE apply as for any node.

Board and output:

``--board CxR``
    inner corners, columns x rows (default 9x6); ``--square`` the side of a square in metres (default
    0.03): the simulator's ``calibration.pattern`` and ``calibration.square`` defaults
    (vs_sim/nxc100_scene.py). A printed board needs its own.
``--output DIR``
    receives ``left.yaml``, ``right.yaml`` (ROS camera_info YAML: K, plumb-bob D, and the rectification
    and projection matrices of ``stereoRectify`` with ``--alpha``, default 0) and ``extrinsics.yaml``
    (R, T in metres, ``X_right = R X_left + T``): the files the stereo_detector's ``calibration.left``,
    ``calibration.right`` and ``calibration.extrinsics`` parameters name.

Prints the RMS reprojection errors (left, right, stereo; pixels), the pairs used and rejected, and the
rectified focal length (pixels) and baseline (metres) the detector will use. Exit status 0 on success,
1 when the calibration cannot be made (too few usable pairs, no images, timeout), 2 on bad arguments.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from vs_perception.stereo import Rectifier, calibrate_stereo

__all__ = ["main", "load_image_pairs", "collect_live_pairs"]

_LEFT, _RIGHT = "left_", "right_"


def _board_size(text: str) -> tuple[int, int]:
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.isdigit() and int(p) >= 2 for p in parts):
        raise argparse.ArgumentTypeError(f"board must be COLUMNSxROWS inner corners, each >= 2, e.g. 9x6; got {text!r}")
    return int(parts[0]), int(parts[1])


def _positive(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vs calibrate stereo", description="Calibrate the NXC-100 stereo webcams from chessboard views (seed 001, "
        "section 2.1).", epilog=__doc__.split("\n\n", 1)[1], formatter_class=argparse.RawDescriptionHelpFormatter)
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--images", type=Path, metavar="DIR", help="saved pairs left_*.png / right_*.png")
    source.add_argument("--topics", action="store_true", help="live images on <ns>/left|right/image_raw")
    parser.add_argument("--ns", default="/nxc100", help="namespace of the camera topics (default /nxc100)")
    parser.add_argument("--pairs", type=int, default=20, help="pairs to collect live (default 20)")
    parser.add_argument("--min-interval", type=float, default=2.0, metavar="S",
                        help="least image time between two kept live pairs, seconds (default 2.0)")
    parser.add_argument("--save", type=Path, metavar="DIR", help="also save the live pairs here")
    parser.add_argument("--timeout", type=_positive, default=300.0, metavar="S",
                        help="give up collecting live pairs after this many seconds (default 300)")
    parser.add_argument("--board", type=_board_size, default=(9, 6), metavar="CxR",
                        help="inner corners, columns x rows (default 9x6)")
    parser.add_argument("--square", type=_positive, default=0.03, metavar="M",
                        help="square side, metres (default 0.03)")
    parser.add_argument("--alpha", type=float, default=0.0,
                        help="stereoRectify free scaling for the YAML's R and P, 0..1 (default 0)")
    parser.add_argument("--output", type=Path, required=True, metavar="DIR", help="where the three YAML files go")
    return parser


def load_image_pairs(directory: Path) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """``(id, left, right)`` of every ``left_<id>.png`` / ``right_<id>.png`` pair in ``directory``, by id.

    ValueError when the directory has no pair, a file has no partner or cannot be read.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise ValueError(f"{directory} is not a directory")
    ids = {side: {p.name[len(side):-len(".png")] for p in directory.glob(f"{side}*.png")} for side in (_LEFT, _RIGHT)}
    for side, other in ((_LEFT, _RIGHT), (_RIGHT, _LEFT)):
        orphans = sorted(ids[side] - ids[other])
        if orphans:
            raise ValueError(f"{directory / f'{side}{orphans[0]}.png'} has no {other}{orphans[0]}.png")
    if not ids[_LEFT]:
        raise ValueError(f"{directory} holds no {_LEFT}*.png / {_RIGHT}*.png pairs")
    pairs = []
    for pair_id in sorted(ids[_LEFT]):
        images = []
        for side in (_LEFT, _RIGHT):
            path = directory / f"{side}{pair_id}.png"
            image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if image is None:
                raise ValueError(f"{path} is not a readable image")
            images.append(image)
        pairs.append((pair_id, *images))
    return pairs


def _board_visible(image: np.ndarray, board: tuple[int, int]) -> bool:
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    found, _ = cv2.findChessboardCorners(grey, board, flags=cv2.CALIB_CB_ADAPTIVE_THRESH
                                         | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK)
    return bool(found)


def _to_opencv(msg) -> np.ndarray:
    """BGR (or grey) pixels of an Image message, as cv2.imwrite and calibrate_stereo take them."""
    from vs_common.image import ImageFormatError, image_to_numpy

    pixels = image_to_numpy(msg)
    if msg.encoding == "rgb8":
        return cv2.cvtColor(pixels, cv2.COLOR_RGB2BGR)
    if msg.encoding in ("bgr8", "mono8"):
        return pixels
    raise ImageFormatError(f"encoding {msg.encoding!r}: calibration needs rgb8, bgr8 or mono8")


def collect_live_pairs(ns: str, board: tuple[int, int], count: int, min_interval_s: float, timeout_s: float,
                       save: Path | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
    """Up to ``count`` (left, right) BGR/grey pairs from ``<ns>/left|right/image_raw`` with the board in both.

    Returns the pairs kept when ``count`` is reached or ``timeout_s`` (wall clock) has passed.
    """
    from vs_runtime.interfaces import Image
    from vs_runtime.ros import Node, QoSProfile, ReliabilityPolicy, Time, init, spin_once, try_shutdown
    from vs_perception.stereo_detector_node import StampPairer

    if count < 1:
        raise ValueError(f"--pairs must be >= 1, got {count}")
    if save is not None:
        save.mkdir(parents=True, exist_ok=True)
    ns = "/" + ns.strip("/") if ns.strip("/") else ""
    kept: list[tuple[np.ndarray, np.ndarray]] = []
    last_kept_ns: int | None = None
    pairer = StampPairer(timeout_s=1.0, capacity=4)

    def on_image(side: int, msg) -> None:
        nonlocal last_kept_ns
        stamp = Time.from_msg(msg.header.stamp).nanoseconds
        pair = pairer.add(side, stamp, msg, time.monotonic())
        if pair is None or len(kept) >= count:
            return
        if last_kept_ns is not None and stamp - last_kept_ns < min_interval_s * 1e9:
            return
        left, right = (_to_opencv(m) for m in pair)
        if not (_board_visible(left, board) and _board_visible(right, board)):
            return
        kept.append((left, right))
        last_kept_ns = stamp
        if save is not None:
            for side_name, image in ((_LEFT, left), (_RIGHT, right)):
                cv2.imwrite(str(save / f"{side_name}{len(kept) - 1:03d}.png"), image)
        print(f"pair {len(kept)}/{count} at t = {stamp / 1e9:.3f} s", flush=True)

    init(args=[])
    node = Node("stereo_calibrator")
    try:
        qos = QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT)
        for side, name in ((0, "left"), (1, "right")):
            node.create_subscription(Image, f"{ns}/{name}/image_raw", lambda msg, s=side: on_image(s, msg), qos)
        print(f"waiting for {count} pairs with a {board[0]}x{board[1]} board on {ns}/left/image_raw and "
              f"{ns}/right/image_raw", flush=True)
        deadline = time.monotonic() + timeout_s
        while len(kept) < count and time.monotonic() < deadline:
            spin_once(node, timeout_sec=0.1)
    finally:
        node.destroy_node()
        try_shutdown()
    return kept


def main(argv: list[str]) -> int:
    """``vs calibrate stereo`` (arguments in the module docstring); returns the exit status."""
    args = _parser().parse_args(argv)
    try:
        if args.images is not None:
            named = load_image_pairs(args.images)
            ids, pairs = [pair_id for pair_id, _, _ in named], [(left, right) for _, left, right in named]
        else:
            pairs = collect_live_pairs(args.ns, args.board, args.pairs, args.min_interval, args.timeout, args.save)
            ids = [f"{i:03d}" for i in range(len(pairs))]
            if len(pairs) < args.pairs:
                print(f"only {len(pairs)} of {args.pairs} pairs within {args.timeout} s", file=sys.stderr)
            if not pairs:
                raise ValueError(f"no pair with the board in both images arrived on {args.ns}/left|right/image_raw")
        calibration, report = calibrate_stereo(pairs, args.board, args.square)
        rectifier = Rectifier(calibration, args.alpha)
    except ValueError as exc:
        print(f"vs calibrate stereo: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("vs calibrate stereo: interrupted", file=sys.stderr)
        return 130

    rejected = ", ".join(ids[i] for i in report.pairs_rejected) or "none"
    print(f"calibrated from {len(report.pairs_used)} of {len(pairs)} pairs (board not found in both: {rejected})")
    print(f"RMS reprojection error: left {report.rms_left_px:.3f} px, right {report.rms_right_px:.3f} px, "
          f"stereo {report.rms_stereo_px:.3f} px")
    print(f"rectified f {rectifier.f:.2f} px, baseline {rectifier.baseline_m:.5f} m")
    if report.rms_stereo_px > 1.0:
        print("warning: stereo RMS above 1 px: check --board and --square against the board, and the pairs",
              file=sys.stderr)
    args.output.mkdir(parents=True, exist_ok=True)
    paths = [args.output / name for name in ("left.yaml", "right.yaml", "extrinsics.yaml")]
    calibration.to_yaml(*paths, alpha=args.alpha)
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0
