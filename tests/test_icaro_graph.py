"""I.Ca.Ro. (seed 002) as the node graph, config/launch/icaro_sim.launch.yaml with the torque loop in the
simulator: pybullet platform at 1 kHz, the eye-in-hand camera at 30 fps, cvs, p4p_pose, in lockstep.
Positions are judged against the simulator's truth (the carriages on sim/joint_states, the grasp where
the mounted camera sees the target centre at control.t_d)."""
from __future__ import annotations

import numpy as np
import pytest

from graph_helpers import private_env, spin_until
from marco_helpers import latched_bool_publisher
from report_render import check_report
from vs_sim.icaro_loop import IcaroScenario
from vs_tools.demo import graph_run, wait_sim_time

pytestmark = pytest.mark.graph
NS = "/icaro"
SCENARIO = IcaroScenario.load()
GOAL = SCENARIO.robot.position(SCENARIO.goal_q())
# the rendered square is 0.18% larger than projected, so cvs's t_B is 0.43-0.48 mm short along the optical
# axis at 0.25 m (tests/test_cvs_node.py): both laws stop that far above the true grasp (measured 0.42-0.44
# mm, PBVS and IBVS alike), within the 1 mm of the issue
GRASP_MM = 1.0


class Watch:
    """The simulator's joint states and its torque loop's /diagnostics, as they come."""

    def __init__(self, node) -> None:
        from vs_common.diagnostics import DIAGNOSTICS_TOPIC
        from vs_runtime.interfaces import DiagnosticArray, JointState

        self.q = self.effort = None
        self.t = 0.0
        self.status: dict[str, str] = {}
        node.create_subscription(JointState, f"{NS}/sim/joint_states", self._on_joints, 10)
        node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics, 10)

    def _on_joints(self, msg) -> None:
        self.q, self.effort = np.array(msg.position), np.array(msg.effort)
        self.t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9

    def _on_diagnostics(self, msg) -> None:
        for status in msg.status:
            if status.name.endswith(": simulator"):
                self.status = {kv.key: kv.value for kv in status.values}

    def error_mm(self) -> float:
        return float(np.linalg.norm(SCENARIO.robot.position(self.q) - GOAL) * 1000)


def _graph(tmp_path, monkeypatch, controller: str):
    for key, value in private_env().items():
        monkeypatch.setenv(key, value)
    return graph_run("icaro_sim", None, tmp_path / "launch.log", {"controller": controller}, max_duration=200)


def _settle(node, watch: Watch, until: float) -> float:
    wait_sim_time(node, until, timeout=120)
    spin_until(node, lambda: watch.t >= until - 0.05, 10, "a joint state after the settling time")
    return watch.error_mm()


def test_pbvs_reaches_the_grasp_and_a_lost_pattern_and_the_e_stop_hold_the_platform(tmp_path, monkeypatch):
    with _graph(tmp_path, monkeypatch, "pbvs") as (launcher, node):
        watch = Watch(node)
        e_stop = latched_bool_publisher(node, f"{NS}/e_stop")
        # the start, from the scenario the simulator starts at (this node may hear its first joint state
        # only once the platform is well on its way: discovery of a late subscriber takes seconds)
        start = float(np.linalg.norm(SCENARIO.robot.position(SCENARIO.q0) - GOAL) * 1000)
        error = _settle(node, watch, 4.0)
        assert start > 100 and error < GRASP_MM, f"{start:.1f} mm at the start, {error:.3f} mm at 4 s"
        assert watch.status.get("hold") == "servoing", watch.status

        from vs_runtime.interfaces import Bool
        from vs_runtime.ros import qos_profile_latched

        blackout = node.create_publisher(Bool, f"{NS}/sim/camera_blackout", qos_profile_latched)
        blackout.publish(Bool(data=True))
        spin_until(node, lambda: watch.status.get("hold") == "pattern lost", 30, "the loop holding on a lost pattern",
                   context=lambda: watch.status)
        held_q, held_t = watch.q.copy(), watch.t
        wait_sim_time(node, held_t + 0.3, timeout=60)
        assert watch.status["brakes"] == "True" and not np.any(watch.effort), (watch.effort, watch.status)
        assert np.abs(watch.q - held_q).max() < 1e-6, "the platform moved without a view of the target"
        blackout.publish(Bool(data=False))
        spin_until(node, lambda: watch.status.get("hold") == "servoing", 30, "servoing again once the view is back")

        e_stop(True)
        spin_until(node, lambda: watch.status.get("hold") == "e-stop", 30, "the loop holding under the e-stop")
        wait_sim_time(node, watch.t + 0.1, timeout=60)
        assert watch.status["brakes"] == "True" and not np.any(watch.effort), (watch.effort, watch.status)
        launcher.request_stop()
    assert not launcher.failed, launcher.log_text[-3000:]


def test_ibvs_reaches_the_grasp(tmp_path, monkeypatch):
    with _graph(tmp_path, monkeypatch, "ibvs") as (launcher, node):
        watch = Watch(node)
        latched_bool_publisher(node, f"{NS}/e_stop")
        error = _settle(node, watch, 4.0)
        assert error < GRASP_MM, f"{error:.3f} mm at 4 s; simulator: {watch.status}"
        launcher.request_stop()
    assert not launcher.failed, launcher.log_text[-3000:]


def test_pick_and_place_puts_the_part_on_the_place_spot_in_the_simulator_s_truth(tmp_path, monkeypatch):
    """The task (icaro_task) with IBVS: servo, close after the dwell, lift, carry, lower, open, retreat; the
    part's true top centre ends within report_icaro.PLACE_TOLERANCE of task.place (PBVS: `vs demo icaro`)."""
    from vs_runtime.interfaces import PointStamped, String
    from vs_runtime.ros import qos_profile_latched
    from vs_tools.report_icaro import PLACE_TOLERANCE, TOPICS, icaro_report

    for key, value in private_env().items():
        monkeypatch.setenv(key, value)
    phases: list[str] = []
    part: list[np.ndarray] = []
    bag = tmp_path / "bag"
    with graph_run("icaro_sim", bag, tmp_path / "launch.log", {"controller": "ibvs", "task": "true"},
                   max_duration=300, topics=TOPICS) as (launcher, node):
        latched_bool_publisher(node, f"{NS}/e_stop")
        node.create_subscription(String, f"{NS}/task/phase", lambda m: phases.append(m.data), qos_profile_latched)
        node.create_subscription(PointStamped, f"{NS}/ground_truth/part",
                                 lambda m: part.append(np.array([m.point.x, m.point.y, m.point.z])), 10)
        wait_sim_time(node, 30.0, timeout=240, until=lambda: phases and phases[-1] in ("done", "failed"))
        done_at = node.sim_time
        wait_sim_time(node, done_at + 0.3, timeout=60)
        launcher.request_stop()
    assert not launcher.failed, launcher.log_text[-3000:]
    order = [p for i, p in enumerate(phases) if "held" not in p and (i == 0 or p != phases[i - 1])]
    assert order == ["servo", "close", "lift", "carry", "lower", "open", "retreat", "done"], phases
    error = part[-1] - np.asarray(SCENARIO.params["task.place"])
    assert np.linalg.norm(error) < PLACE_TOLERANCE, f"part {1000 * error} mm off the place spot"
    page, rows, ok = icaro_report(bag, tmp_path / "report")  # the recording tells the same story
    assert ok, rows
    check_report(page)
