"""The ``marco`` scene: the Pioneer 2 with its pan/tilt camera before the 4-disc target (seed 004).

It takes device-level commands on ``sim/cmd_vel`` and ``sim/pan_tilt/cmd`` from the driver's sim
backend, as the robot's firmware would: speeds not finite or beyond the rated ones are refused (the
driver clamps into them; a NaN taken would end the simulation, 1e308 clamped would drive at full speed)
and the device keeps its last command, which its own watchdog stops. It reports ``sim/odom`` and
``sim/joint_states`` every step, as the encoders would. The odometry is the true pose in world
coordinates (no wheel slip is modelled), so ``world`` -> ``odom`` is the identity on /tf_static; the
true camera and base poses go on /tf under ``ground_truth/``.
"""
from __future__ import annotations

import math

import numpy as np

from vs_common.tf import GROUND_TRUTH_PREFIX
from vs_common.transforms import quaternion, transform_stamped_msg
from vs_control.marco_kinematics import MarcoKinematics, MarcoParams
from vs_runtime.interfaces import JointState, Odometry, TwistStamped
from vs_sim.node_scenes.base import MonoCamera, SimScene, joint_state_msg
from vs_sim.node_scenes.blobs import TARGET, blob_target
from vs_sim.pioneer import PioneerSim, PioneerSimParams

ODOM_FRAME = "odom"  # of sim/odom: the world itself


class MarcoScene(SimScene):
    PARAMETERS = {**TARGET, "robot.x": 0.0, "robot.y": 0.0, "robot.theta": 0.0, "robot.pan": 0.0, "robot.tilt": 0.0,
                  "robot.linear_accel": 0.3, "robot.angular_accel": 1.75, "robot.device_watchdog": 2.0,
                  "robot.base_frame": "base_link", **MarcoParams.parameter_defaults()}

    def __init__(self, node, p: dict) -> None:
        super().__init__(node, p)
        self.target = blob_target(self.world, p)
        kin = MarcoKinematics(MarcoParams.from_parameters(p))
        self.robot = PioneerSim(self.world, kin, PioneerSimParams(
            p["robot.x"], p["robot.y"], p["robot.theta"], p["robot.pan"], p["robot.tilt"],
            p["robot.linear_accel"], p["robot.angular_accel"], p["robot.device_watchdog"]))
        node.create_subscription(TwistStamped, "sim/cmd_vel", self._on_base_cmd, 10)
        node.create_subscription(JointState, "sim/pan_tilt/cmd", self._on_head_cmd, 10)
        self.odom_pub = node.create_publisher(Odometry, "sim/odom", 10)
        self.joints_pub = node.create_publisher(JointState, "sim/joint_states", 10)
        self.mono = MonoCamera(node, self.camera, p["camera.frame_id"])

    def camera_publishers(self) -> list:
        return [self.mono.image_pub]

    def fixed_transforms(self, stamp) -> list:
        return [transform_stamped_msg(np.eye(4), self.p["world_frame"], ODOM_FRAME, stamp)]

    def before_physics(self, dt: float) -> None:
        self.robot.step(dt, self.world.time)

    def publish_state(self, stamp, frame_due: bool) -> None:
        r = self.robot
        x, y, _, pan, tilt = r.state
        odom = Odometry(child_frame_id=self.p["robot.base_frame"])
        odom.header.stamp, odom.header.frame_id = stamp, ODOM_FRAME
        odom.pose.pose.position.x, odom.pose.pose.position.y = float(x), float(y)
        o = odom.pose.pose.orientation
        o.x, o.y, o.z, o.w = (float(v) for v in quaternion(r.base_pose()))
        odom.twist.twist.linear.x, odom.twist.twist.angular.z = r.v, r.w
        self.odom_pub.publish(odom)
        self.joints_pub.publish(joint_state_msg(["pan", "tilt"], [pan, tilt], [r.pan_rate, r.tilt_rate], [], stamp,
                                                self.p["robot.base_frame"]))

    def publish_frame(self, stamp, await_answers) -> None:
        T_world_cam = self.robot.camera_pose()
        rgb = self.world.render(self.camera, T_world_cam)
        truth = self.mono.truth(T_world_cam, self.target.points_world)
        await_answers(stamp)
        world, camera = self.p["world_frame"], self.p["camera.frame_id"]
        self.node.tf.send([transform_stamped_msg(T_world_cam, world, GROUND_TRUTH_PREFIX + camera, stamp),
                           transform_stamped_msg(self.robot.base_pose(), world,
                                                 GROUND_TRUTH_PREFIX + self.p["robot.base_frame"], stamp)])
        self.mono.publish(stamp, rgb, truth)

    def _on_base_cmd(self, msg: TwistStamped) -> None:
        v, w = float(msg.twist.linear.x), float(msg.twist.angular.z)
        if not self._refuses("sim/cmd_vel", [v, w], self.robot.kin.params.velocity_limits[:2]):
            self.robot.command_base(v, w, self.world.time)

    def _on_head_cmd(self, msg: JointState) -> None:
        names = list(msg.name)
        if sorted(names) != ["pan", "tilt"] or len(msg.velocity) != 2:
            self.node.get_logger().error(f"sim/pan_tilt/cmd needs one velocity for each of pan and tilt, got "
                                         f"{names} with {len(msg.velocity)} velocities", throttle_duration_sec=2.0)
            return
        rates = dict(zip(names, (float(v) for v in msg.velocity)))
        values = [rates["pan"], rates["tilt"]]
        if not self._refuses("sim/pan_tilt/cmd", values, self.robot.kin.params.velocity_limits[2:]):
            self.robot.command_head(*values, self.world.time)

    def _refuses(self, topic: str, values: list[float], rated: np.ndarray) -> bool:
        if all(math.isfinite(v) and abs(v) <= r * (1 + 1e-6) for v, r in zip(values, rated)):
            return False
        self.node.get_logger().error(f"{topic} refused: {values} is not within the rated {list(rated)}",
                                     throttle_duration_sec=1.0)
        return True
