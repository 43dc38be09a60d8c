"""The simulator's lockstep: waiting for each frame's answer, free running after a time-out, and back.

The gate alone (vs_sim.lockstep.LockstepGate), then the MARCO simulator and Pioneer driver as processes
with this test as the controller: it answers each camera frame with commands stamped with the frame,
stops answering as a dead controller would (the driver's watchdog on simulated time must fire within
seconds of wall time, not one lockstep time-out per frame), and answers again (lockstep resumes).
"""
from __future__ import annotations

import re
import time
from pathlib import Path

import pytest

from graph_helpers import ROOT, spin_until
from vs_sim.lockstep import FREE_RUNNING, LOCKSTEP, LockstepGate

NS = "/marco"
PERIOD_NS = 60_000_000  # config/marco_sim.yaml's camera.period
LOCKSTEP_TIMEOUT = 2.0  # wall s; before free running, the watchdog's 0.5 s took 9 frames, 18 s of wall time
WATCHDOG_LINE = "watchdog: no command for 0.5 s: stopping"

# --------------------------------------------------------------------------- the gate alone

TOPICS = ["sim/cmd_vel:geometry_msgs/msg/TwistStamped", "sim/pan_tilt/cmd:sensor_msgs/msg/JointState"]
CMD, HEAD = TOPICS


def _timed_out_gate(frame_ns: int = 1_000) -> LockstepGate:
    gate = LockstepGate(TOPICS, timeout=2.0)
    gate.frame(frame_ns, now=10.0)
    assert not gate.blocked(12.0) and gate.state == FREE_RUNNING
    return gate


def test_gate_waits_for_every_topic_to_answer_the_frames_exact_stamp():
    gate = LockstepGate(TOPICS, timeout=2.0)
    assert not gate.blocked(0.0)  # no frame yet: nothing to wait for
    gate.frame(1_000, now=10.0)
    assert gate.blocked(10.5)
    assert not gate.answer(CMD, 999) and gate.blocked(10.5)  # an older stamp (a driver's own stop) is no answer
    gate.answer(CMD, 1_000)
    assert gate.blocked(11.0)  # the other topic still owes it
    gate.answer(HEAD, 1_000)
    assert not gate.blocked(11.0) and gate.state == LOCKSTEP and gate.timeouts == 0


def test_gate_runs_free_after_a_time_out_and_is_back_at_the_first_frame_answered_in_full():
    gate = LockstepGate(TOPICS, timeout=2.0)
    gate.frame(1_000, now=10.0)
    gate.answer(CMD, 1_000)
    assert gate.blocked(11.99)
    assert not gate.blocked(12.0)
    assert (gate.state, gate.timeouts, gate.silent, gate.free_since) == (FREE_RUNNING, 1, [HEAD], 12.0)
    for i in range(2, 6):  # free running, frames are not waited for
        gate.frame(i * 1_000, now=12.0 + i)
        assert not gate.blocked(12.0 + i)
    # answers to different frames, or on one topic only, are not the graph back
    assert not gate.answer(CMD, 3_000) and not gate.answer(HEAD, 4_000) and not gate.answer(HEAD, 99_000)
    assert gate.state == FREE_RUNNING
    assert gate.answer(CMD, 4_000)
    assert gate.state == LOCKSTEP and gate.timeouts == 1
    gate.frame(6_000, now=20.0)  # and the next frame is waited for again
    assert gate.blocked(21.0)
    gate.answer(CMD, 6_000)
    gate.answer(HEAD, 6_000)
    assert not gate.blocked(21.0)


def test_until_the_graph_has_answered_a_frame_an_unanswered_one_lets_the_next_go_in_lockstep():
    gate = LockstepGate(TOPICS, timeout=2.0, startup_timeout=30.0)
    gate.frame(1_000, now=0.0)
    assert gate.blocked(1.9)
    # the graph still coming up, or this frame or its answer lost on a one-sided discovery: the next frame
    assert not gate.blocked(2.0) and gate.state == LOCKSTEP and gate.startup_skips == 1 and gate.timeouts == 0
    gate.frame(2_000, now=2.0)
    gate.answer(CMD, 2_000)
    assert gate.blocked(3.9) and not gate.started  # one topic is not the graph
    gate.answer(HEAD, 2_000)
    assert gate.started and not gate.blocked(3.9)
    gate.frame(3_000, now=4.0)
    assert gate.blocked(5.9) and not gate.blocked(6.0) and gate.state == FREE_RUNNING  # then a time-out is one
    # a graph that never comes up runs free once startup_timeout has passed since the first frame
    gate = LockstepGate(TOPICS, timeout=2.0, startup_timeout=5.0)
    for i in range(2):
        gate.frame((i + 1) * 1_000, now=2.0 * i)
        assert gate.blocked(2.0 * i + 1.9) and not gate.blocked(2.0 * i + 2.0) and gate.state == LOCKSTEP
    gate.frame(3_000, now=4.0)
    assert gate.blocked(5.9)
    assert not gate.blocked(6.0) and gate.state == FREE_RUNNING and gate.startup_skips == 2 and gate.timeouts == 1
    gate.frame(9_000, now=6.5)
    gate.answer(CMD, 9_000)
    assert gate.answer(HEAD, 9_000) and gate.started


def test_gate_takes_a_slow_graphs_late_answer_to_the_frame_that_timed_out():
    gate = _timed_out_gate(1_000)
    gate.frame(2_000, now=12.1)
    gate.answer(HEAD, 1_000)
    assert gate.answer(CMD, 1_000) and gate.state == LOCKSTEP


def test_gate_forgets_frames_beyond_its_memory():
    gate = LockstepGate(TOPICS, timeout=1.0, memory=3)
    gate.frame(1_000, now=0.0)
    assert not gate.blocked(1.0)
    for i in range(2, 6):
        gate.frame(i * 1_000, now=1.0 + i)
    assert sorted(gate.unanswered) == [3_000, 4_000, 5_000]
    gate.answer(CMD, 1_000)
    gate.answer(HEAD, 1_000)
    assert gate.state == FREE_RUNNING  # too old to count


def test_free_running_paces_as_fast_as_lockstep_allows_at_real_time():
    gate = LockstepGate(TOPICS, timeout=2.0)
    assert (gate.rate(0.0), gate.rate(0.5)) == (0.0, 0.5)  # lockstep: what was asked for
    gate = _timed_out_gate()
    assert (gate.rate(0.0), gate.rate(0.5), gate.rate(2.0)) == (1.0, 0.5, 2.0)  # 0 has no bound: 1


@pytest.mark.parametrize("kwargs, match", [
    (dict(topics=[], timeout=1.0), "at least one topic"),
    (dict(topics=TOPICS, timeout=0.0), "lockstep.timeout"),
    (dict(topics=TOPICS, timeout=float("nan")), "lockstep.timeout"),
    (dict(topics=TOPICS, timeout=float("inf")), "lockstep.timeout"),
    (dict(topics=TOPICS, timeout=1.0, startup_timeout=0.0), "lockstep.startup_timeout"),
    (dict(topics=TOPICS, timeout=1.0, startup_timeout=float("nan")), "lockstep.startup_timeout"),
    (dict(topics=TOPICS, timeout=1.0, memory=0), "memory"),
])
def test_gate_refuses_bad_settings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        LockstepGate(**kwargs)


# --------------------------------------------------------------------------- the simulator and a driver


class Controller:
    """The test's node as MARCO's controller: answers each camera frame (after ``delay`` s of wall time)
    with a base and a head command stamped with it, and records the frames, /clock, the sim's
    /diagnostics and what reaches the simulated base."""

    def __init__(self, delay: float) -> None:
        from vs_runtime.interfaces import Clock, DiagnosticArray, Image, JointState, TwistStamped
        from vs_runtime.ros import Node, QoSProfile

        self.node = Node("test_sim_lockstep_controller")
        self.delay = delay
        self.answering = True
        self.frames: list[tuple[int, float]] = []  # (stamp ns, wall time received)
        self.answers: dict[int, tuple[float, int]] = {}  # stamp ns -> (wall time sent, newest /clock then)
        self.clock: list[tuple[float, int]] = []  # (wall time received, sim time ns)
        self.sim_status: dict | None = None
        self.base_cmds: list[tuple[float, float]] = []  # (wall time, linear.x) on sim/cmd_vel
        self._due: list[tuple[float, object]] = []
        self._types = (TwistStamped, JointState)
        self._image = (Image, QoSProfile(depth=5))
        self.node.create_subscription(Clock, "/clock", self._on_clock, 100)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)
        self.node.create_subscription(TwistStamped, f"{NS}/sim/cmd_vel",
                                      lambda m: self.base_cmds.append((time.monotonic(), m.twist.linear.x)), 50)
        self.cmd_pub = self.node.create_publisher(TwistStamped, f"{NS}/cmd_vel", 10)
        self.head_pub = self.node.create_publisher(JointState, f"{NS}/pan_tilt/cmd", 10)

    def start(self) -> None:
        """Subscribes to the camera once the driver hears our commands: the sim's time starts at the
        first camera reader, and a first answer sent before the match would be lost (a time-out)."""
        self.spin_until(lambda: min(self.cmd_pub.get_subscription_count(), self.head_pub.get_subscription_count()) > 0,
                        30.0, "the driver subscribed to the commands")
        self.node.create_subscription(self._image[0], f"{NS}/camera/image_raw", self._on_image, self._image[1])

    def _on_image(self, msg) -> None:
        self.frames.append((msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec, time.monotonic()))
        if self.answering:
            self._due.append((time.monotonic() + self.delay, msg.header.stamp))

    def _on_clock(self, msg) -> None:
        self.clock.append((time.monotonic(), msg.clock.sec * 10 ** 9 + msg.clock.nanosec))

    def _on_diagnostics(self, msg) -> None:
        for status in msg.status:
            if status.name == "sim: simulator":
                self.sim_status = {"message": status.message, **{kv.key: kv.value for kv in status.values}}

    def tick(self) -> None:
        """Sends the answers that are due (spin_until's ``every``)."""
        twist_type, joints_type = self._types
        while self._due and self._due[0][0] <= time.monotonic():
            _, stamp = self._due.pop(0)
            if not self.answering:
                continue
            twist = twist_type()
            twist.header.stamp, twist.twist.linear.x = stamp, 0.05
            head = joints_type(name=["pan", "tilt"], position=[], velocity=[0.0, 0.0], effort=[])
            head.header.stamp = stamp
            self.cmd_pub.publish(twist)
            self.head_pub.publish(head)
            self.answers[stamp.sec * 10 ** 9 + stamp.nanosec] = (time.monotonic(), self.newest_clock())

    def newest_clock(self) -> int:
        return max((t for _, t in self.clock[-50:]), default=0)

    def stop(self) -> None:
        self.answering, self._due = False, []

    def spin_until(self, predicate, timeout: float, what: str) -> float:
        return spin_until(self.node, predicate, timeout, what, every=self.tick, period=0.01,
                          context=lambda: f"sim diagnostics {self.sim_status}, {len(self.frames)} frames")


def _assert_in_lockstep(ctl: Controller, frames: list[tuple[int, float]]) -> None:
    """Every frame the next camera period after the one before, published only once that one had been
    answered, and simulated time still at each frame until its answer went out."""
    for (stamp, _), (next_stamp, received) in zip(frames, frames[1:]):
        assert next_stamp - stamp == PERIOD_NS, f"frame {next_stamp / 1e9:.3f} s follows {stamp / 1e9:.3f} s"
        sent, clock_then = ctl.answers[stamp]
        assert clock_then == stamp, f"time ran on to {clock_then / 1e9:.3f} s before frame {stamp / 1e9:.3f} s's answer"
        assert received > sent, f"frame {next_stamp / 1e9:.3f} s came before the answer to the one before"


def _resumed_at(log: str) -> float | None:
    """The simulated time (s) at which the sim's log says it went back to lockstep, if it has."""
    found = re.search(r"back in lockstep at ([0-9.]+) s", log)
    return None if found is None else float(found.group(1))


# beyond config/marco_sim.yaml, as a file after it with its /**/sim entry (a -p would go to the /** entry,
# which marco.yaml put before /**/sim, so rcl would keep 5 s: vs_runtime.rosargs.node_param_overrides); a
# small camera: the frames' content does not matter here, only their stamps
OVERRIDES = f"""/**/sim:
  ros__parameters:
    real_time_factor: 1.0
    lockstep.timeout: {LOCKSTEP_TIMEOUT}
    camera.width: 160
    camera.height: 120
    camera.cx: 79.5
    camera.cy: 59.5
    camera.fx: 180.0
    camera.fy: 180.0
/**/pioneer_driver:
  ros__parameters:
    backend: sim
"""


def _node_args(overrides: Path) -> list[str]:
    config = ROOT / "config"
    return ["--ros-args", "-r", f"__ns:={NS}", *(arg for name in (config / "marco.yaml", config / "marco_sim.yaml",
                                                                 overrides) for arg in ("--params-file", str(name)))]


@pytest.mark.graph
def test_after_a_time_out_time_runs_free_so_the_watchdog_fires_then_lockstep_resumes(start_node, tmp_path):
    from vs_runtime.ros import init, try_shutdown

    overrides = tmp_path / "overrides.yaml"
    overrides.write_text(OVERRIDES)
    sim, sim_out = start_node(["run", "vs_sim", "sim", *_node_args(overrides)], ready="scene marco")
    driver, driver_out = start_node(["run", "vs_drivers", "pioneer_driver", *_node_args(overrides)],
                                    ready="backend sim")
    ctl = None
    try:
        init(args=[])
        ctl = Controller(delay=0.1)
        ctl.start()
        # lockstep: each frame waits for its answer, which the driver relays to the simulator
        ctl.spin_until(lambda: len(ctl.answers) >= 8, 60.0, "eight frames answered in lockstep")
        _assert_in_lockstep(ctl, ctl.frames[:8])

        # the controller dies: one time-out, then time runs at the real-time factor and the driver's
        # watchdog (0.5 s of simulated time) stops the robot
        ctl.stop()
        stopped = time.monotonic()
        waited = ctl.spin_until(lambda: driver_out.wait_for(lambda line: WATCHDOG_LINE in line, 0.0),
                                LOCKSTEP_TIMEOUT + 10.0, "the driver's watchdog fires")
        ctl.spin_until(lambda: any(v == 0.0 and t > stopped for t, v in ctl.base_cmds), 5.0,
                       "the driver's stop reaches the simulated base")
        window = time.monotonic()
        ctl.spin_until(lambda: time.monotonic() - window > 2.0, 5.0, "two seconds of free running")
        samples = [(wall, sim_ns) for wall, sim_ns in ctl.clock if wall >= window]
        rate = (samples[-1][1] - samples[0][1]) / 1e9 / (samples[-1][0] - samples[0][0])
        # real-time factor 1; bounds wide for a loaded machine (seen: 0.28 at a load of 14 on 2 cores),
        # far from lockstep on a dead graph (one 0.06 s frame per 2 s time-out: 0.03)
        assert 0.15 < rate < 5.0, f"simulated time ran at {rate:.2f} x real time"
        ctl.sim_status = None
        ctl.spin_until(lambda: ctl.sim_status is not None, 5.0, "the sim's /diagnostics")
        assert ctl.sim_status["lockstep"] == FREE_RUNNING and ctl.sim_status["lockstep_timeouts"] == "1", \
            ctl.sim_status
        assert "free running" in ctl.sim_status["message"]
        # the achieved real-time factor on /diagnostics, over its last period and since time first ran
        status = ctl.sim_status
        assert 0.15 < float(status["real_time_factor"]) < 5.0 and status["real_time_factor_asked"] == "1", status
        assert 0.0 < float(status["real_time_factor_run"]) < 5.0, status
        assert 0.0 < float(status["frame_ms"]) < 1000.0, status
        assert status["shadow_pass"] == ("off" if status["renderer"] == "egl" else "n/a"), status
        print(f"watchdog {waited:.2f} s of wall time after the last answer; free running at {rate:.2f} x real time")

        # the controller is back: the first frame answered on both topics brings lockstep back
        ctl.answering = True
        ctl.spin_until(lambda: _resumed_at(sim_out.text()) is not None, 10.0, "the sim back in lockstep")
        resumed_ns = _resumed_at(sim_out.text()) * 1e9
        # the frames published before the sim heard the answer were not waited for; the ones after are
        after = lambda: [frame for frame in ctl.frames if frame[0] > resumed_ns]  # noqa: E731
        ctl.spin_until(lambda: len(after()) >= 8 and after()[7][0] in ctl.answers, 30.0,
                       "eight frames answered in lockstep again")
        _assert_in_lockstep(ctl, after()[:8])
        ctl.sim_status = None
        ctl.spin_until(lambda: ctl.sim_status is not None, 5.0, "the sim's /diagnostics")
        assert ctl.sim_status["lockstep"] == LOCKSTEP and ctl.sim_status["lockstep_timeouts"] == "1", ctl.sim_status
        assert "back in lockstep" in ctl.sim_status["message"]
        # each transition said once
        text = sim_out.text()
        assert text.count("free running at real-time factor") == 1 and text.count("back in lockstep") == 1, text
        assert f"for {LOCKSTEP_TIMEOUT} s: going on" in text  # the time-out asked for, not marco_sim.yaml's
        assert sim.poll() is None and driver.poll() is None, sim_out.text() + driver_out.text()
        assert "Traceback" not in sim_out.text() + driver_out.text()
    finally:
        if ctl is not None:
            ctl.node.destroy_node()
        try_shutdown()
