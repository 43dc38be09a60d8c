"""The ``icaro`` scene: the I.Ca.Ro. platform (seed 002) at a 1 ms physics step under carriage forces and
brakes, its eye-in-hand camera at ``camera.rate``.

It publishes ``camera/image_raw`` and ``camera_info`` (mono8, as an industrial camera on the seed's NI
CVS is: a third of rgb8's bytes to build, send and read, a frame's largest cost after rendering), the
true projections on ``ground_truth/features``, the camera's and the platform's true poses on /tf and
``sim/joint_states`` (every frame; every step with ``torque_loop.host`` driver, whose icaro_driver needs
them). The forces come from the torque loop (vs_sim.icaro_cell): with ``torque_loop.host`` sim it runs
here every step on ``features`` (IBVS) or ``target/point`` (PBVS) and hears ``e_stop``, and a PBVS frame
is answered once p4p_pose has answered it (or cvs has lost the pattern, to which p4p_pose says nothing);
with driver it takes ``sim/joint_effort`` and the latched ``sim/brakes`` and ``sim/gripper`` of
icaro_driver. With the loop here, the task (vs_control.icaro_task_node) chooses its mode on the latched
``move/goal`` (PointStamped in ``base_link``, the fixed frame with F_e's axes: a move to that platform
position; a NaN point: visual servoing) and closes the gripper on ``sim/gripper``, which is refused under
the e-stop as icaro_driver refuses it. The part the gripper carries is a body of the scene; its true top
centre goes out every frame on ``ground_truth/part`` (PointStamped, in ``base_link`` too). Its
/diagnostics say why the loop holds, how many force commands it applied per simulated and per wall
second, and the platform's distance from the grasp. With the loop here, /clock goes out once a frame (no
node then needs a finer clock: 1000 clock messages per simulated second cost each of them), and in
lockstep the physics runs on after a frame for as long as the loop would not yet use its answer
(camera.latency), beside the graph's work on it.
"""
from __future__ import annotations

import math
import time

import numpy as np

from vs_common.e_stop import subscribe_e_stop
from vs_common.stamps import stamp_ns
from vs_common.tf import GROUND_TRUTH_PREFIX
from vs_common.transforms import transform_stamped_msg
from vs_control.icaro import JOINT_NAMES
from vs_control.icaro_torque_loop import MOVE_FRAME, TorqueLoop, move_goal
from vs_runtime.interfaces import Bool, Header, JointState, PointStamped, PolygonStamped
from vs_runtime.ros import qos_profile_latched
from vs_sim.icaro_cell import HOSTS, IcaroCell
from vs_sim.icaro_loop import IcaroScenario, scenario_parameters
from vs_sim.node_scenes.base import MonoCamera, SimScene, joint_state_msg, point

FEATURES_ANSWER = "features:geometry_msgs/msg/PolygonStamped"
POINT_ANSWER = "target/point:geometry_msgs/msg/PointStamped"


class IcaroNodeScene(SimScene):
    # config/icaro.yaml and config/icaro_sim.yaml are the scene's defaults (the loop outside the graph reads
    # them too), the frames at camera.rate (1/30 s is no whole number of 1 ms steps: each frame on the step
    # nearest its time)
    PARAMETERS = {**{k: v for k, v in scenario_parameters().items() if k not in ("use_sim_time", "scene")},
                  "time_step": 0.001, "robot.base_position": [0.0, 0.0, 1.3], "torque_loop.host": "sim",
                  "camera.encoding": "mono8"}

    def __init__(self, node, p: dict) -> None:
        super().__init__(node, p)
        host = p["torque_loop.host"]
        if host not in HOSTS:
            raise ValueError(f"torque_loop.host must be one of {HOSTS}, got {host!r}")
        scenario = IcaroScenario.from_params(p)
        self.camera = scenario.camera
        # the vision unit's processing and serial link take camera.latency: in lockstep, simulated time
        # stands still while the graph works, so the loop here adds it
        loop = TorqueLoop.from_params({**p, "vision.delay": p["camera.latency"]}) if host == "sim" else None
        self.cell = IcaroCell(self.world, scenario, p["robot.base_position"], loop)
        self.clock_every_step = loop is None
        self.commands = self.refused = 0
        self.e_stop_on = False
        self.joints_pub = node.create_publisher(JointState, "sim/joint_states", 10)
        self.part_pub = node.create_publisher(PointStamped, "ground_truth/part", 10)
        node.create_subscription(Bool, "sim/gripper", self._on_gripper, qos_profile_latched)
        self.torque_window = (time.monotonic(), 0.0, 0)  # wall, sim time, commands at the report period's start
        if loop is None:
            node.create_subscription(JointState, "sim/joint_effort", self._on_joint_effort, 10)
            node.create_subscription(Bool, "sim/brakes", lambda m: self.cell.command(brakes=bool(m.data)),
                                     qos_profile_latched)
        else:
            node.create_subscription(PointStamped, "move/goal", self._on_move_goal, qos_profile_latched)
            self.answer_subscriptions[FEATURES_ANSWER] = node.create_subscription(
                PolygonStamped, "features", self._on_features, 10)
            if loop.law == "pbvs":
                self.answer_subscriptions[POINT_ANSWER] = node.create_subscription(
                    PointStamped, "target/point", self._on_point, 10)
                self.answers_added.append(POINT_ANSWER)
            self.answer_lead = math.ceil(loop.delay / p["time_step"] - 1e-9)
            self.e_stop_watch = subscribe_e_stop(node, self._on_e_stop)
        self.mono = MonoCamera(node, self.camera, p["camera.frame_id"], p["camera.encoding"])
        node.get_logger().info(f"icaro: torque loop in the {host}"
                               + (f", {loop.law}, vision delay {loop.delay} s" if loop else "")
                               + f", platform at q = {scenario.q0.tolist()}")

    def camera_publishers(self) -> list:
        return [self.mono.image_pub]

    def before_physics(self, dt: float) -> None:
        self.cell.step(self.node.step_count * dt)

    def publish_state(self, stamp, frame_due: bool) -> None:
        if frame_due or self.cell.loop is None:
            body = self.cell.body
            q, qd = body.joint_state()
            self.joints_pub.publish(joint_state_msg(JOINT_NAMES, q, qd, body.applied, stamp, "base_link"))

    def publish_frame(self, stamp, await_answers) -> None:
        cell = self.cell
        if cell.loop is not None:
            self._hold_for_e_stop()
        T_world_cam = cell.camera_pose_world()
        rgb = cell.render()
        truth = self.mono.truth(T_world_cam, cell.target.points_world)
        await_answers(stamp)
        world = self.p["world_frame"]
        self.part_pub.publish(PointStamped(header=Header(stamp=stamp, frame_id=MOVE_FRAME),
                                           point=point(cell.part_position())))
        self.node.tf.send([transform_stamped_msg(T_world_cam, world, GROUND_TRUTH_PREFIX + self.p["camera.frame_id"],
                                                 stamp),
                           transform_stamped_msg(cell.body.platform_pose_world(), world,
                                                 GROUND_TRUTH_PREFIX + "platform", stamp)])
        self.mono.publish(stamp, rgb, truth)

    def diagnostics(self, now: float) -> dict:
        cell, t = self.cell, self.node.step_count * self.p["time_step"]
        wall0, sim0, applied0 = self.torque_window
        self.torque_window = (now, t, cell.commands)
        sim, wall = t - sim0, now - wall0
        last, loop = cell.last, cell.loop
        return {"torque_loop_host": "sim" if loop is not None else "driver",
                "law": loop.law if loop is not None else "",
                # force commands applied per simulated and per wall second, over the last report period
                "torque_loop_rate_sim": f"{(cell.commands - applied0) / sim:.1f}" if sim > 0 else "0.0",
                "torque_loop_rate_wall": f"{(cell.commands - applied0) / wall:.1f}",
                "torque_commands": cell.commands, "brakes": cell.body.braked,
                "hold": (last.reason or ("servoing" if loop.mode == "servo" else "moving")) if loop is not None else "",
                "saturated": last.saturated, "efforts": " ".join(f"{v:.2f}" for v in cell.body.applied),
                "grasp_error_mm": " ".join(f"{1000 * v:.3f}" for v in cell.grasp_error()),
                "inputs": self.commands, "inputs_refused": self.refused, "gripper_closed": cell.gripper_closed,
                "part_held": cell.target.held_by is not None,
                "part_position_mm": " ".join(f"{1000 * v:.2f}" for v in cell.part_position())}

    def _on_e_stop(self, msg: Bool) -> None:
        self.e_stop_on = bool(msg.data)
        self._hold_for_e_stop()

    def _hold_for_e_stop(self) -> None:
        """The loop here holds under the e-stop, and until its state is known, as a driver does."""
        known = self.e_stop_watch.known()
        self.cell.loop.set_e_stop(self.e_stop_on or not known, "e-stop" if known else "e-stop state not known yet")

    def _on_gripper(self, msg: Bool) -> None:
        closed, cell = bool(msg.data), self.cell
        if cell.loop is not None and cell.loop.e_stopped and closed != cell.gripper_closed:
            # as icaro_driver: the gripper keeps its state under the e-stop (it must not drop a part)
            self.refused += 1
            self.node.get_logger().error(f"sim/gripper refused under the e-stop ({cell.loop.hold_reason(0.0)})",
                                         throttle_duration_sec=1.0)
            return
        held = cell.set_gripper(closed)
        self.node.get_logger().info(f"gripper {'closed' if closed else 'open'}"
                                    + (f", {'holding' if held else 'on nothing'}" if closed else ""))

    def _on_move_goal(self, msg: PointStamped) -> None:
        loop, goal = self.cell.loop, [msg.point.x, msg.point.y, msg.point.z]
        try:
            loop.set_move(move_goal(msg.header.frame_id, goal))
        except ValueError as exc:
            self.refused += 1
            self.node.get_logger().error(f"move/goal refused, mode kept ({loop.mode}): {exc}")
            return
        self.node.get_logger().info(f"torque loop: {loop.mode}"
                                    + (f" to {np.round(goal, 4).tolist()}" if loop.mode == "move" else ""))

    def _on_features(self, msg: PolygonStamped) -> None:
        loop, stamp = self.cell.loop, msg.header.stamp
        self.e_stop_watch.start.commanded()  # the graph is discovered: the e-stop's wait may run out
        points = [(pt.x, pt.y) for pt in msg.polygon.points]
        if len(points) != 4:
            self._take_vision(stamp, None)
            if loop.law == "pbvs":
                # p4p_pose says nothing to a lost pattern: the frame is answered all the same
                self.node.answered(POINT_ANSWER, stamp)
        elif loop.law == "ibvs":
            self._take_vision(stamp, points)
        self.node.answered(FEATURES_ANSWER, stamp)

    def _on_point(self, msg: PointStamped) -> None:
        self._take_vision(msg.header.stamp, [msg.point.x, msg.point.y, msg.point.z])
        self.node.answered(POINT_ANSWER, msg.header.stamp)

    def _take_vision(self, stamp, value) -> None:
        """Into the loop, on simulated time: it refuses what the camera cannot have seen (holding, as on a lost
        pattern), and a stamp too far ahead of the simulated clock (a wall-clock one: it would wait for ever)."""
        try:
            self.cell.loop.vision(stamp_ns(stamp) * 1e-9, value, now=self.node.step_count * self.p["time_step"])
        except (ValueError, TypeError) as exc:
            self.refused += 1
            self.node.get_logger().error(f"vision sample refused: {exc}", throttle_duration_sec=1.0)
            return
        self.commands += value is not None

    def _on_joint_effort(self, msg: JointState) -> None:
        try:
            by_name = dict(zip(msg.name, msg.effort))
            if sorted(msg.name) != sorted(JOINT_NAMES) or len(msg.effort) != len(msg.name):
                raise ValueError(f"needs one effort for each of {list(JOINT_NAMES)}, got {list(msg.name)} with "
                                 f"{len(msg.effort)} efforts")
            limit = self.cell.scenario.robot.force_max
            effort = [float(by_name[n]) for n in JOINT_NAMES]
            if not all(math.isfinite(v) for v in effort) or np.any(np.abs(effort) > limit * (1 + 1e-6)):
                raise ValueError(f"{effort} is not within the drives' {limit.tolist()} N")
            self.cell.command(effort=effort)
        except ValueError as exc:
            self.refused += 1
            self.node.get_logger().error(f"sim/joint_effort refused: {exc}", throttle_duration_sec=1.0)
            return
        self.commands += 1
