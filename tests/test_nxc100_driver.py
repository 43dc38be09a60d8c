"""The NXC-100 driver node as a process: against the HSES emulator (backend hardware) and a fake sim (backend sim).

The emulated cabinet moves at the HP3JC's joint maxima scaled by the commanded percentage, so moves
take real time and goals pile up while one runs, as on the seed's non-reactive controller.
"""
from __future__ import annotations

import logging
import math
import subprocess
import time

import numpy as np
import pytest

from graph_helpers import (OutputWatcher, close_hand_and_process, spin_for, spin_until, stop_node_process,
                           vs_command, wait_until)
from vs_control.hp3jc import Hp3jc, UnreachableError
from vs_drivers import hses
from vs_drivers.hses_emulator import HsesEmulator
from vs_drivers.nxc100_backends import JOINT_NAMES

LOG = logging.getLogger("test_nxc100_driver")
ARM = Hp3jc()
PPR = 1000.0 * 180.0 / math.pi  # seed, chapter 3: 1000 pulses per degree
SPEED_FRACTION = 0.2
SPEEDS = SPEED_FRACTION * ARM.qd_max  # rad/s, what the driver commands
MAX_QUEUE = 4
HSES_TIMEOUT = 0.1
HSES_RETRIES = 2
START_TIMEOUT = 30.0  # a cold start of a node process on a loaded 2-core machine


def pulses_of(xyz) -> np.ndarray:
    return hses.radians_to_pulses(ARM.ikine(xyz), [PPR] * 6)


def move_time(q_from, q_to) -> float:
    """Duration (s) of a joint-interpolated move at the driver's speeds."""
    return float(np.max(np.abs(np.asarray(q_to) - np.asarray(q_from)) / SPEEDS))


class RecordingEmulator(HsesEmulator):
    """The HSES emulator, also recording every pulse move it is sent: (pulses, accepted, added status)."""

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.moves: list[tuple[np.ndarray, bool, int]] = []

    def handle(self, datagram: bytes) -> bytes | None:
        answer = super().handle(datagram)
        request = hses.decode_request(datagram)  # the driver's datagrams are well formed
        if request.command == hses.CMD_MOVE_PULSE:
            reply = hses.decode_answer(answer)
            pulses = np.array(hses.decode_pulse_move(request.data).pulses[:6])
            self.moves.append((pulses, reply.status == hses.STATUS_NORMAL, reply.added_status))
        return answer

    def refusals(self) -> list[int]:
        return [added for _, ok, added in self.moves if not ok]


class Hand:
    """The test's node in one driver's namespace: publishes goals and e_stop, keeps what the driver says."""

    def __init__(self, namespace: str, name: str) -> None:
        from vs_runtime.interfaces import Bool, DiagnosticArray, DiagnosticStatus, JointState, PointStamped
        from vs_runtime.ros import Node, qos_profile_latched

        self.node = Node(name)
        self.ns = namespace
        self._point, self._bool = PointStamped, Bool
        self.goal_pub = self.node.create_publisher(PointStamped, f"{namespace}/goal", 10)
        self.e_stop_pub = self.node.create_publisher(Bool, f"{namespace}/e_stop", qos_profile_latched)
        # released at once, as a supervisor would: a driver that matches a latched e_stop writer waits for its value
        self.e_stop_pub.publish(Bool(data=False))
        self.statuses: list[tuple[int, str, dict]] = []
        self.diagnostics: list[tuple[int, str]] = []
        self.joints: np.ndarray | None = None
        self.node.create_subscription(DiagnosticStatus, f"{namespace}/move_status", self._on_status, 50)
        self.node.create_subscription(JointState, f"{namespace}/joint_states", self._on_joints, 10)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)

    @staticmethod
    def _level(status) -> int:
        level = status.level
        return level[0] if isinstance(level, bytes) else int(level)

    def _on_status(self, msg) -> None:
        self.statuses.append((self._level(msg), msg.message, {kv.key: kv.value for kv in msg.values}))

    def _on_joints(self, msg) -> None:
        pos = dict(zip(msg.name, msg.position))
        self.joints = np.array([pos[n] for n in JOINT_NAMES])

    def _on_diagnostics(self, msg) -> None:
        for s in msg.status:
            if s.name.startswith("nxc100_driver"):
                self.diagnostics.append((self._level(s), s.message))

    def goal(self, xyz, frame: str = "base_link", age_s: float = 0.0) -> None:
        from vs_runtime.ros import Duration

        msg = self._point()
        msg.header.stamp = (self.node.get_clock().now() - Duration(seconds=age_s)).to_msg()
        msg.header.frame_id = frame
        msg.point.x, msg.point.y, msg.point.z = (float(v) for v in xyz)
        self.goal_pub.publish(msg)

    def e_stop(self, value: bool) -> None:
        self.e_stop_pub.publish(self._bool(data=value))

    def last(self, key: str | None = None):
        if not self.statuses:
            return None
        level, message, values = self.statuses[-1]
        return (level, message) if key is None else values[key]

    def count(self, key: str) -> int:
        return int(self.statuses[-1][2][key]) if self.statuses else 0

    def spin_until(self, predicate, timeout: float, what: str, invariant=None, every=None) -> float:
        return spin_until(self.node, predicate, timeout, what, invariant, every, context=lambda: f"last move_status {self.last()}, counts {self.statuses[-1][2] if self.statuses else None}", period=0.005)

    def spin_for(self, seconds: float, what: str, invariant=None, every=None) -> None:
        spin_for(self.node, seconds, what, invariant, every, period=0.005)

    def at(self, goal, what: str) -> None:
        """joint_states put the end point within 1 mm of ``goal`` in 0.5 s: they and move_status are
        separate topics, so the last joint state may arrive after the status that reports the arrival."""
        self.spin_until(lambda: np.linalg.norm(ARM.fkine(self.joints)[:3, 3] - goal) < 1e-3, 0.5, what)

    def idle_after(self, moves_done: int, timeout: float, what: str) -> None:
        self.spin_until(lambda: self.last() == (0, "idle") and self.count("moves_done") >= moves_done
                        and self.count("queue_length") == 0, timeout, what)


def start_driver(env: dict, namespace: str, *params: str) -> tuple[subprocess.Popen, OutputWatcher]:
    args = ["--ros-args", "-r", f"__ns:={namespace}", "-p", f"speed_fraction:={SPEED_FRACTION}",
            "-p", f"queue.max_length:={MAX_QUEUE}"]
    for p in params:
        args += ["-p", p]
    proc = subprocess.Popen(vs_command("run", "vs_drivers", "nxc100_driver", *args),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env)
    return proc, OutputWatcher(proc)


@pytest.fixture(scope="module")
def cabinet(joined_domain):
    """(emulator, hand, driver process, its output) of the driver with backend:=hardware in /nxc100."""
    emulator = RecordingEmulator(max_pulse_rate=ARM.qd_max * PPR).start()
    host, port = emulator.address
    proc, watch = start_driver(joined_domain, "/nxc100", "backend:=hardware", f"hses.host:={host}", f"hses.port:={port}",
                               f"hses.timeout:={HSES_TIMEOUT}", f"hses.retries:={HSES_RETRIES}")
    hand = None
    try:
        assert watch.wait_for(lambda line: "backend hardware" in line, START_TIMEOUT), watch.text()
        hand = Hand("/nxc100", "test_nxc100_cabinet_hand")
        hand.spin_until(lambda: hand.last() == (0, "idle") and hand.joints is not None, 15.0, "the driver reports")
        yield emulator, hand, proc, watch
    finally:
        close_hand_and_process(hand, proc)
        emulator.stop()


# --------------------------------------------------------------------------- configuration


def test_default_workspace_holds_the_seeds_points_and_excludes_floor_and_column():
    from vs_drivers.nxc100_driver_node import DEFAULTS

    lo, hi = np.array(DEFAULTS["workspace.min"]), np.array(DEFAULTS["workspace.max"])
    q_table_3_2 = np.array([[0, 0, 0], [0, -0.5, 0.5], [0, 0.5, 0.5], [0, 0.5, 1], [0, 0.5, 1.25], [0, 0.25, 1.25],
                            [0, 0.75, 1.25], [0, 1, 1.25], [0.25, 1, 1.25], [-0.25, 1, 1.25], [-0.5, 1, 1.25],
                            [0.5, 1, 1.25], [0.25, 0.5, 0.5], [0.25, 0.5, 1], [0.25, 0.25, 1.25], [0.25, 0.75, 1.25],
                            [-0.25, 0.5, 0.5], [-0.25, 0.5, 1], [-0.25, 0.25, 1.25], [-0.25, 0.75, 1.25]])
    for q in q_table_3_2:
        p = ARM.fkine(np.r_[q, 0, 0, 0])[:3, 3]
        assert np.all((lo <= p) & (p <= hi)), f"Table 3.2 pose {q} puts the end point at {p}, outside the box"
    # The column (the S housing up to the L axis at z = d1) and the floor (133 mm below the base frame).
    for p in ([0, 0, 0.157], [0, 0, 0.0], [0.1, 0, 0.2], [0.3, 0, -0.133], [0.4, 0.2, 0.0]):
        assert np.any((np.array(p) < lo) | (np.array(p) > hi)), f"{p} is inside the workspace box"


# --------------------------------------------------------------------------- backend hardware


def test_a_move_whose_answer_is_lost_runs_once_and_is_not_an_error():
    from vs_drivers.nxc100_backends import HardwareBackend, JointMove
    from vs_drivers.nxc100_driver_node import DEFAULTS

    poll = 1.0  # a slow poll leaves a quiet second in which the next answer is the move's
    with RecordingEmulator(max_pulse_rate=ARM.qd_max * PPR) as emulator:
        host, port = emulator.address
        params = {**DEFAULTS, "hses.host": host, "hses.port": port, "hses.timeout": HSES_TIMEOUT,
                  "hses.retries": HSES_RETRIES, "hses.poll_period": poll}
        backend = HardwareBackend(params, LOG, ARM.qd_max)
        try:
            reads = emulator.accepted[hses.CMD_POSITION_READ]
            wait_until(lambda: emulator.accepted[hses.CMD_POSITION_READ] > reads, 2 * poll, "a poll cycle ends")
            goal = [0.40, 0.10, 0.50]
            emulator.inject("drop")
            backend.write(JointMove(ARM.ikine(goal), SPEEDS), None)
            states = [backend.read()]
            assert states[0].moving
            wait_until(lambda: len(emulator.moves) == 2, 0.5, "the move is retransmitted")
            assert [(ok, added) for _, ok, added in emulator.moves] == [(True, 0), (False, 0x2010)]
            wait_until(lambda: states.append(backend.read()) or not states[-1].moving, 3.0, "the move ends")
            assert [s.fault for s in states if s.fault] == [], "no error reported"
            assert np.all(np.abs(emulator.pulses() - pulses_of(goal)) <= 1)
            f = backend.faults()
            assert (f["hses_moves"], f["hses_move_refusals"], f["hses_link"]) == (1, 0, "ok")
        finally:
            backend.close()
        assert not emulator.status().servo_on



def test_a_single_goal_is_reached_in_one_move_of_the_expected_duration(cabinet):
    emulator, hand, _, _ = cabinet
    goal = np.array([0.40, 0.10, 0.50])
    q_goal = ARM.ikine(goal)
    expected = move_time(hses.pulses_to_radians(emulator.pulses(), [PPR] * 6), q_goal)
    assert 0.3 < expected < 1.0  # the emulated move takes real time
    moves, done = len(emulator.moves), hand.count("moves_done")
    hand.goal(goal)
    hand.spin_until(lambda: hand.last()[1] == "moving", 1.0, "the driver starts the move")
    took = hand.spin_until(lambda: hand.count("moves_done") == done + 1, 3.0, "the move is done")
    assert np.all(np.abs(emulator.pulses() - hses.radians_to_pulses(q_goal, [PPR] * 6)) <= 1)
    assert len(emulator.moves) == moves + 1 and emulator.moves[-1][1]
    hand.at(goal, "joint_states show the arm at the goal")
    # Arrival is seen within a few polls of the emulator finishing, never before it could.
    assert expected - 0.05 < took < expected + 0.4, (took, expected)
    LOG.info("single move: %.3f s nominal, done seen after %.3f s", expected, took)


def publisher(hand: Hand, path: np.ndarray):
    """A callable that publishes the next goal of ``path`` on each call: one per spin cycle, ~5-10 ms apart."""
    sent = iter(path)

    def publish_next() -> None:
        p = next(sent, None)
        if p is not None:
            hand.goal(p)

    return publish_next


CORNERS, CORNER_STRIDE = 10, 5


def zigzag() -> np.ndarray:
    """50 goals (m) along a zigzag in the plane x = 0.40 m, turning by 156 deg every CORNER_STRIDE goals."""
    tips = np.array([[0.40, -0.15 + 0.3 * k / CORNERS, 0.42 if k % 2 == 0 else 0.56] for k in range(CORNERS + 1)])
    path = [tips[k] + (tips[k + 1] - tips[k]) * (i + 1) / CORNER_STRIDE
            for k in range(CORNERS) for i in range(CORNER_STRIDE)]
    return np.array(path)


def test_a_burst_of_goals_is_pruned_and_moves_never_overlap(cabinet):
    emulator, hand, _, _ = cabinet
    path = zigzag()
    assert all(ARM.workspace_contains(p) for p in path)
    moves, done, received = len(emulator.moves), hand.count("moves_done"), hand.count("received")
    refused, n = hand.count("refused"), len(hand.statuses)
    hand.spin_until(lambda: hand.count("received") == received + len(path), 5.0, "the driver receives the burst",
                    every=publisher(hand, path))
    hand.idle_after(done + 1, 15.0, "the burst is worked off")
    queue_lengths = [int(v["queue_length"]) for _, _, v in hand.statuses[n:]]
    assert 1 < max(queue_lengths) <= MAX_QUEUE  # the goals piled up, and the queue held its bound
    assert emulator.refusals() == []  # never a move while one ran (0x2010), nor any other refusal
    new = emulator.moves[moves:]
    goal_pulses = np.array([pulses_of(p) for p in path])
    corner_pulses = goal_pulses[CORNER_STRIDE - 1 :: CORNER_STRIDE]  # the tip each straight stretch ends at
    for pulses, _, _ in new:  # every move goes to one of the goals sent
        assert np.min(np.max(np.abs(goal_pulses - pulses), axis=1)) <= 1
    for pulses, _, _ in new[1:]:  # after the first, the queue keeps the turns: every move ends at one
        assert np.min(np.max(np.abs(corner_pulses - pulses), axis=1)) <= 1
    assert np.all(np.abs(emulator.pulses() - goal_pulses[-1]) <= 1)  # the last goal is reached
    assert hand.count("refused") == refused
    assert hand.count("moves_done") - done == len(new) < len(path)
    assert hand.count("dropped") > 0
    LOG.info("burst of %d goals: %d moves, queue at most %d, %s dropped", len(path), len(new), max(queue_lengths),
             hand.last("dropped"))


def test_unsafe_goals_are_refused_counted_and_never_sent(cabinet):
    emulator, hand, _, watch = cabinet
    beyond_reach = [0.6, 0.4, 0.7]  # inside the box
    with pytest.raises(UnreachableError):
        ARM.ikine(beyond_reach)
    below_the_box = [0.3, 0.0, 0.1]
    ARM.ikine(below_the_box)  # the arm could go there: only the workspace box forbids it
    fine = [0.40, -0.10, 0.50]
    cases = [(dict(xyz=beyond_reach), "beyond reach"), (dict(xyz=below_the_box), "outside the workspace"),
             (dict(xyz=fine, frame="world"), "frame 'world'"), (dict(xyz=fine, age_s=5.0), "s old"),
             (dict(xyz=[math.nan, 0.0, 0.5]), "not finite")]
    moves, refused, done = len(emulator.moves), hand.count("refused"), hand.count("moves_done")
    n = len(hand.statuses)
    for kwargs, _ in cases:
        hand.goal(**kwargs)
    hand.goal(fine)  # after the refused ones on the same topic: its move proves they were all handled
    hand.idle_after(done + 1, 3.0, "the valid goal is reached")
    assert hand.count("refused") == refused + len(cases)
    assert len(emulator.moves) == moves + 1 and np.all(np.abs(emulator.moves[-1][0] - pulses_of(fine)) <= 1)
    refusals = [m for level, m, _ in hand.statuses[n:] if m.startswith("refused: ")]
    for _, text in cases:
        assert any(text in m for m in refusals), (text, refusals)
        assert any(text in line for line in watch.lines), f"no log line says {text!r}"


def test_e_stop_holds_the_arm_clears_the_queue_and_release_resumes(cabinet):
    emulator, hand, _, _ = cabinet
    far = np.array([0.35, 0.30, 0.50])
    q_now = hses.pulses_to_radians(emulator.pulses(), [PPR] * 6)
    assert move_time(q_now, ARM.ikine(far)) > 0.8
    done = hand.count("moves_done")
    hand.goal(far)
    hand.spin_until(lambda: emulator.status().running, 1.0, "the long move runs")
    hand.goal([0.40, 0.0, 0.45])  # queued behind it
    hand.spin_until(lambda: hand.count("queue_length") == 1, 0.5, "a goal waits in the queue")
    hand.e_stop(True)
    took = hand.spin_until(lambda: emulator.status().hold_command and not emulator.status().running, 0.3,
                           "the cabinet is held")
    hand.spin_until(lambda: hand.last() == (2, "e-stop") and hand.count("queue_length") == 0, 0.5,
                    "move_status says e-stop, queue cleared")
    held_at, moves, refused = emulator.pulses(), len(emulator.moves), hand.count("refused")
    hand.spin_for(0.6, "held under e_stop while goals keep coming",
                  invariant=lambda: np.array_equal(emulator.pulses(), held_at),
                  every=lambda: hand.goal([0.40, 0.05, 0.50]))
    assert len(emulator.moves) == moves and hand.count("refused") > refused
    assert hand.count("moves_done") == done  # an interrupted move is not a move done
    hand.e_stop(False)
    hand.spin_until(lambda: not emulator.status().hold_command and hand.last() == (0, "idle"), 1.0, "released")
    hand.goal(far)
    hand.idle_after(done + 1, 3.0, "a fresh goal is reached after the release")
    assert np.all(np.abs(emulator.pulses() - pulses_of(far)) <= 1)
    LOG.info("e_stop held the cabinet %.3f s after it was published", took)


def test_a_goal_sent_under_the_e_stop_and_delivered_after_the_release_starts_no_move(cabinet):
    """A goal still in the driver's queue of samples when the release is taken (another reader's) is stamped
    before the release: it was sent under the e-stop, and is refused."""
    emulator, hand, _, _ = cabinet
    hand.e_stop(True)
    hand.spin_until(lambda: emulator.status().hold_command, 1.0, "the cabinet is held")
    hand.e_stop(False)
    hand.spin_until(lambda: not emulator.status().hold_command and hand.last() == (0, "idle"), 1.0, "released")
    moves, refused = len(emulator.moves), hand.count("refused")
    # stamped 0.5 s ago: before the release, whatever the delay of its status, and within max_goal_age (1 s)
    hand.goal([0.40, 0.05, 0.50], age_s=0.5)
    hand.spin_until(lambda: hand.count("refused") == refused + 1, 1.0, "the goal from under the e-stop is refused")
    assert "before the emergency stop was released" in hand.last()[1] and len(emulator.moves) == moves
    hand.goal([0.40, 0.05, 0.50])
    hand.spin_until(lambda: len(emulator.moves) == moves + 1, 1.0, "a fresh goal moves the arm")


def test_a_dropped_link_is_reported_and_recovers(cabinet):
    emulator, hand, _, watch = cabinet
    transactions = 7  # each transaction is retried HSES_RETRIES times before it fails
    emulator.inject("drop", transactions * (HSES_RETRIES + 1))
    lost = hand.spin_until(lambda: hand.last()[0] == 2 and "link lost" in hand.last()[1], 1.5,
                           "move_status reports the lost link")
    assert hand.last()[1].startswith("refused: backend: ")
    refused = hand.count("refused")
    hand.goal([0.40, 0.10, 0.50])
    hand.spin_until(lambda: hand.count("refused") == refused + 1, 0.5, "a goal during the outage is refused")
    hand.spin_until(lambda: any(level == 2 and "link lost" in m for level, m in hand.diagnostics), 1.5,
                    "/diagnostics reports the lost link as an ERROR")
    back = hand.spin_until(lambda: hand.last() == (0, "idle"), 4.0, "the link is back")
    assert watch.wait_for(lambda line: "link is back" in line, 1.0)
    done = hand.count("moves_done")
    goal = [0.42, -0.05, 0.52]
    hand.goal(goal)
    hand.idle_after(done + 1, 3.0, "goals are taken and reached again")
    assert np.all(np.abs(emulator.pulses() - pulses_of(goal)) <= 1)
    LOG.info("link loss reported after %.3f s, back after %.3f s more", lost, back)


def test_shutdown_stops_the_cabinet_with_the_servo_off(cabinet):
    emulator, hand, proc, watch = cabinet
    assert emulator.status().servo_on
    log = stop_node_process(proc, watch)
    assert not emulator.status().servo_on
    assert "could not leave the arm stopped" not in log


# --------------------------------------------------------------------------- backend sim


class FakeSim:
    """sim/joint_command -> sim/joint_states: joints move linearly, all arriving together; counts overlaps."""

    def __init__(self, hand: Hand) -> None:
        from vs_runtime.interfaces import JointState

        node = hand.node
        self._msg = JointState
        self.q = np.zeros(6)
        self._start, self._target, self._t0, self._duration = self.q, self.q, 0.0, 0.0
        self.commands: list[np.ndarray] = []
        self.speeds: list[np.ndarray] = []
        self.while_moving = 0
        self._pub = node.create_publisher(JointState, f"{hand.ns}/sim/joint_states", 10)
        node.create_subscription(JointState, f"{hand.ns}/sim/joint_command", self._on_command, 10)
        node.create_timer(0.01, self._step)

    def moving(self) -> bool:
        return time.monotonic() < self._t0 + self._duration

    def _on_command(self, msg) -> None:
        pos, vel = dict(zip(msg.name, msg.position)), dict(zip(msg.name, msg.velocity))
        target, speed = np.array([pos[n] for n in JOINT_NAMES]), np.array([vel[n] for n in JOINT_NAMES])
        self._advance()
        self.while_moving += self.moving()
        self.commands.append(target)
        self.speeds.append(speed)
        self._start, self._target, self._t0 = self.q.copy(), target, time.monotonic()
        self._duration = float(np.max(np.abs(target - self.q) / speed))

    def _advance(self) -> None:
        s = 1.0 if self._duration == 0 else min(1.0, (time.monotonic() - self._t0) / self._duration)
        self.q = self._start + s * (self._target - self._start)

    def _step(self) -> None:
        self._advance()
        rate = (self._target - self._start) / self._duration if self.moving() else np.zeros(6)
        msg = self._msg(name=list(JOINT_NAMES), position=[float(v) for v in self.q],
                        velocity=[float(v) for v in rate], effort=[])
        self._pub.publish(msg)


def test_sim_backend_drives_a_fake_sim_one_move_at_a_time(joined_domain):
    proc, watch = start_driver(joined_domain, "/nxc100sim", "backend:=sim")
    hand = None
    try:
        assert watch.wait_for(lambda line: "backend sim" in line, START_TIMEOUT), watch.text()
        hand = Hand("/nxc100sim", "test_nxc100_sim_hand")
        sim = FakeSim(hand)
        hand.spin_until(lambda: hand.last() == (0, "idle") and hand.joints is not None, 15.0, "the driver reports")
        goal = np.array([0.40, 0.10, 0.50])
        hand.goal(goal)
        hand.idle_after(1, 3.0, "the single goal is reached")
        assert len(sim.commands) == 1 and np.allclose(sim.commands[0], ARM.ikine(goal))
        hand.at(goal, "joint_states show the arm at the single goal")
        assert np.allclose(sim.speeds[0], SPEEDS)

        path = zigzag()
        hand.spin_until(lambda: hand.count("received") == 1 + len(path), 5.0, "the burst is received",
                        every=publisher(hand, path))
        hand.idle_after(2, 15.0, "the burst is worked off")
        assert sim.while_moving == 0  # never a command while the sim moved
        assert np.allclose(sim.commands[-1], ARM.ikine(path[-1])) and 2 < len(sim.commands) < len(path)
        hand.at(path[-1], "joint_states show the arm at the burst's last goal")

        # e_stop: the sim is commanded to where the arm is, and nothing more until the release.
        far = [0.35, -0.30, 0.50]
        hand.goal(far)
        hand.spin_until(sim.moving, 1.0, "the long move runs")
        n = len(sim.commands)
        hand.e_stop(True)
        hand.spin_until(lambda: len(sim.commands) == n + 1 and not sim.moving(), 0.3, "the sim is stopped")
        assert sim.while_moving == 1  # the hold itself
        assert np.linalg.norm(sim.commands[-1] - ARM.ikine(far)) > 0.1  # stopped short of the goal
        hand.spin_for(0.3, "no command under e_stop", invariant=lambda: len(sim.commands) == n + 1,
                      every=lambda: hand.goal(far))
        hand.e_stop(False)
        hand.spin_until(lambda: hand.last() == (0, "idle"), 1.0, "released")
        done = hand.count("moves_done")
        hand.goal(far)
        hand.idle_after(done + 1, 4.0, "the goal is reached after the release")
        assert np.allclose(sim.q, ARM.ikine(far))
        stop_node_process(proc, watch)
    finally:
        close_hand_and_process(hand, proc)


def test_on_simulated_time_goals_before_the_first_clock_are_held_not_refused(joined_domain):
    """A driver on simulated time has no time before its first /clock (0): each goal would look stamped in the
    future. Seen in the NXC-100 graph when the driver's /clock matched a second after its goals did."""
    from vs_runtime.interfaces import Clock

    proc, watch = start_driver(joined_domain, "/nxc100clock", "backend:=sim", "use_sim_time:=true")
    hand = None
    try:
        assert watch.wait_for(lambda line: "backend sim" in line, START_TIMEOUT), watch.text()
        hand = Hand("/nxc100clock", "test_nxc100_clock_hand")
        sim = FakeSim(hand)
        goal = [0.40, 0.10, 0.50]
        # held while the e-stop is not known yet, and on after it is (the status no longer waits for it)
        hand.spin_until(lambda: hand.last() is not None and "waiting" not in hand.last()[1], 15.0,
                        "the driver hears the e-stop", every=lambda: hand.goal(goal))
        held = hand.count("held_at_start")
        hand.spin_until(lambda: hand.count("held_at_start") >= held + 10, 5.0, "goals before any /clock are held",
                        every=lambda: hand.goal(goal))
        assert hand.count("refused") == 0 and not sim.commands, (hand.statuses[-1], watch.text()[-2000:])

        clock_pub = hand.node.create_publisher(Clock, "/clock", 10)

        def clock_and_goal() -> None:  # simulated time that runs with the goals' stamps (the test's clock)
            clock_pub.publish(Clock(clock=hand.node.get_clock().now().to_msg()))
            hand.goal(goal)

        hand.spin_until(lambda: len(sim.commands) >= 1, 10.0, "once its clock runs, the goal is taken",
                        every=clock_and_goal)
        assert hand.count("refused") == 0, (hand.statuses[-1], watch.text()[-2000:])
        stop_node_process(proc, watch)
    finally:
        close_hand_and_process(hand, proc)
