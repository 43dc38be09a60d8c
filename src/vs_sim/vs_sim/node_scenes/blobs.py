"""The ``blobs`` scene: a camera looking at the MARCO 4-disc target, optionally rolling about its optical
axis. The camera is no robot's: its pose goes on /tf as ``world`` -> ``camera.frame_id`` itself."""
from __future__ import annotations

from vs_common.transforms import transform_stamped_msg
from vs_sim.node_scenes.base import MonoCamera, SimScene
from vs_sim.scenes import BlobTarget, BlobTargetParams, StaticCamera, StaticCameraParams

# the MARCO 4-disc target, in the two scenes that look at it
TARGET = {"camera.period": 0.04, "target.center": [1.0, 0.0, 0.5], "target.board_size": 0.4, "target.spacing": 0.2,
          "target.disc_radius": 0.025}


def blob_target(world, p: dict) -> BlobTarget:
    return BlobTarget(world, BlobTargetParams(tuple(p["target.center"]), p["target.board_size"],
                                              p["target.spacing"], p["target.disc_radius"]))


class BlobsScene(SimScene):
    PARAMETERS = {**TARGET, "camera.position": [0.0, 0.05, 0.55], "camera.look_at": [1.0, 0.0, 0.5],
                  "camera.roll_amplitude_deg": 0.0, "camera.roll_period": 8.0}

    def __init__(self, node, p: dict) -> None:
        super().__init__(node, p)
        self.target = blob_target(self.world, p)
        self.rig = StaticCamera(StaticCameraParams(tuple(p["camera.position"]), tuple(p["camera.look_at"]),
                                                   p["camera.roll_amplitude_deg"], p["camera.roll_period"]))
        self.mono = MonoCamera(node, self.camera, p["camera.frame_id"])

    def camera_publishers(self) -> list:
        return [self.mono.image_pub]

    def publish_frame(self, stamp, await_answers) -> None:
        T_world_cam = self.rig.pose(self.world.time)
        rgb = self.world.render(self.camera, T_world_cam)
        truth = self.mono.truth(T_world_cam, self.target.points_world)
        await_answers(stamp)
        self.node.tf.send([transform_stamped_msg(T_world_cam, self.p["world_frame"], self.p["camera.frame_id"],
                                                 stamp)])
        self.mono.publish(stamp, rgb, truth)
