"""The I.Ca.Ro. pick and place as a node: the shell of vs_control.icaro_task.PickAndPlace.

In:  ``target/point`` (t_B from p4p_pose), ``features`` (an empty polygon: the pattern is lost),
     ``joint_states`` (the carriages; with the torque loop in the simulator, remap it to
     ``sim/joint_states``), ``e_stop``.
Out, latched, each when it changes: ``move/goal`` (geometry_msgs/PointStamped in ``base_link``, the
     torque loop's mode: a platform position to move to, or a NaN point to servo visually;
     vs_control.icaro_torque_loop.move_goal), ``gripper/cmd`` (std_msgs/Bool, true closes; with the loop
     in the simulator, remap it to ``sim/gripper``), ``task/phase`` (std_msgs/String, the phase and why it
     is held, so that a recording shows it); ``/diagnostics`` every second.

Every input is checked; a bad one is counted, logged and taken as none (a lost pattern, no joint
state), so the sequencer holds rather than acts on it.
"""
from __future__ import annotations


from vs_common.config_files import config_dir
from vs_common.diagnostics import DIAGNOSTICS_TOPIC, ERROR, OK, WARN, diagnostic_array
from vs_common.e_stop import E_STOP_DEFAULTS, subscribe_e_stop
from vs_common.params_util import declare_params
from vs_common.stamps import ahead_problem, stamp_ns
from vs_control.icaro import IcaroRobot, read_joint_state
from vs_control.icaro_task import DONE, FAILED, PickAndPlace, TaskParams
from vs_control.icaro_torque_loop import MOVE_FRAME
from vs_runtime.interfaces import Bool, DiagnosticArray, Header, JointState, Point, PointStamped, PolygonStamped, String
from vs_runtime.ros import Node, qos_profile_latched, run_node
from vs_runtime.rosargs import load_params_file

PARAMETERS = {**{k: v for k, v in load_params_file(config_dir() / "icaro.yaml", "/icaro/icaro_task").items()
                 if k.startswith(("robot.", "control.t_d", "task.", "gripper."))},
              "update_period": 0.02,  # s of the node's clock between two updates of the sequence
              **E_STOP_DEFAULTS}  # declared by subscribe_e_stop


class IcaroTask(Node):
    def __init__(self) -> None:
        super().__init__("icaro_task")
        p = declare_params(self, PARAMETERS)
        self.task = PickAndPlace(TaskParams.from_params(p), IcaroRobot.from_params(p), p["control.t_d"])
        self.counts = {"estimates": 0, "estimates_refused": 0, "joint_states_refused": 0}
        self.sent: tuple | None = None  # the (move goal, gripper closed) last published
        self.phase_text = ""
        self.goal_pub = self.create_publisher(PointStamped, "move/goal", qos_profile_latched)
        self.gripper_pub = self.create_publisher(Bool, "gripper/cmd", qos_profile_latched)
        self.phase_pub = self.create_publisher(String, "task/phase", qos_profile_latched)
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        self.create_subscription(PointStamped, "target/point", self.on_point, 10)
        self.create_subscription(PolygonStamped, "features", self.on_features, 10)
        self.create_subscription(JointState, "joint_states", self.on_joint_states, 10)
        # the e-stop as the drivers hear it (every publisher QoS; on while any reader says on)
        self.e_stop_on = False
        self.e_stop_watch = subscribe_e_stop(self, lambda m: setattr(self, "e_stop_on", bool(m.data)))
        self.create_timer(float(p["update_period"]), self.update)
        self.create_timer(1.0, self.report)
        self.get_logger().info(f"pick and place: grasp under {p['task.grasp_error']} m for {p['task.dwell']} s, "
                               f"place at {p['task.place']}")

    def now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def on_point(self, msg: PointStamped) -> None:
        self._estimate(msg.header.stamp, [msg.point.x, msg.point.y, msg.point.z])

    def on_features(self, msg: PolygonStamped) -> None:
        if len(msg.polygon.points) != 4:
            self._estimate(msg.header.stamp, None)

    def _stamp(self, stamp) -> float:
        """Seconds of ``stamp``; ValueError for an invalid one, or one further ahead of the clock than task.max_age
        (it would count as fresh until then)."""
        ns = stamp_ns(stamp)
        problem = ahead_problem(ns, self.get_clock().now().nanoseconds, int(self.task.p.max_age * 1e9), "it is")
        if problem:
            raise ValueError(problem)
        return ns * 1e-9

    def _estimate(self, stamp, value) -> None:
        try:
            self.task.vision(self._stamp(stamp), value)
            self.counts["estimates"] += 1
        except (ValueError, TypeError) as exc:
            self.counts["estimates_refused"] += 1
            self.task.vision(self.now(), None)
            self.get_logger().error(f"estimate refused: {exc}", throttle_duration_sec=1.0)

    def on_joint_states(self, msg: JointState) -> None:
        try:
            # each carriage once, finite, within its stroke, at a rate a carriage has: where the sequence takes the
            # platform from (a lift, a hold after a failure) must be where it is
            q, q_dot, _ = read_joint_state(self.task.robot, msg.name, msg.position, msg.velocity)
            self.task.joints(self._stamp(msg.header.stamp), q, q_dot)
        except (ValueError, TypeError) as exc:
            self.counts["joint_states_refused"] += 1
            self.task.no_joints()
            self.get_logger().error(f"joint state refused: {exc!r}", throttle_duration_sec=1.0)
            return
        self.e_stop_watch.start.commanded()  # the graph is there: the e-stop's wait may run out

    def update(self) -> None:
        t = self.now()
        self.task.set_e_stop(self.e_stop_on or not self.e_stop_watch.known())
        self.task.update(t)
        goal = self.task.move_goal
        goal = None if goal is None else tuple(goal.tolist())
        if self.sent is None or goal != self.sent[0]:
            point = Point(x=float("nan"), y=float("nan"), z=float("nan")) if goal is None else Point(
                x=goal[0], y=goal[1], z=goal[2])
            self.goal_pub.publish(PointStamped(header=Header(stamp=self.get_clock().now().to_msg(),
                                                             frame_id=MOVE_FRAME), point=point))
        if self.sent is None or self.task.gripper_closed != self.sent[1]:
            self.gripper_pub.publish(Bool(data=self.task.gripper_closed))
        self.sent = (goal, self.task.gripper_closed)
        if self.task.text != self.phase_text:
            self.phase_text = self.task.text
            self.phase_pub.publish(String(data=self.phase_text))
            self.get_logger().info(f"phase: {self.phase_text}")

    def report(self) -> None:
        phase, error = self.task.phase, self.task.error(self.now())
        level = ERROR if phase == FAILED else WARN if self.task.hold and phase != DONE else OK
        self.diag_pub.publish(diagnostic_array(
            self.get_clock().now().to_msg(), f"{self.get_name()}: pick and place", level, self.task.text,
            dict(self.counts, phase=phase, gripper_closed=self.task.gripper_closed,
                 error_mm="" if error is None else f"{1000 * error:.3f}")))


def main(args: list[str] | None = None) -> int:
    return run_node(IcaroTask, args)


if __name__ == "__main__":
    raise SystemExit(main())
