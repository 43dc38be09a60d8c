"""Simulated camera rate at 640x480: SimWorld.render of the blob scene against bare getCameraImage.

Ours = vs_sim's SimWorld (ground plane, BlobTarget board and discs) rendered through a
PinholeCamera with the scene's default vertical field of view (45 deg) from StaticCamera's pose.
Baseline = pybullet.getCameraImage on an empty world in its own client, with the same projection
matrix, an equal view matrix (pybullet's computeViewMatrix from the same eye and target), the same
renderer and flags. With EGL, a third case renders SimWorld's scene with the plugin's shadow-map
pass back on for each call (what pybullet does unless vs_sim.egl_shadow_pass turns it off, shadow=0
or not): "pass/ours" is the speed-up of turning it off. All are timed in alternating blocks so that
load from neighbours on this shared machine falls on each, with the EGL renderer where its plugin
loads and with TinyRenderer.

    python bench/bench_sim_camera.py [--frames 100]
"""
from __future__ import annotations

import argparse
import os
import pkgutil
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import pybullet as pb

ROOT = Path(__file__).resolve().parent.parent
for package in ("vs_runtime", "vs_common", "vs_perception", "vs_control", "vs_drivers", "vs_sim", "vs_tools"):
    sys.path.insert(0, str(ROOT / "src" / package))

from vs_common.camera_model import PinholeCamera  # noqa: E402
from vs_sim.scenes import BlobTarget, BlobTargetParams, StaticCamera, StaticCameraParams  # noqa: E402
from vs_sim.egl_shadow_pass import shadow_map_flag  # noqa: E402
from vs_sim.world import SimWorld  # noqa: E402

WIDTH, HEIGHT, VFOV_DEG = 640, 480, 45.0
NEAR, FAR = 0.02, 20.0  # SimWorld.render's defaults
TARGET_FPS = 30.0
BLOCKS = 4


class BareCamera:
    """getCameraImage on an empty pybullet world, with nothing of ours in the call."""

    def __init__(self, renderer: str, camera: PinholeCamera, params: StaticCameraParams) -> None:
        self.client = pb.connect(pb.DIRECT)
        if renderer == "egl":
            loader = pkgutil.get_loader("eglRenderer")
            if pb.loadPlugin(loader.get_filename(), "_eglRendererPlugin", physicsClientId=self.client) < 0:
                raise RuntimeError("the EGL plugin loaded for SimWorld but not for the bare client")
        pb.configureDebugVisualizer(pb.COV_ENABLE_SHADOWS, 0, physicsClientId=self.client)
        self.view = pb.computeViewMatrix(params.position, params.look_at, (0, 0, 1), physicsClientId=self.client)
        self.projection = camera.opengl_projection(NEAR, FAR).T.ravel().tolist()
        self.renderer = pb.ER_BULLET_HARDWARE_OPENGL if renderer == "egl" else pb.ER_TINY_RENDERER

    def render(self):
        return pb.getCameraImage(WIDTH, HEIGHT, viewMatrix=self.view, projectionMatrix=self.projection,
                                 renderer=self.renderer, flags=pb.ER_NO_SEGMENTATION_MASK, shadow=0,
                                 physicsClientId=self.client)

    def close(self) -> None:
        pb.disconnect(self.client)


def timed_fps(functions: dict, frames: int) -> dict:
    """Frames per second of each no-argument function, timed in BLOCKS interleaved blocks."""
    for function in functions.values():
        function()  # warm-up: shader compilation, first buffer allocations
    elapsed = dict.fromkeys(functions, 0.0)
    for block in range(BLOCKS):
        count = frames // BLOCKS + (block < frames % BLOCKS)
        for name, function in functions.items():
            start = time.perf_counter()
            for _ in range(count):
                function()
            elapsed[name] += time.perf_counter() - start
    return {name: frames / seconds for name, seconds in elapsed.items()}


@contextmanager
def c_stdout_silenced():
    """pybullet's EGL plugin prints GL banners from C straight to fd 1: send them to /dev/null meanwhile."""
    sys.stdout.flush()
    saved = os.dup(1)
    with open(os.devnull, "wb") as null:
        os.dup2(null.fileno(), 1)
    try:
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def with_shadow_pass(render):
    """``render`` with the EGL plugin's shadow-map pass back on for the call (vs_sim.egl_shadow_pass)."""
    flag = shadow_map_flag(pkgutil.get_loader("eglRenderer").get_filename())

    def rendered():
        flag.value = 1
        try:
            return render()
        finally:
            flag.value = 0
    return rendered


def measure(renderer: str, frames: int, camera: PinholeCamera, rig_params: StaticCameraParams) -> dict:
    """fps of SimWorld.render of the blob scene and of bare getCameraImage, with one renderer."""
    world = SimWorld(0.01, renderer)
    BlobTarget(world, BlobTargetParams())
    pose = StaticCamera(rig_params).pose(0.0)
    bare = BareCamera(renderer, camera, rig_params)
    try:
        image = world.render(camera, pose, NEAR, FAR)
        if image.shape != (HEIGHT, WIDTH, 3) or image.std() == 0:
            raise RuntimeError(f"SimWorld.render gave a blank or misshapen image {image.shape}")
        functions = {"ours": lambda: world.render(camera, pose, NEAR, FAR), "bare": bare.render}
        if renderer == "egl" and world.shadow_pass_kept is None:
            functions["with_pass"] = with_shadow_pass(lambda: world.render(camera, pose, NEAR, FAR))
        return timed_fps(functions, frames)
    finally:
        bare.close()
        world.close()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100)
    args = parser.parse_args(argv)
    if args.frames < BLOCKS:
        parser.error(f"--frames must be at least {BLOCKS}, got {args.frames}")

    camera = PinholeCamera.from_vertical_fov(WIDTH, HEIGHT, VFOV_DEG)
    print(f"sim camera: {WIDTH}x{HEIGHT}, {args.frames} frames each, blob scene vs empty world", flush=True)
    print(f"  {'renderer':<10}{'SimWorld fps':>13}{'bare fps':>10}{'ours/bare':>11}{'with pass':>11}{'pass/ours':>11}"
          f"   target >= {TARGET_FPS:g} Hz")
    for renderer in ("egl", "tiny"):
        try:
            with c_stdout_silenced():
                fps = measure(renderer, args.frames, camera, StaticCameraParams())
        except RuntimeError as exc:
            if renderer != "egl" or "EGL" not in str(exc):
                raise
            print(f"  {renderer:<10}skipped: {exc}")
            continue
        verdict = "met" if fps["ours"] >= TARGET_FPS else "MISSED"
        passed = (f"{fps['with_pass']:>11.1f}{fps['ours'] / fps['with_pass']:>11.2f}" if "with_pass" in fps
                  else f"{'-':>11}{'-':>11}")
        print(f"  {renderer:<10}{fps['ours']:>13.1f}{fps['bare']:>10.1f}{fps['ours'] / fps['bare']:>11.2f}{passed}"
              f"   {verdict}", flush=True)


if __name__ == "__main__":
    # `vs bench` runs this file with runpy, leaving its own command line in sys.argv: defaults then
    main([] if "vs_tools.cli" in sys.modules else sys.argv[1:])
