"""The Pioneer hardware backend against the emulated Pioneer 2 and EVI-D30, alone and under the driver node."""
from __future__ import annotations

import logging
import math
import os
import signal
import time

import pytest
from graph_helpers import wait_until

from vs_drivers import arcos, visca
from vs_drivers.emulators import EviEmulator, PioneerEmulator
from vs_drivers.pioneer_backend import BaseCommand, HeadCommand
from vs_drivers.pioneer_hardware import HardwareBackend

LOG = logging.getLogger("test_pioneer_hardware")
SERIAL_TIMEOUT = 0.2  # short, so the fault tests stay short; the node test uses the node's default
HALF_UNIT_M = 0.5 * arcos.P2DX.dist_conv_mm / 1000.0  # odometry resolution: half an XPOS unit
PAN_CODE = visca.EVI_D30.pan_radps_per_code
TILT_CODE = visca.EVI_D30.tilt_radps_per_code
HEAD_HORIZON = 0.3  # the driver's default head.horizon


def raises_runtime_error(action) -> str | None:
    try:
        action()
    except RuntimeError as exc:
        return str(exc)
    return None


@pytest.fixture
def rig():
    """(robot emulator, camera emulator, factory of backends on their ptys); everything closed afterwards."""
    robot, camera = PioneerEmulator().start(), EviEmulator().start()
    made = []

    def backend(**overrides) -> HardwareBackend:
        params = {"base.port": robot.slave_path, "base.baud": 9600, "head.port": camera.slave_path,
                  "head.baud": 9600, "serial_timeout": SERIAL_TIMEOUT, **overrides}
        made.append(HardwareBackend(params, LOG))
        return made[-1]

    yield robot, camera, backend
    for b in made:
        raises_runtime_error(b.close)
    robot.stop()
    camera.stop()


# --------------------------------------------------------------------------- the backend alone


def test_handshake_opens_the_session_with_motors_enabled_and_reports_at_once(rig):
    robot, camera, backend = rig
    b = backend()
    assert robot.state == PioneerEmulator.CONNECTED and robot.motors_enabled
    s = b.read()
    assert s is not None and (s.x, s.y, s.theta, s.v, s.w, s.pan, s.tilt) == (0.0,) * 7
    assert b.faults()["base_link"] == b.faults()["head_link"] == "ok"
    assert all(v == 0 for k, v in b.faults().items() if k not in ("base_link", "head_link", "base_sips"))


def test_driving_moves_the_robot_and_odometry_matches_its_true_pose(rig):
    robot, camera, backend = rig
    b = backend()
    b.write(BaseCommand(0.3, 0.2), None)
    # RVEL is whole deg/s: 0.2 rad/s goes out as 11 deg/s.
    wait_until(lambda: robot.setpoint() == pytest.approx((0.3, math.radians(11))), 0.2, "VEL/RVEL reach the robot")
    wait_until(lambda: b.read().v == pytest.approx(0.3, abs=1e-3), 0.5, "state shows the robot moving")
    assert b.read().w == pytest.approx(math.radians(11), abs=0.5 * arcos.P2DX.diff_conv_per_mm + 1e-9)
    wait_until(lambda: robot.true_pose()[0] > 0.25, 2.0, "the robot drives")
    b.write(BaseCommand(0.0, 0.0), None)
    wait_until(lambda: robot.velocity() == (0.0, 0.0), 0.3, "the robot stops")
    sips = b.faults()["base_sips"]
    wait_until(lambda: b.faults()["base_sips"] >= sips + 2, 0.5, "two SIPs of the robot at rest")
    x, y, th = robot.true_pose()
    s = b.read()
    assert th > 0.05 and y > 0.0  # it turned left
    assert (s.x, s.y) == pytest.approx((x, y), abs=HALF_UNIT_M)
    assert s.theta == pytest.approx(th, abs=0.5 * arcos.P2DX.angle_conv_rad + 1e-6)
    assert (s.v, s.w) == (0.0, 0.0)


def test_head_drive_moves_pan_tilt_and_the_rates_are_estimated(rig):
    robot, camera, backend = rig
    b = backend()
    b.write(HeadCommand(0.3, -0.1), None)
    pan_rate, tilt_rate = 5 * PAN_CODE, -2 * TILT_CODE  # the nearest EVI-D30 speed codes
    wait_until(lambda: camera.rates_radps() == pytest.approx((pan_rate, tilt_rate)), 0.2, "the head slews")
    wait_until(lambda: camera.position_rad()[0] > 0.25, 2.0, "the head pans left")
    s = b.read()
    pan, tilt = camera.position_rad()
    # Position answers come every 0.2 s: the state lags by at most that much motion.
    assert s.pan == pytest.approx(pan, abs=0.3 * pan_rate) and s.tilt == pytest.approx(tilt, abs=0.3 * abs(tilt_rate))
    assert s.pan_rate == pytest.approx(pan_rate, rel=0.15)
    assert s.tilt_rate == pytest.approx(tilt_rate, rel=0.25)
    b.write(HeadCommand(0.0, 0.0), None)
    wait_until(lambda: camera.rates_radps() == (0.0, 0.0), 0.2, "the head stops")
    wait_until(lambda: (b.read().pan_rate, b.read().tilt_rate) == (0.0, 0.0), 1.0, "estimated rates fall to 0")
    s = b.read()
    assert (s.pan, s.tilt) == pytest.approx(camera.position_rad(), abs=0.6 / visca.EVI_D30.pan_units_per_rad)


def test_stop_stops_base_and_head_promptly(rig):
    robot, camera, backend = rig
    b = backend()
    b.write(BaseCommand(0.2, 0.3), None)
    b.write(HeadCommand(-0.4, 0.2), None)
    wait_until(lambda: robot.velocity()[0] > 0 and camera.rates_radps()[0] < 0, 0.5, "both move")
    b.stop(None)
    took = wait_until(lambda: robot.setpoint() == (0.0, 0.0) and camera.rates_radps() == (0.0, 0.0), 0.2,
                      "both stop")
    LOG.info("stop reached both devices in %.3f s", took)


def test_close_leaves_the_robot_stopped_with_motors_disabled(rig):
    robot, camera, backend = rig
    b = backend()
    b.write(BaseCommand(0.2, 0.0), None)
    b.write(HeadCommand(0.3, 0.0), None)
    wait_until(lambda: robot.velocity()[0] > 0 and camera.rates_radps()[0] > 0, 0.5, "both move")
    start = time.monotonic()
    b.close()
    assert time.monotonic() - start < 1.0
    assert camera.rates_radps() == (0.0, 0.0) and not robot.motors_enabled
    wait_until(lambda: robot.state == PioneerEmulator.NOCONN, 0.3, "the ARCOS session is closed")
    cmds = list(robot.commands_applied)
    stop_at = max(i for i, c in enumerate(cmds) if c == (arcos.VEL, 0))
    motors_off = cmds.index((arcos.ENABLE, 0))
    assert stop_at < motors_off and (arcos.CLOSE, None) in cmds[motors_off:]  # (2, None) is also SYNC2
    assert robot.setpoint() == robot.velocity() == (0.0, 0.0)
    assert "closed" in raises_runtime_error(lambda: b.write(BaseCommand(0.1, 0.0), None))
    b.close()  # a second close is harmless


def test_corrupted_sips_are_counted_and_never_make_odometry_jump(rig):
    robot, camera, backend = rig
    b = backend()
    b.write(BaseCommand(0.2, 0.0), None)
    wait_until(lambda: b.read().v > 0.1, 0.5, "the robot drives")
    robot.corrupt_next(3)  # XPOS high byte flipped: a 3.4 m jump if it were believed
    xs = []
    while len(xs) < 8:
        sips = b.faults()["base_sips"]
        wait_until(lambda: b.faults()["base_sips"] > sips, 0.5, "the next good SIP")
        xs.append(b.read().x)
        assert xs[-1] <= robot.true_pose()[0] + HALF_UNIT_M  # never ahead of the robot
    f = b.faults()
    assert f["base_bad_checksum"] == 3 and f["base_link"] == "ok"
    # Three lost SIPs in a row leave at most a 0.08 m step at 0.2 m/s.
    assert all(0.0 < b2 - a < 0.1 for a, b2 in zip(xs, xs[1:])), xs
    robot.truncate_next(1)
    robot.inject_garbage(b"\x00\x11\x22")
    wait_until(lambda: b.faults()["base_truncated"] == 1, 0.5, "a truncated SIP is counted")
    assert b.faults()["base_garbage_bytes"] >= 3
    camera.corrupt_next(1)  # the next position answer: a byte with bit 7 set inside it
    wait_until(lambda: b.faults()["head_timeouts"] == 1, 1.0, "the lost answer is a timeout")
    f = b.faults()
    assert f["head_truncated"] + f["head_malformed"] >= 1 and f["head_link"] == "ok"


def test_unreachable_devices_fail_clearly_naming_the_port(rig, tmp_path):
    robot, camera, backend = rig
    missing = str(tmp_path / "no_such_tty")
    with pytest.raises(RuntimeError, match=f"cannot open the Pioneer base serial port {missing}"):
        backend(**{"base.port": missing})
    robot.set_silent(True)
    start = time.monotonic()
    with pytest.raises(RuntimeError, match=f"Pioneer base on {robot.slave_path}: handshake failed: no SYNC0 echo"):
        backend()
    assert time.monotonic() - start < 3 * SERIAL_TIMEOUT + 0.3
    robot.set_silent(False)
    camera.set_silent(True)
    with pytest.raises(RuntimeError, match=f"EVI head on {camera.slave_path}: handshake failed: .*AddressSet"):
        backend()
    # The base it had already opened is left disabled and closed.
    assert not robot.motors_enabled
    wait_until(lambda: robot.state == PioneerEmulator.NOCONN, 0.3, "the base session is closed")
    with pytest.raises(ValueError, match="serial_timeout"):
        backend(serial_timeout=0.0)
    with pytest.raises(ValueError, match="head.horizon"):
        backend(**{"head.horizon": 0.05})  # renewed every third of it: faster than the I/O loop runs


def test_a_robot_that_falls_silent_is_reported_then_reconnected_stopped(rig):
    robot, camera, backend = rig
    b = backend()
    b.write(BaseCommand(0.2, 0.0), None)
    wait_until(lambda: robot.velocity()[0] > 0, 0.5, "the robot drives")
    robot.set_silent(True)
    errors = []
    took = wait_until(lambda: errors.append(raises_runtime_error(lambda: b.write(BaseCommand(0.2, 0.0), None))) or errors[-1],
                      2.0, "send_base reports the lost link")
    assert 1.0 <= took <= 1.4, took
    assert robot.slave_path in errors[-1] and "no SIP for" in errors[-1]
    f = b.faults()
    assert f["base_link"] == errors[-1] and f["base_sip_timeouts"] == 1
    assert "base link" in raises_runtime_error(lambda: b.stop(None))
    # The robot still hears: the backend told it to stop when it lost the link.
    wait_until(lambda: robot.setpoint() == (0.0, 0.0), 0.2, "the robot is told to stop")
    robot.set_silent(False)
    wait_until(lambda: raises_runtime_error(lambda: b.write(BaseCommand(0.0, 0.0), None)) is None, 3.0, "the link is back")
    f = b.faults()
    assert f["base_reconnects"] == 1 and f["base_link"] == "ok"
    assert robot.motors_enabled and robot.setpoint() == (0.0, 0.0)  # resumed stopped
    assert b.read().x == pytest.approx(robot.true_pose()[0], abs=HALF_UNIT_M)  # odometry carried on
    b.write(BaseCommand(0.2, 0.0), None)
    wait_until(lambda: robot.velocity()[0] > 0, 0.5, "a fresh command drives again")


def test_a_silent_head_is_reported_while_the_base_carries_on(rig):
    robot, camera, backend = rig
    b = backend()
    camera.set_silent(True)
    took = wait_until(lambda: raises_runtime_error(lambda: b.write(HeadCommand(0.0, 0.0), None)) is not None,
                      1.5, "send_head reports the lost head")
    error = raises_runtime_error(lambda: b.write(HeadCommand(0.0, 0.0), None))
    assert camera.slave_path in error and "3 VISCA timeouts in a row" in error
    assert took <= 3 * SERIAL_TIMEOUT + 0.4
    assert b.faults()["head_timeouts"] >= 3 and b.faults()["base_link"] == "ok"
    b.write(BaseCommand(0.1, 0.0), None)
    wait_until(lambda: robot.setpoint()[0] == pytest.approx(0.1), 0.5, "the base still takes commands")
    camera.set_silent(False)
    wait_until(lambda: b.faults()["head_reconnects"] == 1, 3.0, "the head is back")
    b.write(HeadCommand(0.3, 0.0), None)
    wait_until(lambda: camera.rates_radps()[0] > 0, 0.3, "the head slews again")


# --------------------------------------------------------------------------- the driver node as a process


class Hand:
    """The test's node in the driver's domain: publishes a command at 10 Hz while one is set, keeps /odom."""

    def __init__(self) -> None:
        from vs_runtime.interfaces import Bool, JointState, Odometry, TwistStamped
        from vs_runtime.ros import Node, qos_profile_latched

        self.node = Node("test_pioneer_hand")
        self._twist, self._joints, self._bool = TwistStamped, JointState, Bool
        self.cmd_vel = self.node.create_publisher(TwistStamped, "/cmd_vel", 10)
        self.head = self.node.create_publisher(JointState, "/pan_tilt/cmd", 10)
        self.e_stop_pub = self.node.create_publisher(Bool, "/e_stop", qos_profile_latched)
        # A latched e_stop publisher states the e-stop from the start: the driver holds still until it hears
        # one that has matched (vs_drivers.command_guard.EStopStart).
        self.e_stop(False)
        self.odom: list[tuple[float, float]] = []
        self.joint_states = 0
        self.node.create_subscription(Odometry, "/odom", self._on_odom, 10)
        self.node.create_subscription(JointState, "/joint_states", self._on_joints, 10)
        self.command: tuple[float, float, float, float] | None = None  # v, w, pan rate, tilt rate
        self.age_s = 0.0  # how old the stamps of the commands are
        self.last_sent = 0.0
        self._next = 0.0

    def _on_odom(self, msg) -> None:
        self.odom.append((msg.pose.pose.position.x, msg.pose.pose.position.y))

    def _on_joints(self, msg) -> None:
        self.joint_states += 1

    def e_stop(self, value: bool) -> None:
        self.e_stop_pub.publish(self._bool(data=value))

    def _publish(self) -> None:
        from vs_runtime.ros import Duration

        v, w, pan, tilt = self.command
        stamp = (self.node.get_clock().now() - Duration(seconds=self.age_s)).to_msg()
        twist = self._twist()
        twist.header.stamp = stamp
        twist.twist.linear.x, twist.twist.angular.z = v, w
        self.cmd_vel.publish(twist)
        joints = self._joints(name=["pan", "tilt"], position=[], velocity=[pan, tilt], effort=[])
        joints.header.stamp = stamp
        self.head.publish(joints)
        self.last_sent = time.monotonic()

    def spin_until(self, predicate, timeout: float, what: str, invariant=None) -> float:
        """Spin (publishing) until ``predicate``; ``invariant`` is asserted all along. Returns the time taken."""
        from vs_runtime.ros import spin_once

        start = time.monotonic()
        while True:
            now = time.monotonic()
            if self.command is not None and now >= self._next:
                self._publish()
                self._next = now + 0.1
            if invariant is not None:
                assert invariant(), f"broken while waiting for: {what}"
            if predicate():
                return now - start
            if now - start > timeout:
                raise AssertionError(f"not within {timeout} s: {what}")
            spin_once(self.node, timeout_sec=0.01)

    def spin_for(self, seconds: float, invariant, what: str) -> None:
        end = time.monotonic() + seconds
        self.spin_until(lambda: time.monotonic() >= end, seconds + 1.0, what, invariant)


def test_driver_node_drives_the_emulated_robot_and_owns_safety(start_node):
    from vs_runtime.ros import init, try_shutdown

    robot, camera = PioneerEmulator().start(), EviEmulator().start()
    hand = None
    try:
        proc, watch = start_node(["run", "vs_drivers", "pioneer_driver", "--ros-args", "-p", "backend:=hardware",
                                  "-p", f"base.port:={robot.slave_path}", "-p", f"head.port:={camera.slave_path}",
                                  "-p", "watchdog_timeout:=0.5"], ready="backend hardware")
        init(args=[])
        hand = Hand()
        hand.spin_until(lambda: hand.odom and hand.joint_states, 15.0, "/odom and /joint_states from the driver")

        def setpoint_zero() -> bool:
            return robot.setpoint() == (0.0, 0.0) and camera.rates_radps() == (0.0, 0.0)

        def moving() -> bool:
            return robot.velocity()[0] > 0 and camera.rates_radps()[0] > 0

        # Commands at 10 Hz drive base and head; /odom follows the robot.
        hand.command = (0.2, 0.17, 0.3, 0.1)
        hand.spin_until(moving, 1.0, "the robot and the head move")
        hand.spin_until(lambda: robot.true_pose()[0] > 0.12, 2.0, "the robot covers some ground")
        assert hand.odom[-1] == pytest.approx(robot.true_pose()[:2], abs=0.25 * 0.2)  # at most ~0.25 s behind

        # No more commands: the driver's watchdog (0.5 s) stops both.
        hand.command = None
        last = hand.last_sent
        hand.spin_until(setpoint_zero, 1.0, "the watchdog stops base and head")
        stopped_after = time.monotonic() - last
        assert 0.45 <= stopped_after <= 0.7, stopped_after
        n = len(hand.odom)
        hand.spin_until(lambda: len(hand.odom) >= n + 6, 1.0, "/odom of the robot at rest")
        assert hand.odom[-1] == pytest.approx(robot.true_pose()[:2], abs=HALF_UNIT_M)

        # An emergency stop stops both at once and holds them while commands keep coming.
        hand.command = (0.2, 0.0, 0.3, 0.0)
        hand.spin_until(moving, 1.0, "moving again")
        hand.e_stop(True)
        e_stop_took = hand.spin_until(setpoint_zero, 0.3, "the emergency stop stops base and head")
        hand.spin_until(lambda: robot.velocity() == (0.0, 0.0), 0.2, "the drives halt")
        pose = robot.true_pose()
        hand.spin_for(1.0, lambda: setpoint_zero() and robot.true_pose() == pose, "held stopped under e_stop")

        # Released, fresh commands drive again.
        hand.e_stop(False)
        hand.spin_until(moving, 1.0, "fresh commands resume after the release")

        # Stale commands (stamped 2 s ago) are refused.
        hand.command = None
        hand.spin_until(setpoint_zero, 1.0, "the watchdog stops base and head again")
        hand.spin_until(lambda: robot.velocity() == (0.0, 0.0), 0.2, "the drives halt")
        pose = robot.true_pose()
        hand.command, hand.age_s = (0.2, 0.0, 0.3, 0.0), 2.0
        hand.spin_for(1.0, lambda: setpoint_zero() and robot.true_pose() == pose, "stale commands refused")
        hand.command = None

        assert proc.poll() is None, watch.text()  # nothing crashed
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=10) == 0, watch.text()
        log = watch.text()
        assert "refused command: cmd_vel is 2.0" in log  # refused as stale, not for another reason
        assert "Traceback" not in log and "backend:" not in log and "could not stop" not in log, log
        assert robot.setpoint() == robot.velocity() == (0.0, 0.0) and camera.rates_radps() == (0.0, 0.0)
        assert not robot.motors_enabled
        wait_until(lambda: robot.state == PioneerEmulator.NOCONN, 0.3, "the ARCOS session is closed")
        LOG.info("watchdog stop %.3f s after the last command, e_stop %.3f s", stopped_after, e_stop_took)
    finally:
        if hand is not None:
            hand.node.destroy_node()
        try_shutdown()
        robot.stop()
        camera.stop()


def pan_after_kill(start_node, runtime_env: dict | None = None, pan_rate: float = 0.17,
                   settle_s: float = 3.6) -> dict:
    """Pan the emulated head through the driver node, SIGKILL the driver mid-pan, follow the head.

    Returns, in the emulator's own time: the pan rate over 1 s before the kill, the drift of the
    pan after it and when the head last moved after it (within ``settle_s``; None if still moving).
    """
    from vs_runtime.ros import init, try_shutdown

    robot, camera = PioneerEmulator().start(), EviEmulator().start()
    hand = None
    try:
        if runtime_env:
            start_node.env.update(runtime_env)
        proc, watch = start_node(["run", "vs_drivers", "pioneer_driver", "--ros-args", "-p", "backend:=hardware",
                                  "-p", f"base.port:={robot.slave_path}", "-p", f"head.port:={camera.slave_path}"],
                                 ready="backend hardware")
        init(args=[])
        hand = Hand()
        hand.spin_until(lambda: hand.odom and hand.joint_states, 15.0, "/odom and /joint_states from the driver")
        hand.command = (0.0, 0.0, pan_rate, 0.0)
        hand.spin_until(lambda: camera.rates_radps()[0] > 0, 2.0, "the head pans")
        t0, pan0, _ = camera.clock_and_position_rad()
        hand.spin_until(lambda: camera.clock_s() >= t0 + 1.0, 10.0, "1 s of the emulator's time")
        t1, pan1, _ = camera.clock_and_position_rad()
        assert proc.poll() is None, watch.text()
        os.kill(proc.pid, signal.SIGKILL)  # mid-pan, no orderly exit
        killed_s, killed_pan, _ = camera.clock_and_position_rad()
        proc.wait(timeout=10)
        hand.command = None
        wait_until(lambda: camera.clock_s() >= killed_s + settle_s or camera.rates_radps() == (0.0, 0.0),
                   settle_s * 3 + 5.0, "the head stops, or the emulator's time runs out")
        still = camera.rates_radps() == (0.0, 0.0) and not camera.moving_to_target()
        return {"rate": (pan1 - pan0) / (t1 - t0), "drift": camera.position_rad()[0] - killed_pan,
                "moved_for": camera.moved_at_s() - killed_s if still else None, "tick": camera.tick_s}
    finally:
        if hand is not None:
            hand.node.destroy_node()
        try_shutdown()
        robot.stop()
        camera.stop()


def test_a_killed_driver_leaves_the_head_stopped_within_the_horizon(start_node):
    """The base stops on its own watchdog; the head, commanded a horizon ahead, stops by itself too."""
    got = pan_after_kill(start_node)
    code_rate = 3 * PAN_CODE  # 0.17 rad/s -> code 03h, 10 deg/s
    # While the driver ran, the head tracked the commanded rate as a drive does: at the code speed.
    assert got["rate"] == pytest.approx(code_rate, rel=0.02), got
    # After the kill it stopped within the horizon of the emulator's time, rate x horizon away at most.
    assert got["moved_for"] is not None and got["moved_for"] <= HEAD_HORIZON + 2 * got["tick"], got
    assert 0.0 <= got["drift"] <= code_rate * (HEAD_HORIZON + 2 * got["tick"]), got
    LOG.info("after SIGKILL the head moved %.3f s (emulator time), drift %.2f deg; rate before %.4f rad/s",
             got["moved_for"], math.degrees(got["drift"]), got["rate"])
