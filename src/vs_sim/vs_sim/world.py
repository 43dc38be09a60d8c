"""A headless pybullet world with a fixed physics step and a camera that renders a given K exactly."""
from __future__ import annotations

import pkgutil

import numpy as np
import pybullet as pb
import pybullet_data

from vs_common.camera_model import PinholeCamera
from vs_common.transforms import invert
from vs_sim.egl_shadow_pass import disable_shadow_pass

# OpenGL looks down -z with y up; the optical frame looks down +z with y down.
_OPTICAL_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


class SimWorld:
    """One pybullet client in DIRECT mode; EGL rendering where the machine has it."""

    def __init__(self, time_step: float, renderer: str = "auto", ground: bool = True) -> None:
        if not time_step > 0:
            raise ValueError(f"time_step must be positive, got {time_step}")
        if renderer not in ("auto", "egl", "tiny"):
            raise ValueError(f"renderer must be auto, egl or tiny, got {renderer!r}")
        self.client = pb.connect(pb.DIRECT)
        self.time_step = time_step
        self.renderer = "tiny"
        # why the EGL renderer still makes its shadow-map pass (vs_sim.egl_shadow_pass), None if it does not
        self.shadow_pass_kept: str | None = None
        if renderer in ("auto", "egl"):
            self.renderer = "egl" if self._load_egl() else "tiny"
            if renderer == "egl" and self.renderer != "egl":
                raise RuntimeError("EGL rendering was asked for but the EGL plugin did not load")
        pb.setTimeStep(time_step, physicsClientId=self.client)
        pb.setGravity(0, 0, -9.81, physicsClientId=self.client)
        pb.configureDebugVisualizer(pb.COV_ENABLE_SHADOWS, 0, physicsClientId=self.client)
        pb.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.client)
        if ground:
            self.ground = pb.loadURDF("plane.urdf", physicsClientId=self.client)
        self.time = 0.0

    def _load_egl(self) -> bool:
        loader = pkgutil.get_loader("eglRenderer")
        if loader is None:
            return False
        try:
            plugin = pb.loadPlugin(loader.get_filename(), "_eglRendererPlugin", physicsClientId=self.client)
        except pb.error:
            return False
        if plugin < 0:
            return False
        self.shadow_pass_kept = disable_shadow_pass(loader.get_filename())
        return True

    def step(self) -> None:
        pb.stepSimulation(physicsClientId=self.client)
        self.time += self.time_step

    def render(self, camera: PinholeCamera, T_world_cam: np.ndarray, near: float = 0.02,
               far: float = 20.0) -> np.ndarray:
        """HxWx3 uint8 RGB image seen by ``camera`` whose optical frame is at ``T_world_cam``."""
        view = invert(T_world_cam @ _OPTICAL_TO_GL)
        proj = camera.opengl_projection(near, far)
        width, height, rgba, _, _ = pb.getCameraImage(
            camera.width, camera.height,
            viewMatrix=view.T.ravel().tolist(), projectionMatrix=proj.T.ravel().tolist(),
            renderer=pb.ER_BULLET_HARDWARE_OPENGL if self.renderer == "egl" else pb.ER_TINY_RENDERER,
            flags=pb.ER_NO_SEGMENTATION_MASK, shadow=0, physicsClientId=self.client)
        return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3]

    def add_visual(self, shape: int, position, orientation=(0, 0, 0, 1), rgba=(1, 1, 1, 1), mass: float = 0.0,
                   collision: bool = False, **shape_args) -> int:
        """A body made of one primitive, matt (no specular highlight, which would fool a threshold)."""
        visual = pb.createVisualShape(shape, rgbaColor=list(rgba), specularColor=[0, 0, 0],
                                      physicsClientId=self.client, **shape_args)
        coll = -1
        if collision:
            args = {k: v for k, v in shape_args.items() if k in ("halfExtents", "radius", "height")}
            if shape == pb.GEOM_CYLINDER and "length" in shape_args:
                args["height"] = shape_args["length"]
            coll = pb.createCollisionShape(shape, physicsClientId=self.client, **args)
        return pb.createMultiBody(mass, coll, visual, basePosition=list(position),
                                  baseOrientation=list(orientation), physicsClientId=self.client)

    def set_pose(self, body: int, position, orientation=(0, 0, 0, 1)) -> None:
        pb.resetBasePositionAndOrientation(body, list(position), list(orientation), physicsClientId=self.client)

    def close(self) -> None:
        if pb.isConnected(self.client):
            pb.disconnect(self.client)
