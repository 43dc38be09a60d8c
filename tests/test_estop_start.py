"""A driver that (re)starts does not move before it knows the e-stop state (issue 7, item 3).

First the rule alone (vs_drivers.command_guard.EStopStart, fake clock), then the Pioneer driver as a
process on its sim backend, the test being the sim (it records what the driver sends on sim/*) and
the controller (cmd_vel and pan_tilt/cmd streaming at 50 Hz with fresh stamps).
"""
from __future__ import annotations

import signal
import subprocess
import time

import pytest

from fake_logger import Log
from graph_helpers import OutputWatcher, vs_command
from vs_drivers.command_guard import CommandGuard, EStopStart

S = 1_000_000_000
RUNTIMES = ["rclpy", "dds"]  # the driver's; this process stays on the default one
RESTARTS = {"rclpy": 4, "dds": 4}  # driver starts; before the fix 5 of 6 moved on rclpy, 3 of 6 on dds


# --------------------------------------------------------------------------- the rule alone


class Clock:
    """A steady clock the test moves: ``clock.t`` in ns."""

    def __init__(self) -> None:
        self.t = 10 * S

    def __call__(self) -> int:
        return self.t

    def at(self, seconds: float) -> None:
        self.t = 10 * S + int(seconds * S)


def make_start(wait: float = 0.5, required: bool = False) -> tuple[EStopStart, Clock]:
    clock = Clock()
    return EStopStart(wait_s=wait, required=required, clock=clock), clock


def test_a_sample_makes_the_e_stop_known_whatever_it_says():
    start, clock = make_start()
    assert not start.poll(latched_publishers=0)
    start.heard()
    assert start.known and start.poll(latched_publishers=0) and start.reason == "heard"


def test_with_no_publisher_the_wait_runs_from_the_first_command():
    start, clock = make_start()
    clock.at(5.0)
    assert not start.poll(latched_publishers=0)  # no command yet: nothing shows discovery has reached anyone
    start.commanded()
    clock.at(5.499)
    assert not start.poll(latched_publishers=0)
    start.commanded()  # later commands do not move the wait on
    clock.at(5.5)
    assert start.poll(latched_publishers=0)
    assert "no latched e_stop publisher found 0.50 s after the first command" in start.reason


def test_a_matched_latched_publisher_holds_until_its_value_comes():
    start, clock = make_start()
    start.commanded()
    clock.at(0.3)
    assert not start.poll(latched_publishers=1) and start.waiting == ""  # within the wait: nothing to say yet
    clock.at(3600.0)
    assert not start.poll(latched_publishers=1)  # its value may be on the way, or it never published
    assert "1 latched e_stop publisher(s) matched, none has sent its value" in start.waiting
    start.heard()
    assert start.poll(latched_publishers=1) and start.waiting == ""


def test_a_latched_publisher_that_went_away_leaves_the_wait_to_decide():
    start, clock = make_start()
    start.commanded()
    clock.at(1.0)
    assert not start.poll(latched_publishers=1)
    assert start.poll(latched_publishers=0)  # gone without a word: as if there had been none


def test_required_waits_for_a_sample_however_long():
    start, clock = make_start(required=True)
    start.commanded()
    clock.at(3600.0)
    assert not start.poll(latched_publishers=0) and not start.poll(latched_publishers=1)
    assert "e_stop.required" in start.waiting
    start.heard()
    assert start.poll(latched_publishers=0)


def test_bad_parameters_are_refused():
    for wait in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="e_stop.wait"):
            EStopStart(wait_s=wait, required=False)


def test_the_guard_holds_until_the_e_stop_is_known():
    log = Log()
    guard = CommandGuard(0.5, 0.3, log, "the robot")
    start, clock = make_start()
    guard.await_e_stop(start)
    assert not guard.accept(0, 0, [0.1], "cmd")  # fresh and valid, but the e-stop is unknown
    assert guard.tick(0) and guard.counts["refused"] == 0 and guard.counts["commands"] == 1
    assert guard.status()[1] == "waiting to hear e_stop"
    guard.e_stop(False)  # a released e-stop heard: known
    assert start.known and guard.accept(1, 1, [0.1], "cmd") and not guard.tick(1)

    guard = CommandGuard(0.5, 0.3, log, "the robot")
    start, clock = make_start()
    guard.await_e_stop(start)
    assert not guard.accept(0, 0, [0.1], "cmd")  # the first command starts the wait
    clock.at(0.5)
    assert not guard.e_stop_unknown(latched_publishers=0)  # the wait is over: taken as released
    assert guard.accept(1, 1, [0.1], "cmd")
    assert log.lines[-1][0] == "warning" and "e_stop taken as released: no latched e_stop publisher" in log.lines[-1][1]

    guard = CommandGuard(0.5, 0.3, log, "the robot")
    start, clock = make_start()
    guard.await_e_stop(start)
    guard.accept(0, 0, [0.1], "cmd")
    assert guard.e_stop(True)  # a latched true heard: stopped, and it stays so after the wait
    clock.at(1.0)
    assert not guard.e_stop_unknown(latched_publishers=1)
    assert not guard.accept(1, 1, [0.1], "cmd") and guard.tick(1)

    guard = CommandGuard(0.5, 0.3, log, "the robot")
    start, clock = make_start()
    guard.await_e_stop(start)
    clock.at(1.0)
    n = len(log.lines)
    assert guard.e_stop_unknown(latched_publishers=1) and guard.e_stop_unknown(latched_publishers=1)
    assert log.lines[n:] == [("warning", "e_stop not known yet: 1 latched e_stop publisher(s) matched, none has "
                                         "sent its value: holding until one does")]  # said once


class ReadersNode:
    """What EStopWatch asks of a node, with the e_stop readers' callbacks kept for the test to call."""

    def __init__(self) -> None:
        self.readers: list = []

    def has_parameter(self, name: str) -> bool:
        return False

    def declare_parameter(self, name: str, value) -> None:
        setattr(self, name.replace(".", "_"), value)

    def get_parameter(self, name: str):
        return type("P", (), {"value": getattr(self, name.replace(".", "_"))})()

    def get_logger(self):
        return Log()

    def create_subscription(self, msg_type, topic: str, callback, qos):
        self.readers.append(callback)


def test_a_release_one_reader_delivers_late_does_not_undo_a_stop_another_has_delivered():
    """One writer's samples reach the several e_stop readers in no set order between readers: stop, release,
    stop may come as the release last (the guard would move the robot under a live stop)."""
    from vs_drivers.guarded_driver import EStopWatch
    from vs_runtime.interfaces import Bool

    node, heard = ReadersNode(), []
    EStopWatch(node, lambda msg: heard.append(msg.data))
    reliable, best_effort = node.readers[1], node.readers[2]
    reliable(Bool(data=True)), best_effort(Bool(data=True))
    reliable(Bool(data=False)), reliable(Bool(data=True))
    best_effort(Bool(data=False))  # the release, late on the best-effort reader
    assert heard[-1] is True, "a late release undid the stop"
    reliable(Bool(data=False))
    assert heard[-1] is False, "released on every reader that heard the writer: released"
    assert len(node.readers) == 3


# --------------------------------------------------------------------------- the driver as a process


class Controller:
    """This process: streams commands, keeps a latched e_stop if asked, records what the driver sends the sim,
    and stands in for the sim's reports (a driver moves no robot that does not report)."""

    def __init__(self) -> None:
        from vs_runtime.interfaces import Bool, JointState, Odometry, TwistStamped
        from vs_runtime.ros import Node, qos_profile_latched

        self.node = Node("estop_start_rig")
        self._twist, self._joints, self._bool, self._latched = TwistStamped, JointState, Bool, qos_profile_latched
        self._odom = Odometry
        self.cmd_vel = self.node.create_publisher(TwistStamped, "cmd_vel", 10)
        self.head = self.node.create_publisher(JointState, "pan_tilt/cmd", 10)
        self.sim_odom = self.node.create_publisher(Odometry, "sim/odom", 10)
        self.sim_joints = self.node.create_publisher(JointState, "sim/joint_states", 10)
        self.e_stop_pub = None
        self.base_sent: list[tuple[float, float]] = []  # (v, w) on sim/cmd_vel, every one
        self.head_sent: list[tuple[float, ...]] = []
        # deep: every message the driver sends the sim must be seen, even while this process is busy
        self.node.create_subscription(TwistStamped, "sim/cmd_vel", self._on_base, 1000)
        self.node.create_subscription(JointState, "sim/pan_tilt/cmd", self._on_head, 1000)
        self._next = 0.0

    def latch_e_stop(self, value: bool | None) -> None:
        """Publish ``value`` on a latched e_stop publisher (None: only create the publisher)."""
        if self.e_stop_pub is None:
            self.e_stop_pub = self.node.create_publisher(self._bool, "e_stop", self._latched)
        if value is not None:
            self.e_stop_pub.publish(self._bool(data=value))

    def _on_base(self, msg) -> None:
        self.base_sent.append((msg.twist.linear.x, msg.twist.angular.z))

    def _on_head(self, msg) -> None:
        self.head_sent.append(tuple(msg.velocity))

    def moving(self) -> int:
        """How many moving commands the driver has sent the sim."""
        return sum(any(v != 0.0 for v in sent) for sent in (*self.base_sent, *self.head_sent))

    def stream(self) -> None:
        """cmd_vel and pan_tilt/cmd at 50 Hz, stamped now: fresh, valid, within the limits."""
        now = time.monotonic()
        if now < self._next:
            return
        self._next = now + 0.02
        stamp = self.node.get_clock().now().to_msg()
        twist = self._twist()
        twist.header.stamp = stamp
        twist.twist.linear.x, twist.twist.angular.z = 0.1, 0.1
        self.cmd_vel.publish(twist)
        joints = self._joints(name=["pan", "tilt"], position=[], velocity=[0.2, 0.05], effort=[])
        joints.header.stamp = stamp
        self.head.publish(joints)
        odom = self._odom()
        odom.header.stamp = stamp
        self.sim_odom.publish(odom)
        state = self._joints(name=["pan", "tilt"], position=[0.0, 0.0], velocity=[0.0, 0.0], effort=[])
        state.header.stamp = stamp
        self.sim_joints.publish(state)

    def spin_until(self, predicate, timeout: float, what: str, invariant=None, context=None) -> None:
        from graph_helpers import spin_until

        spin_until(self.node, predicate, timeout, what, invariant, every=self.stream, context=context, period=0.005)


@pytest.fixture
def rig(start_node):
    """(controller, start(runtime, *params) -> (process, output)) in the test's private domain."""
    from vs_runtime.ros import init, try_shutdown

    init(args=[])
    controller = Controller()

    def start(runtime: str, *params: str):
        args = ["run", "vs_drivers", "pioneer_driver", "--ros-args", "-p", "backend:=sim"]
        for p in params:
            args += ["-p", p]
        # not start_node(): it blocks until the ready line, and the commands must stream meanwhile
        proc = subprocess.Popen(vs_command(*args), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                env=dict(start_node.env, VS_RUNTIME=runtime))
        start_node.procs.append(proc)  # killed at the end of the test if still running
        return proc, OutputWatcher(proc)

    yield controller, start
    controller.node.destroy_node()
    try_shutdown()


@pytest.mark.parametrize("runtime", RUNTIMES)
def test_restarts_under_a_latched_e_stop_never_move(rig, runtime):
    controller, start = rig
    controller.latch_e_stop(True)
    for i in range(RESTARTS[runtime]):
        proc, watch = start(runtime)
        before = len(controller.base_sent) + len(controller.head_sent)
        # The driver latches the e-stop it did not see published, and answers the stream with stops.
        controller.spin_until(lambda: "EMERGENCY STOP" in watch.text()
                              and len(controller.base_sent) + len(controller.head_sent) >= before + 20,
                              30.0, f"start {i}: the driver latches the e-stop and sends stops",
                              invariant=lambda: controller.moving() == 0, context=watch.text)
        assert proc.poll() is None, watch.text()
        if i < RESTARTS[runtime] - 1:
            proc.send_signal(signal.SIGKILL)  # a crash: no orderly exit to lean on
            proc.wait(timeout=10)
    # Released, the last one moves on fresh commands: it was holding, not deaf.
    controller.latch_e_stop(False)
    controller.spin_until(lambda: controller.moving() > 0, 5.0, "fresh commands move the robot after the release",
                          context=watch.text)


@pytest.mark.parametrize("runtime", RUNTIMES)
def test_with_no_e_stop_publisher_the_driver_moves_after_the_wait(rig, runtime):
    controller, start = rig
    proc, watch = start(runtime)
    controller.spin_until(lambda: controller.base_sent and controller.base_sent[-1] == pytest.approx((0.1, 0.1))
                          and controller.head_sent[-1] == pytest.approx((0.2, 0.05)), 30.0,
                          "the driver moves without any e_stop publisher", context=watch.text)
    assert "e_stop taken as released: no latched e_stop publisher found" in watch.text(), watch.text()
    assert "EMERGENCY" not in watch.text()


def test_a_silent_latched_publisher_holds_the_driver_until_it_speaks(rig):
    controller, start = rig
    controller.latch_e_stop(None)  # a latched publisher that has published nothing yet
    proc, watch = start("rclpy")
    controller.spin_until(lambda: "none has sent its value" in watch.text() and len(controller.base_sent) >= 20,
                          30.0, "the driver holds for the latched publisher",
                          invariant=lambda: controller.moving() == 0, context=watch.text)
    controller.latch_e_stop(False)
    controller.spin_until(lambda: controller.moving() > 0, 5.0, "its released e_stop lets the driver move",
                          context=watch.text)
