"""The ``nxc100`` scene: the HP3JC arm before two webcams (seed 001).

It publishes ``left/`` and ``right/image_raw`` and ``camera_info`` with identical stamps,
``sim/joint_states`` every step, and ``ground_truth/ball`` and ``ground_truth/tool`` in ``base_link``
every frame. It takes point-to-point moves on ``sim/joint_command``: a JointState of joint targets
(position, rad) and joint speeds (velocity, rad/s, > 0), in any joint order. The base and both
cameras are fixed: they go on /tf_static.
"""
from __future__ import annotations

from vs_common.tf import GROUND_TRUTH_PREFIX
from vs_common.transforms import transform_stamped_msg
from vs_runtime.interfaces import Header, JointState, PointStamped
from vs_sim import nxc100_scene as nxc
from vs_sim.hp3jc_model import JOINT_NAMES
from vs_sim.node_scenes.base import SimScene, StereoCameras, joint_state_msg, point


class Nxc100NodeScene(SimScene):
    # camera.period: 0.1 s by default (the thesis's block matching made about 7 maps/s)
    PARAMETERS = {"camera.period": 0.1, **nxc.Nxc100Params.parameter_defaults()}
    lays_ground = False  # the cell lays its own (textured) floor

    def __init__(self, node, p: dict) -> None:
        super().__init__(node, p)
        params = nxc.Nxc100Params.from_parameters(p)
        self.cell = nxc.Nxc100Scene(self.world, self.camera, params, seed=p["seed"])
        self.commands = self.refused = 0
        node.create_subscription(JointState, "sim/joint_command", self._on_joint_command, 10)
        self.joints_pub = node.create_publisher(JointState, "sim/joint_states", 10)
        self.stereo = StereoCameras(node, self.camera)
        self.ball_pub = node.create_publisher(PointStamped, "ground_truth/ball", 10)
        self.tool_pub = node.create_publisher(PointStamped, "ground_truth/tool", 10)
        node.get_logger().info(
            f"nxc100: ball {params.ball_mode}, stereo baseline {params.stereo_baseline} m "
            f"at {list(params.stereo_center)}"
            f"{', chessboard on' if params.calibration_board else ''}")

    def camera_publishers(self) -> list:
        return self.stereo.image_publishers()

    def fixed_transforms(self, stamp) -> list:
        world, cell = self.p["world_frame"], self.cell
        return [transform_stamped_msg(cell.T_world_base, world, nxc.BASE_FRAME, stamp),
                transform_stamped_msg(cell.rig.T_world_left, world, nxc.LEFT_FRAME, stamp),
                transform_stamped_msg(cell.rig.T_world_right, world, nxc.RIGHT_FRAME, stamp)]

    def after_physics(self, dt: float) -> None:
        self.cell.update(self.world.time)

    def publish_state(self, stamp, frame_due: bool) -> None:
        q, qd = self.cell.joint_state()
        self.joints_pub.publish(joint_state_msg(JOINT_NAMES, q, qd, [], stamp, nxc.BASE_FRAME))

    def publish_frame(self, stamp, await_answers) -> None:
        cell = self.cell
        left, right = cell.render()
        await_answers(stamp)
        self.node.tf.send([transform_stamped_msg(cell.tool_pose_base(), nxc.BASE_FRAME,
                                                 GROUND_TRUTH_PREFIX + nxc.TOOL_FRAME, stamp)])
        truth = Header(stamp=stamp, frame_id=nxc.BASE_FRAME)
        if cell.ball_base is not None:
            self.ball_pub.publish(PointStamped(header=truth, point=point(cell.ball_base)))
        self.tool_pub.publish(PointStamped(header=truth, point=point(cell.tool_pose_base()[:3, 3])))
        self.stereo.publish(stamp, "left", nxc.LEFT_FRAME, left)
        self.stereo.publish(stamp, "right", nxc.RIGHT_FRAME, right)

    def diagnostics(self, now: float) -> dict:
        return {"joint_commands": self.commands, "joint_commands_refused": self.refused,
                "moving": self.cell.motion.moving(self.world.time)}

    def close(self) -> None:
        self.cell.close()

    def _on_joint_command(self, msg: JointState) -> None:
        names = list(msg.name)
        try:
            if sorted(names) != sorted(JOINT_NAMES):
                raise ValueError(f"names must be {list(JOINT_NAMES)} (any order), got {names}")
            if len(msg.position) != len(names) or len(msg.velocity) != len(names):
                raise ValueError(f"needs a position and a velocity per joint, got {len(msg.position)} positions "
                                 f"and {len(msg.velocity)} velocities for {len(names)} names")
            order = [names.index(n) for n in JOINT_NAMES]
            duration = self.cell.command([msg.position[i] for i in order], [msg.velocity[i] for i in order])
        except ValueError as exc:
            self.refused += 1
            self.node.get_logger().error(f"sim/joint_command refused: {exc}", throttle_duration_sec=1.0)
            return
        self.commands += 1
        self.node.get_logger().debug(f"joint move of {duration:.3f} s")
