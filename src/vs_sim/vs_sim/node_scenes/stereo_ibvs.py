"""The ``stereo_ibvs`` scene: an arm with the parallel stereo rig on its flange before the 5-point target
(seed 003).

It publishes ``left/`` and ``right/image_raw`` and ``camera_info``, ``sim/joint_states`` every step,
and every frame the true projections on ``ground_truth/left_features`` and
``ground_truth/right_features`` and the rig's and cameras' true poses on /tf (under ``ground_truth/``).
It takes joint velocities on ``sim/joint_velocity``, a JointState of rates (rad/s).
"""
from __future__ import annotations

import numpy as np

from vs_common.tf import GROUND_TRUTH_PREFIX
from vs_common.transforms import transform_stamped_msg
from vs_control.robot_description import RIG_FRAME, rig_camera_frame
from vs_runtime.interfaces import Header, JointState, PolygonStamped
from vs_sim.node_scenes.base import SimScene, StereoCameras, joint_state_msg, polygon_msg
from vs_sim.stereo_arm_scene import StereoArmParams, StereoArmScene

BASE_FRAME = "base_link"


class StereoIbvsScene(SimScene):
    # camera.period: the seed's video rate (30 Hz; with time_step 1/300 s a whole number of steps)
    PARAMETERS = {"camera.period": 1.0 / 30.0, **StereoArmParams.parameter_defaults()}

    def __init__(self, node, p: dict) -> None:
        super().__init__(node, p)
        self.arm = StereoArmScene(self.world, StereoArmParams.from_parameters(p))
        self.camera = self.arm.rig.camera
        self.commands = self.refused = 0
        node.create_subscription(JointState, "sim/joint_velocity", self._on_joint_velocity, 10)
        self.joints_pub = node.create_publisher(JointState, "sim/joint_states", 10)
        self.truth_pubs = {side: node.create_publisher(PolygonStamped, f"ground_truth/{side}_features", 10)
                           for side in ("left", "right")}
        self.stereo = StereoCameras(node, self.camera)
        q0 = np.degrees(self.arm.q_start).round(1).tolist()
        node.get_logger().info(f"stereo_ibvs: arm at {q0} deg, target {self.arm.points_world.mean(axis=0).round(3)}")

    def camera_publishers(self) -> list:
        return self.stereo.image_publishers()

    def fixed_transforms(self, stamp) -> list:
        return [transform_stamped_msg(self.arm.T_world_base, self.p["world_frame"], BASE_FRAME, stamp)]

    def after_physics(self, dt: float) -> None:
        self.arm.step(dt, self.world.time)

    def publish_state(self, stamp, frame_due: bool) -> None:
        q, qd = self.arm.joint_state()
        self.joints_pub.publish(joint_state_msg(self.arm.joint_names, q, qd, [], stamp, BASE_FRAME))

    def publish_frame(self, stamp, await_answers) -> None:
        arm, world = self.arm, self.p["world_frame"]
        images = arm.render()
        truth = arm.true_measurements()
        await_answers(stamp)
        self.node.tf.send([transform_stamped_msg(arm.rig_pose_world(), world, GROUND_TRUTH_PREFIX + RIG_FRAME, stamp),
                           *(transform_stamped_msg(T, world, GROUND_TRUTH_PREFIX + rig_camera_frame(side), stamp)
                             for side, T in arm.camera_poses().items())])
        for side, columns in (("left", slice(0, 2)), ("right", slice(2, 4))):
            frame = rig_camera_frame(side)
            self.truth_pubs[side].publish(polygon_msg([] if truth is None else truth[:, columns],
                                                      Header(stamp=stamp, frame_id=frame)))
            self.stereo.publish(stamp, side, frame, images[side])

    def diagnostics(self, now: float) -> dict:
        return {"joint_commands": self.commands, "joint_commands_refused": self.refused,
                "joint_limit_hits": self.arm.limit_hits}

    def _on_joint_velocity(self, msg: JointState) -> None:
        try:
            self.arm.command(list(msg.name), list(msg.velocity), self.world.time)
        except ValueError as exc:
            self.refused += 1
            self.node.get_logger().error(f"sim/joint_velocity refused: {exc}", throttle_duration_sec=1.0)
            return
        self.commands += 1
