"""The I.Ca.Ro. torque driver: its UDP frames (vs_drivers.dspace_link), the board emulator, and the node as a
process against the emulator (backend hardware) and a fake simulator (backend sim)."""
from __future__ import annotations

import math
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


class HostileBoard:
    """A hand-made board on a UDP socket: it reads the link's command frames and answers the newest as the test
    says, good or hostile, so that each kind of bad reply comes when it would do harm."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)
        self.address = self.sock.getsockname()
        self.peer: tuple | None = None  # the link's address
        self.seq = 0
        self.last_good: bytes | None = None
        self.last_echo: int | None = None  # of the last good reply
        self.received: dict[int, float] = {}  # seq of each command frame -> when it came

    def _read(self, data: bytes, sender: tuple) -> dl.Command:
        command = dl.decode_command(data)
        self.received[command.seq], self.peer = time.monotonic(), sender
        return command

    def command(self) -> dl.Command:
        """The newest command frame (waited for): a board answering the queued ones would answer late."""
        command = self._read(*self.sock.recvfrom(256))
        self.sock.setblocking(False)
        try:
            while True:
                command = self._read(*self.sock.recvfrom(256))
        except BlockingIOError:
            pass
        finally:
            self.sock.settimeout(2.0)
        return command

    def reply(self, echo: int, position=Q0, status: int = 0) -> bytes:
        self.seq = (self.seq + 1) % dl.SEQ_MODULO
        return dl.encode_reply(self.seq, echo, position, np.zeros(3), np.zeros(3), status)

    def good(self, command: dl.Command) -> bytes:
        self.last_good = self.reply(command.seq, status=dl.BRAKED if command.brake else 0)
        self.last_echo = command.seq
        return self.last_good

    def close(self) -> None:
        self.sock.close()


def test_the_link_refuses_every_hostile_reply_brakes_while_they_last_and_recovers_on_good_ones():
    """Replies cut short or too long, of a bad CRC or header, with NaN state under a valid CRC, echoing a command
    never sent, replayed, reordered, stale, or good but from another address: none is taken (the state they carry
    never shows), each is counted by its reason; while only they come, the link brakes (zero torque, brakes on)
    and forgets its set point, though renewed all along; good replies restore the state, a fresh set point the
    torque."""
    marked = np.array([0.5, 0.5, 0.5])  # where a hostile reply says the carriages are: must never show
    board = HostileBoard()
    link = dl.BoardLink(*board.address, rate_hz=LINK_RATE, timeout_s=SILENCE, hold_after_s=10.0,
                        max_age_s=REPLY_AGE)
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    frames: list[dl.Command] = []

    def answer(frame_for) -> None:
        """One command frame, answered with ``frame_for(command)`` (None: no reply)."""
        state = link.state()
        assert state is None or np.allclose(state.position, Q0, atol=1e-6), f"a hostile reply was taken: {state}"
        frames.append(board.command())
        frame = frame_for(frames[-1])
        if frame is not None:
            board.sock.sendto(frame, board.peer)

    def until(predicate, frame_for, what: str, limit: int = 1000) -> None:
        for _ in range(limit):
            answer(frame_for)
            if predicate():
                return
        raise AssertionError(f"not within {limit} frames: {what}; counts {link.counts()}, {link.last_error!r}")

    def sealed(body: bytes) -> bytes:
        return body + struct.pack("!I", zlib.crc32(body))

    def moving() -> bool:
        return not frames[-1].brake and np.array_equal(frames[-1].torque, lift)

    hostile = {
        "short": lambda c: board.reply(c.seq, marked)[:-1],
        "long": lambda c: board.reply(c.seq, marked) + b"\0",
        "bad_crc": lambda c: (lambda f: f[:-1] + bytes([f[-1] ^ 0x01]))(board.reply(c.seq, marked)),
        "bad_header": lambda c: (lambda f: f[:2] + bytes([2]) + f[3:])(board.reply(c.seq, marked)),  # version 2
        "bad_values": lambda c: sealed(struct.pack("!2sBBII3f3f3fB", b"DS", 1, 2, 1, c.seq, math.nan, 0.5, 0.5,
                                                   *[0.0] * 6, 0)),
        "unknown_echo": lambda c: board.reply((c.seq + 1000) % dl.SEQ_MODULO, marked),
        # behind the last reply taken (one behind the newest command but ahead of it is a late reply, and fresh)
        "reordered": lambda c: board.reply((board.last_echo - 3) % dl.SEQ_MODULO, marked),
        "repeated": lambda c: board.last_good,  # the last good reply again: a replay
    }
    lift = GRAVITY + [0.0, 0.0, 20.0]
    try:
        until(lambda: link.state() is not None, board.good, "the link takes good replies")
        link.set_torque(lift)
        until(moving, board.good, "frames carry the torque")
        # each kind between good replies: refused with its reason, and the link stays up
        for reason, frame_for in hostile.items():
            before = link.counts()[reason]
            for _ in range(5):
                answer(frame_for)
                answer(board.good)
            wait_until(lambda: link.counts()[reason] >= before + 5, 2.0, f"5 replies refused as {reason}")
            assert link.last_error.startswith("reply refused"), link.last_error
        assert link.counts()["silences"] == 0 and moving(), (link.counts(), frames[-1])
        # stale: the reply to a command sent longer than max_age ago, though newer than the last taken
        old = (frames[-1].seq + 1) % dl.SEQ_MODULO
        until(lambda: old in board.received and time.monotonic() - board.received[old] > 1.5 * REPLY_AGE,
              lambda c: None, "a command grows old unanswered")
        before = link.counts()["stale"]
        answer(lambda c: board.reply(old, marked))
        wait_until(lambda: link.counts()["stale"] == before + 1, 2.0, "the late reply counts as stale")
        until(lambda: link.state() is not None, board.good, "good replies again")
        # hostile replies only, every kind in turn, each with a good one from another address: silent, braked
        kinds = list(hostile.values())
        silences = link.counts()["silences"]
        refused = {reason: link.counts()[reason] for reason in hostile}

        def hostile_only(c):
            link.set_torque(lift)
            stranger.sendto(board.reply(c.seq), board.peer)  # the socket is the board's only: never taken
            return kinds[len(frames) % len(kinds)](c)

        until(lambda: link.state() is None and frames[-1].brake and not np.any(frames[-1].torque), hostile_only,
              "only hostile replies: silent and braked")
        # counted as a silence, and every hostile reply as refused for its reason (last_error is whichever came
        # last: the silence, or the refusal of a reply after it)
        counts = link.counts()
        assert counts["silences"] > silences, counts
        assert all(counts[reason] > refused[reason] for reason in hostile), (refused, counts)
        until(lambda: link.state() is not None, board.good, "good replies again: the state is back")
        for _ in range(10):
            answer(board.good)
            assert frames[-1].brake and not np.any(frames[-1].torque), "moving on the set point from before"
        link.set_torque(lift)
        until(moving, board.good, "a fresh set point moves again")
    finally:
        link.close()
        board.close()
        stranger.close()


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
        # (the board's own watchdog may brake first, on a loaded machine: what counts is the driver's zero torque)
        hand.spin_until(lambda: board.snapshot().braked and not np.any(board.snapshot().q_dot)
                        and not np.any(board.commands()[-1].torque), 2.0, "the driver's zero torque, braked to a stop")
        # On a loaded machine the driver's executor may wake with its watchdog timer due and fresh commands of
        # the stream above still queued: it brakes, then takes them (they are younger than max_command_age).
        # Commands from one writer arrive in order, so once a stale one is refused none of those is left.
        stale = lambda: hand.effort(GRAVITY, age_s=5.0)  # noqa: E731
        refused = hand.count("refused")
        hand.spin_until(lambda: hand.count("refused") > refused and "s old" in hand.counts["last_error"], 3.0,
                        "a stale command is refused", every=stale)
        refused = hand.count("refused")
        hand.spin_until(lambda: hand.count("refused") > refused, 3.0, "stale commands keep being refused",
                        invariant=lambda: board.snapshot().braked, every=stale)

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
