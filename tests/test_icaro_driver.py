"""The I.Ca.Ro. torque driver: its UDP frames (vs_drivers.dspace_link), the board emulator, and the node as a
process against the emulator (backend hardware) and a fake simulator (backend sim)."""
from __future__ import annotations

import random
import socket
import struct
import subprocess
import time
import zlib

import numpy as np
import pytest

from graph_helpers import (OutputWatcher, close_hand_and_process, spin_until, stop_node_process, vs_command,
                           wait_until)
from vs_control.icaro import JOINT_NAMES, IcaroRobot
from vs_drivers import dspace_link as dl
from vs_drivers.dspace_emulator import BoardEmulator

ROBOT = IcaroRobot(np.array([[0.816496581, 0.0, 0.577350269], [-0.40824829, 0.707106781, 0.577350269],
                             [-0.40824829, -0.707106781, 0.577350269]]), [0.0] * 3, [0.6] * 3, 12.0, [6.0] * 3,
                   [40.0] * 3, [600.0] * 3)  # config/icaro.yaml's
Q0 = np.array([0.3, 0.3, 0.3])
# what holds the platform still, as a float32 (the frames carry those): torques compare exactly
GRAVITY = ROBOT.gravity().astype(np.float32).astype(float)
# Rates and time-outs of a loaded 2-core test machine, not of a real-time host
BOARD_RATE, LINK_RATE = 500.0, 200.0
REPLY_AGE, SILENCE = 0.2, 0.5
START_TIMEOUT = 30.0


# --------------------------------------------------------------------------- frames


def test_frames_round_trip_and_every_damage_is_refused_with_its_reason():
    tau = np.array([101.5, -600.0, 3.25])
    for brake, valve in ((False, None), (True, True), (False, False)):
        frame = dl.encode_command(2**32 - 1, tau, brake, valve)
        assert len(frame) == dl.COMMAND_SIZE == 25
        c = dl.decode_command(frame)
        assert (c.seq, c.brake, c.valve) == (2**32 - 1, brake, valve) and np.array_equal(c.torque, tau)
    reply = dl.encode_reply(7, 2**32 - 1, [0.1, 0.2, 0.3], [-0.01, 0.0, 0.02], tau, dl.BRAKED | dl.VALVE_CLOSED)
    assert len(reply) == dl.REPLY_SIZE == 53
    r = dl.decode_reply(reply)
    assert (r.seq, r.echo, r.braked, r.valve_closed) == (7, 2**32 - 1, True, True)
    assert np.allclose(r.position, [0.1, 0.2, 0.3], atol=1e-7) and np.array_equal(r.applied, tau)
    assert zlib.crc32(b"123456789") == 0xCBF43926  # the CRC the module docstring names
    frame = dl.encode_command(5, tau, False, True)
    for decode, good in ((dl.decode_command, frame), (dl.decode_reply, reply)):
        for i in range(len(good)):  # every byte damaged: never taken
            bad = bytearray(good)
            bad[i] ^= 0x10
            with pytest.raises(dl.FrameError) as err:
                decode(bytes(bad))
            assert err.value.reason == ("bad_header" if i < 4 else "bad_crc"), i
        for n in range(len(good)):
            with pytest.raises(dl.FrameError, match="bytes") as err:
                decode(good[:n])
            assert err.value.reason == "short"
        with pytest.raises(dl.FrameError) as err:
            decode(good + b"\0")
        assert err.value.reason == "long"
    # content a valid CRC cannot excuse
    body = struct.pack("!2sBBI3fB", b"DS", 1, 1, 9, float("nan"), 0.0, 0.0, 0)
    for body in (body, struct.pack("!2sBBI3fB", b"DS", 1, 1, 9, 0.0, 0.0, 0.0, 0x02),
                 struct.pack("!2sBBI3fB", b"DS", 1, 1, 9, 0.0, 0.0, 0.0, 0x80)):
        with pytest.raises(dl.FrameError) as err:
            dl.decode_command(body + struct.pack("!I", zlib.crc32(body)))
        assert err.value.reason == "bad_values"
    with pytest.raises(ValueError):
        dl.encode_command(1, [1e39, 0.0, 0.0], False, None)  # beyond a float32
    # sequence: forward across the wrap, refused equal or behind
    assert dl.order_problem(0, 2**32 - 1, "command") is None and dl.order_problem(3, None, "command") is None
    assert dl.order_problem(5, 5, "command").reason == "repeated"
    assert dl.order_problem(2**32 - 2, 3, "command").reason == "reordered"


def test_fuzzed_bytes_never_raise_out_of_the_decoders():
    rng = random.Random(8)
    good = [dl.encode_command(11, [1.0, 2.0, 3.0], True, False), dl.encode_reply(3, 11, [0.1] * 3, [0.0] * 3,
                                                                                 [0.0] * 3, 0)]
    refused = 0
    for _ in range(4000):
        base = bytearray(rng.choice(good))
        kind = rng.randrange(3)
        if kind == 0:
            data = bytes(rng.getrandbits(8) for _ in range(rng.randrange(80)))
        else:
            for _ in range(rng.randrange(1, 6)):
                base[rng.randrange(len(base))] = rng.getrandbits(8)
            if kind == 2:  # a valid CRC over the mutated body: the content checks must hold alone
                base[-4:] = struct.pack("!I", zlib.crc32(bytes(base[:-4])))
            data = bytes(base)
        for decode in (dl.decode_command, dl.decode_reply):
            try:
                decode(data)
            except dl.FrameError as exc:
                assert exc.reason in dl.FRAME_REASONS
                refused += 1
    assert refused > 4000


# --------------------------------------------------------------------------- link and emulator


def test_the_board_refuses_damaged_reordered_and_sessionless_frames_and_brakes_when_they_stop():
    with BoardEmulator(ROBOT, Q0, rate_hz=BOARD_RATE, watchdog_s=0.1) as board, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        counts = board.counts

        def send(frame: bytes, counter: str) -> None:
            before = counts()[counter]
            sock.sendto(frame, board.address)
            wait_until(lambda: counts()[counter] == before + 1, 2.0, f"the board counts {counter}")

        lift = GRAVITY + [30.0, 0.0, 0.0]
        send(dl.encode_command(10, lift, False, None), "no_session")  # a session starts braked
        assert board.snapshot().braked
        send(dl.encode_command(10, np.zeros(3), True, None), "applied")
        send(dl.encode_command(11, lift, False, True), "applied")
        wait_until(lambda: np.array_equal(board.snapshot().applied, lift), 1.0, "the torque is applied")
        assert board.snapshot().valve  # valve closed
        for frame, reason in ((dl.encode_command(11, -lift, False, False), "repeated"),
                              (dl.encode_command(4, -lift, False, False), "reordered"),
                              (dl.encode_command(12, -lift, False, False)[:-1], "short"),
                              (bytes([*dl.encode_command(12, -lift, False, False)[:-1], 0]), "bad_crc")):
            send(frame, reason)
        now = board.snapshot()
        assert np.array_equal(now.applied, lift) and not now.braked and now.valve
        # frames stop: the watchdog brakes, the carriages stop, the valve stays closed
        wait_until(lambda: counts()["watchdog_trips"] == 1, 1.0, "the board's watchdog trips")
        wait_until(lambda: not np.any(board.snapshot().q_dot), 0.5, "the carriages stop")
        held = board.snapshot()
        assert held.braked and held.valve and not np.any(held.applied)
        send(dl.encode_command(12, lift, False, None), "no_session")  # the old session's next frame, too late
        assert np.array_equal(board.snapshot().q, held.q)


def test_the_link_takes_only_fresh_replies_and_brakes_on_a_silent_board():
    with BoardEmulator(ROBOT, Q0, rate_hz=BOARD_RATE) as board:
        link = dl.BoardLink(*board.address, rate_hz=LINK_RATE, timeout_s=SILENCE, hold_after_s=1.0,
                            max_age_s=REPLY_AGE)
        try:
            wait_until(lambda: link.state() is not None, 2.0, "the board answers")
            assert link.state().braked and np.array_equal(board.snapshot().q, Q0)  # held where it is
            lift = GRAVITY + [0.0, 0.0, 20.0]
            link.set_torque(lift)
            wait_until(lambda: np.array_equal(link.state().applied, lift) and not link.state().braked, 1.0,
                       "the board applies the torque")
            for fault, reason in (("corrupt", "bad_crc"), ("truncate", "short"), ("repeat", "repeated"),
                                  ("reorder", "reordered")):
                before = link.counts()[reason]
                board.inject(fault)
                wait_until(lambda: link.counts()[reason] == before + 1, 2.0, f"a {fault} reply counts as {reason}")
                link.set_torque(lift)
            assert link.counts()["silences"] == 0
            # replies late (0.4 s, in order): stale, so the link holds and brakes on its own
            board.set_reply_delay(0.4)
            wait_until(lambda: link.counts()["stale"] > 0 and link.state() is None, 2.0, "late replies are stale")
            wait_until(lambda: board.snapshot().braked and not np.any(board.snapshot().q_dot), 1.0, "braked to a stop")
            assert link.counts()["silences"] == 1
            board.set_reply_delay(0.0)
            wait_until(lambda: link.state() is not None, 2.0, "the board answers in time again")
            replies = link.counts()["replies"]
            wait_until(lambda: link.counts()["replies"] >= replies + 5, 2.0, "five replies more")
            assert board.snapshot().braked  # no torque without a fresh set point
            link.set_torque(lift)
            wait_until(lambda: not board.snapshot().braked, 1.0, "a fresh set point releases the brakes")
            board.set_silent(True)  # commands still arrive, replies do not
            wait_until(lambda: link.state() is None and board.snapshot().braked, 2.0, "a silent board: braked")
            assert link.counts()["silences"] == 2
            board.set_silent(False)
        finally:
            link.close()
        assert board.snapshot().braked


# --------------------------------------------------------------------------- the node


class Hand:
    """The test's node in the driver's namespace: effort_cmd, gripper/cmd and e_stop out, what the driver says in."""

    def __init__(self, namespace: str, name: str) -> None:
        from vs_runtime.interfaces import Bool, DiagnosticArray, JointState
        from vs_runtime.ros import Node, qos_profile_latched

        self.node = Node(name)
        self._joint_state, self._bool = JointState, Bool
        self.effort_pub = self.node.create_publisher(JointState, f"{namespace}/effort_cmd", 10)
        self.gripper_pub = self.node.create_publisher(Bool, f"{namespace}/gripper/cmd", 10)
        self.e_stop_pub = self.node.create_publisher(Bool, f"{namespace}/e_stop", qos_profile_latched)
        self.e_stop_pub.publish(Bool(data=False))  # released at once, as a supervisor would
        self.joints: JointState | None = None
        self.gripper: bool | None = None
        self.counts: dict[str, str] = {}
        self.message = ""
        self.node.create_subscription(JointState, f"{namespace}/joint_states", self._on_joints, 10)
        self.node.create_subscription(Bool, f"{namespace}/gripper/state", self._on_gripper, qos_profile_latched)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)

    def _on_joints(self, msg) -> None:
        self.joints = msg

    def _on_gripper(self, msg) -> None:
        self.gripper = bool(msg.data)

    def _on_diagnostics(self, msg) -> None:
        for s in msg.status:
            if s.name.startswith("icaro_driver"):
                self.counts, self.message = {kv.key: kv.value for kv in s.values}, s.message

    def count(self, key: str) -> int:
        return int(self.counts.get(key, -1))

    def effort(self, values, age_s: float = 0.0, names=JOINT_NAMES, stamp=None) -> None:
        from vs_runtime.ros import Duration

        msg = self._joint_state(name=list(names), position=[], velocity=[], effort=[float(v) for v in values])
        msg.header.stamp = (stamp or self.node.get_clock().now() - Duration(seconds=age_s)).to_msg()
        self.effort_pub.publish(msg)

    def grip(self, closed: bool) -> None:
        self.gripper_pub.publish(self._bool(data=closed))

    def e_stop(self, value: bool) -> None:
        self.e_stop_pub.publish(self._bool(data=value))

    def spin_until(self, predicate, timeout: float, what: str, invariant=None, every=None) -> float:
        return spin_until(self.node, predicate, timeout, what, invariant, every,
                          context=lambda: f"driver counts {self.counts}", period=0.005)


def start_driver(env: dict, namespace: str, *params: str) -> tuple[subprocess.Popen, OutputWatcher]:
    args = ["--ros-args", "-r", f"__ns:={namespace}", "-p", "use_sim_time:=false"]
    for p in params:
        args += ["-p", p]
    proc = subprocess.Popen(vs_command("run", "vs_drivers", "icaro_driver", *args), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, env=env)
    watch = OutputWatcher(proc)
    assert watch.wait_for(lambda line: "backend " in line, START_TIMEOUT), watch.text()
    return proc, watch


def test_driver_saturates_brakes_on_watchdog_and_e_stop_and_guards_the_gripper_over_udp(joined_domain):
    board = BoardEmulator(ROBOT, Q0, rate_hz=BOARD_RATE).start()
    host, port = board.address
    proc, watch = start_driver(joined_domain, "/icaro", "backend:=hardware", f"board.host:={host}", f"board.port:={port}",
                               f"board.rate:={LINK_RATE}", f"board.max_reply_age:={REPLY_AGE}",
                               f"backend_timeout:={SILENCE}", "max_command_age:=2.0")
    hand = None
    try:
        hand = Hand("/icaro", "test_icaro_hand")
        hand.spin_until(lambda: hand.joints is not None and hand.counts, 15.0, "joint_states and /diagnostics")
        assert list(hand.joints.name) == list(JOINT_NAMES)
        assert np.allclose(hand.joints.position, Q0, atol=1e-6) and board.snapshot().braked  # braked before a command

        # per-carriage saturation, names in any order
        asked = [900.0, -2000.0, GRAVITY[2]]
        order = [2, 0, 1]
        stream = lambda: hand.effort([asked[i] for i in order], names=[JOINT_NAMES[i] for i in order])  # noqa: E731
        saturated = [600.0, -600.0, GRAVITY[2]]
        hand.spin_until(lambda: not board.snapshot().braked and np.array_equal(board.snapshot().applied, saturated),
                        5.0, "the board applies the saturated torque", every=stream)
        assert all(np.all(np.abs(c.torque) <= 600.0) for c in board.commands())
        hand.spin_until(lambda: hand.count("clamped") > 0, 3.0, "/diagnostics counts the saturation", every=stream)

        # the watchdog: commands stop, zero torque and brakes
        hand.spin_until(lambda: board.snapshot().braked and not np.any(board.snapshot().q_dot), 2.0, "braked to a stop")
        assert not np.any(board.commands()[-1].torque)
        refused = hand.count("refused")
        hand.spin_until(lambda: hand.count("refused") > refused and "s old" in hand.counts["last_error"], 3.0,
                        "a stale command is refused", invariant=lambda: board.snapshot().braked,
                        every=lambda: hand.effort(GRAVITY, age_s=5.0))

        # the gripper closes, reported by the board
        hand.spin_until(lambda: hand.gripper is True and board.snapshot().valve, 3.0, "the gripper closes",
                        every=lambda: hand.grip(True))

        # e_stop: braked while commands keep coming, the gripper refused and kept closed
        hold = lambda: hand.effort(GRAVITY + [0.0, 0.0, 50.0])  # noqa: E731
        hand.spin_until(lambda: not board.snapshot().braked, 2.0, "moving again", every=hold)
        hand.e_stop(True)
        hand.spin_until(lambda: board.snapshot().braked, 1.0, "the e-stop brakes", every=hold)
        refused = hand.count("gripper_refused")
        hand.grip(False)
        hand.spin_until(lambda: hand.count("gripper_refused") > refused, 3.0, "the gripper is refused",
                        invariant=lambda: board.snapshot().braked and board.snapshot().valve, every=hold)
        # after the release, a command sent under the e-stop (stamped before the release) does not move it
        released = hand.node.get_clock().now()
        late = lambda: hand.effort(GRAVITY, stamp=released)  # noqa: E731
        hand.e_stop(False)
        hand.spin_until(lambda: hand.message == "stopped: no fresh command", 3.0, "the release is taken",
                        invariant=lambda: board.snapshot().braked, every=late)
        refused = hand.count("refused")
        hand.spin_until(lambda: hand.count("refused") > refused and "before the emergency" in hand.counts["last_error"],
                        3.0, "refused after the release", invariant=lambda: board.snapshot().braked, every=late)
        hand.spin_until(lambda: not board.snapshot().braked, 2.0, "a fresh command moves it", every=hold)

        # a silent board: the driver holds, and says so
        board.set_silent(True)
        hand.spin_until(lambda: board.snapshot().braked and "board has not answered" in hand.counts["last_error"],
                        5.0, "a silent board is braked", every=hold)
        board.set_silent(False)
        hand.spin_until(lambda: not board.snapshot().braked, 3.0, "it answers again: fresh commands move it",
                        every=hold)
        stop_node_process(proc, watch)
        assert board.snapshot().braked  # the exit brakes
    finally:
        close_hand_and_process(hand, proc)
        board.stop()


class FakeSim:
    """sim/joint_effort, sim/brakes, sim/gripper in; sim/joint_states out at 100 Hz of wall time."""

    def __init__(self, hand: Hand, namespace: str) -> None:
        from vs_runtime.interfaces import Bool, JointState
        from vs_runtime.ros import qos_profile_latched

        node = hand.node
        self._msg = JointState
        self.q = Q0.copy()
        self.efforts: list[list[float]] = []
        self.brakes: list[bool] = []
        self.gripper: list[bool] = []
        self._pub = node.create_publisher(JointState, f"{namespace}/sim/joint_states", 10)
        node.create_subscription(JointState, f"{namespace}/sim/joint_effort",
                                 lambda m: self.efforts.append(list(m.effort)), 100)
        node.create_subscription(Bool, f"{namespace}/sim/brakes", lambda m: self.brakes.append(m.data),
                                 qos_profile_latched)
        node.create_subscription(Bool, f"{namespace}/sim/gripper", lambda m: self.gripper.append(m.data),
                                 qos_profile_latched)
        node.create_timer(0.01, self._publish)

    def _publish(self) -> None:
        self._pub.publish(self._msg(name=list(JOINT_NAMES), position=self.q.tolist(), velocity=[0.0] * 3,
                                    effort=[0.0] * 3))


def test_sim_backend_drives_a_fake_sim(joined_domain):
    proc, watch = start_driver(joined_domain, "/icarosim", "backend:=sim")
    hand = None
    try:
        hand = Hand("/icarosim", "test_icaro_sim_hand")
        sim = FakeSim(hand, "/icarosim")
        hand.spin_until(lambda: hand.joints is not None and sim.brakes == [True], 15.0,
                        "joint_states relayed, the brakes on before any command")
        sim.q = Q0 + 0.01
        hand.spin_until(lambda: np.allclose(hand.joints.position, sim.q), 2.0, "joint_states follow the sim")
        stream = lambda: hand.effort([700.0, -10.0, 20.0])  # noqa: E731
        hand.spin_until(lambda: sim.brakes[-1] is False and sim.efforts and sim.efforts[-1] == [600.0, -10.0, 20.0],
                        3.0, "saturated efforts with the brakes released", every=stream)
        hand.spin_until(lambda: sim.brakes[-1] is True, 2.0, "the watchdog brakes")
        hand.spin_until(lambda: sim.efforts[-1] == [0.0] * 3, 1.0, "and zeroes the efforts")
        hand.spin_until(lambda: sim.gripper and sim.gripper[-1] is True, 3.0, "the gripper closes",
                        every=lambda: hand.grip(True))
        stop_node_process(proc, watch)
        assert sim.brakes[-1] is True
    finally:
        close_hand_and_process(hand, proc)
