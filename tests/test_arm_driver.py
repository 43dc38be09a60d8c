"""The arm driver's safety: CommandGuard alone, then the node as a process, the test being simulator and controller."""
from __future__ import annotations

import math
import subprocess
import time

import pytest

from fake_logger import Log
from graph_helpers import private_env, spin_for, spin_until, vs_command
from vs_control.hp3jc import Hp3jc
from vs_control.pa10 import Pa10
from vs_drivers.command_guard import CommandGuard

ARM = Pa10()  # the driver's default arm.model, the seed's
NAMES = list(ARM.joint_names)
N = len(NAMES)
QD_MAX = [float(v) for v in ARM.qd_max]
S = 1_000_000_000  # ns per s


# --------------------------------------------------------------------------- CommandGuard alone


def make_guard(watchdog: float = 0.5, max_age: float = 0.3) -> tuple[CommandGuard, Log]:
    log = Log()
    return CommandGuard(watchdog, max_age, log, "the arm", extra_counts=("limit_stops",)), log


def test_guard_takes_fresh_finite_commands_and_refuses_stale_or_not_finite_ones():
    guard, log = make_guard()
    assert guard.tick(0) and guard.status()[1] == "stopped: no fresh command"  # nothing commanded yet
    assert guard.accept(10 * S, 10 * S - int(0.29 * S), [0.1, -0.2], "cmd")
    assert not guard.tick(10 * S) and guard.status() == (0, "driving")
    assert not guard.accept(10 * S, 10 * S - int(0.31 * S), [0.1, -0.2], "cmd")
    assert guard.last_error == "cmd is 0.310 s old (limit 0.3 s)"
    for bad in (math.nan, math.inf):
        assert not guard.accept(10 * S, 10 * S, [0.1, bad], "cmd")
    assert guard.last_error == "cmd is not finite: [0.1, inf]"
    assert not guard.refuse("names wrong")
    assert guard.counts == {"commands": 1, "refused": 4, "clamped": 0, "watchdog_trips": 0, "e_stops": 0,
                            "backend_errors": 0, "limit_stops": 0}
    assert log.lines[-1] == ("error", "refused command: names wrong")


class Stamp:
    """builtin_interfaces/Time-like, with any values a sender might put in it."""

    def __init__(self, sec: int, nanosec: int) -> None:
        self.sec, self.nanosec = sec, nanosec


@pytest.mark.parametrize("stamp, reason", [
    (Stamp(-1, 0), "cmd has a malformed stamp: stamp sec -1 is negative"),
    (Stamp(10, 2 ** 32 - 1), "cmd has a malformed stamp: stamp nanosec 4294967295 is outside [0, 1e9)"),
    (Stamp(2 ** 31 - 1, 0), "cmd is stamped 2147483637.000 s in the future (limit 0.3 s)"),
    (Stamp(20, 0), "cmd is stamped 10.000 s in the future (limit 0.3 s)"),
    (10 * S + int(0.31 * S), "cmd is stamped 0.310 s in the future (limit 0.3 s)"),
], ids=["negative", "nanosec_overflow", "int32_max", "10s_ahead", "just_too_far_ahead"])
def test_guard_refuses_malformed_and_future_stamps_as_it_refuses_stale_ones(stamp, reason):
    guard, _ = make_guard()
    assert not guard.accept(10 * S, stamp, [0.1, -0.2], "cmd")
    assert guard.last_error == reason and guard.counts["refused"] == 1 and guard.counts["commands"] == 0
    assert guard.tick(10 * S)  # nothing accepted: still stopped
    assert guard.accept(10 * S, Stamp(10, int(0.29 * S)), [0.1], "cmd")  # within the window, either way


def test_guard_watchdog_trips_when_the_clock_goes_back_behind_the_last_command():
    guard, log = make_guard(watchdog=0.5)
    assert guard.accept(100 * S, 100 * S, [0.1], "cmd")
    assert not guard.tick(100 * S + S // 10)
    assert guard.tick(1 * S)  # /clock jumped back 99 s: no telling how old the last command is
    assert log.lines[-1] == ("error", "watchdog: the clock went back 99.000 s behind the last command: stopping")
    assert guard.counts["watchdog_trips"] == 1
    assert guard.accept(1 * S, 1 * S, [0.1], "cmd") and not guard.tick(1 * S)  # fresh on the new clock: moves


def test_guard_limit_scales_the_whole_vector_by_one_factor_and_counts_it():
    guard, _ = make_guard()
    limits = [1.0, 2.0, 0.5]
    assert guard.limit([0.5, -2.0, 0.0], limits) == [0.5, -2.0, 0.0]  # at the limit is within it
    assert guard.counts["clamped"] == 0
    out = guard.limit([3.0, -2.0, 0.5], limits)  # s is 3x over, the worst
    assert out == pytest.approx([1.0, -2.0 / 3.0, 0.5 / 3.0]) and out[0] == 1.0
    assert all(abs(v) <= lim for v, lim in zip(out, limits))
    assert guard.counts["clamped"] == 1
    assert guard.limit([-0.7], [0.5]) == [-0.5]  # one value: a clamp
    assert guard.counts["clamped"] == 2
    with pytest.raises(ValueError):
        guard.limit([1.0], limits)


def test_guard_watchdog_trips_once_when_commands_stop():
    guard, log = make_guard(watchdog=0.5)
    guard.accept(1 * S, 1 * S, [0.1], "cmd")
    assert not guard.tick(1 * S + S // 2)  # exactly the timeout: still fresh
    assert guard.tick(1 * S + S // 2 + 1) and guard.tick(2 * S)
    assert guard.counts["watchdog_trips"] == 1
    assert log.lines == [("error", "watchdog: no command for 0.5 s: stopping")]
    assert guard.accept(2 * S, 2 * S, [0.1], "cmd") and not guard.tick(2 * S)  # a fresh command resumes


def test_guard_e_stop_latches_and_the_release_waits_for_a_fresh_command():
    guard, log = make_guard()
    guard.accept(1 * S, 1 * S, [0.1], "cmd")
    assert guard.e_stop(True)  # just latched: the driver stops now
    assert not guard.e_stop(True)  # already latched
    assert guard.tick(1 * S) and guard.status() == (2, "emergency stop")
    assert not guard.accept(1 * S, 1 * S, [0.1], "cmd")  # valid, but held: zeros
    assert guard.counts["refused"] == 0 and guard.counts["e_stops"] == 1
    assert not guard.e_stop(False)
    assert guard.tick(1 * S)  # released, yet stopped until a fresh command
    assert guard.accept(1 * S, 1 * S, [0.1], "cmd") and not guard.tick(1 * S)
    assert log.lines == [("error", "EMERGENCY STOP: the arm held stopped until e_stop is released"),
                         ("warning", "emergency stop released")]


def test_guard_counts_backend_failures_and_reports_them_as_errors():
    guard, log = make_guard()

    def fail() -> None:
        raise RuntimeError("link lost")

    guard.call(fail)
    assert guard.counts["backend_errors"] == 1 and guard.status() == (2, "link lost")
    assert log.lines == [("error", "backend: link lost")]
    with pytest.raises(ZeroDivisionError):  # only device failures are caught
        guard.call(lambda: 1 / 0)


@pytest.mark.parametrize("watchdog, max_age", [(0.0, 0.3), (0.5, -1.0), (math.nan, 0.3)])
def test_guard_refuses_timeouts_that_are_not_positive(watchdog, max_age):
    with pytest.raises(ValueError, match="positive"):
        CommandGuard(watchdog, max_age, Log(), "the arm")


# --------------------------------------------------------------------------- the node


def test_joint_names_are_the_arm_models_and_the_simulated_arms():
    from vs_control.serial_arm import ARM_MODELS, make_arm
    from vs_drivers.arm_driver_node import DEFAULTS, arm_defaults
    from vs_drivers.nxc100_backends import JOINT_NAMES as NXC100_NAMES
    from vs_sim.hp3jc_model import JOINT_NAMES as SIM_NAMES

    assert DEFAULTS["arm.model"] == "pa10" and DEFAULTS["joints.names"] == NAMES == ["s1", "s2", "s3", "e1", "e2", "w1", "w2"]
    assert make_arm("hp3jc").joint_names == SIM_NAMES == NXC100_NAMES  # the NXC-100 cell's arm is the same HP3JC
    for model in ARM_MODELS:
        arm = make_arm(model)
        p = arm_defaults(arm)
        assert len(p["joints.names"]) == len(p["joints.velocity_max"]) == len(p["joints.position_min"]) == arm.n


class Rig:
    """The test's node: the simulator (sim/joint_states out, sim/joint_velocity in) and the controller."""

    def __init__(self, publish_states: bool = True, names: list[str] = NAMES) -> None:
        from vs_runtime.interfaces import Bool, DiagnosticArray, JointState
        from vs_runtime.ros import Node, qos_profile_latched

        self.node = Node("test_arm_rig")
        self._joint_state, self._bool = JointState, Bool
        self.names = list(names)
        self.q = [0.0] * len(names)  # the arm's joint positions, in the order of names
        self.publish_states = publish_states
        self.sent: list[tuple[int, list[str], list[float]]] = []  # (stamp ns, names, velocities) from the driver
        self.driver_states: list[tuple[list[str], list[float]]] = []
        self.diagnostics: dict | None = None  # the driver's last status: level, message, values
        self.cmd_pub = self.node.create_publisher(JointState, "joint_velocity_cmd", 10)
        self.e_stop_pub = self.node.create_publisher(Bool, "e_stop", qos_profile_latched)
        # a latched e-stop publisher states its value (a driver holds still until it hears it)
        self.e_stop_pub.publish(Bool(data=False))
        self.states_pub = self.node.create_publisher(JointState, "sim/joint_states", 10)
        self.node.create_subscription(JointState, "sim/joint_velocity", self._on_velocity, 50)
        self.node.create_subscription(JointState, "joint_states", self._on_driver_states, 10)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)
        self.node.create_timer(0.02, self._publish_states)

    def _publish_states(self) -> None:
        if self.publish_states:
            self.states_pub.publish(self._joint_state(name=self.names, position=list(self.q),
                                                      velocity=[0.0] * len(self.names), effort=[]))

    def _on_velocity(self, msg) -> None:
        stamp = msg.header.stamp.sec * S + msg.header.stamp.nanosec
        self.sent.append((stamp, list(msg.name), list(msg.velocity)))

    def _on_driver_states(self, msg) -> None:
        self.driver_states.append((list(msg.name), list(msg.position)))

    def _on_diagnostics(self, msg) -> None:
        for s in msg.status:
            if s.name.startswith("arm_driver"):
                level = s.level[0] if isinstance(s.level, bytes) else int(s.level)
                self.diagnostics = {"level": level, "message": s.message, **{kv.key: kv.value for kv in s.values}}

    def command(self, velocities, names=None, age_s: float = 0.0) -> int:
        """Publish a joint_velocity_cmd stamped ``age_s`` ago; its stamp in ns."""
        from vs_runtime.ros import Duration

        msg = self._joint_state(name=list(self.names if names is None else names), position=[],
                                velocity=[float(v) for v in velocities], effort=[])
        stamp = self.node.get_clock().now() - Duration(seconds=age_s)
        msg.header.stamp = stamp.to_msg()
        self.cmd_pub.publish(msg)
        return stamp.nanoseconds

    def e_stop(self, value: bool) -> None:
        self.e_stop_pub.publish(self._bool(data=value))

    def answer(self, stamp_ns: int, timeout: float = 1.0) -> list[float]:
        """The velocities the driver sent the sim for the command stamped ``stamp_ns``."""
        found: list = []

        def answered() -> bool:
            found[:] = [(names, v) for s, names, v in self.sent if s == stamp_ns]
            return bool(found)

        self.spin_until(answered, timeout, f"the answer to the command stamped {stamp_ns}")
        names, velocities = found[0]
        assert names == self.names and len(found) == 1
        return velocities

    def count(self, key: str) -> int:
        return int(self.diagnostics[key]) if self.diagnostics else 0

    def spin_until(self, predicate, timeout: float, what: str, invariant=None, every=None) -> float:
        return spin_until(self.node, predicate, timeout, what, invariant, every, context=lambda: f"diagnostics {self.diagnostics}", period=0.005)

    def spin_for(self, seconds: float, what: str, invariant=None, every=None) -> None:
        spin_for(self.node, seconds, what, invariant, every, period=0.005)

    def connected(self) -> None:
        """Wait until the driver hears commands and the sim hears the driver (its stops: nothing commanded yet)."""
        self.spin_until(lambda: self.cmd_pub.get_subscription_count() and self.e_stop_pub.get_subscription_count()
                        and self.sent and self.diagnostics, 15.0, "the driver and the rig see each other")
        if self.publish_states:
            self.spin_until(lambda: self.driver_states, 5.0, "joint_states from the driver")


def every_period(action, period: float = 0.05):
    """A callable that runs ``action`` when ``period`` s have passed since it last did: a controller's rate."""
    due = [0.0]

    def run() -> None:
        if time.monotonic() >= due[0]:
            action()
            due[0] = time.monotonic() + period

    return run


@pytest.fixture
def arm(start_node):
    """start(*params, publish_states=True) -> (rig, driver process, its output), in the test's private domain."""
    from vs_runtime.ros import init, try_shutdown

    rigs: list[Rig] = []

    def start(*params: str, publish_states: bool = True, names: list[str] = NAMES):
        args = ["run", "vs_drivers", "arm_driver", "--ros-args", "-p", "use_sim_time:=false"]
        for p in params:
            args += ["-p", p]
        proc, watch = start_node(args, ready="backend sim")
        init(args=[])
        rigs.append(Rig(publish_states, names))
        rigs[-1].connected()
        return rigs[-1], proc, watch

    yield start
    for rig in rigs:
        rig.node.destroy_node()
    try_shutdown()


def zeros(values) -> bool:
    return all(v == 0.0 for v in values)


def test_valid_commands_reach_the_sim_with_their_stamp_and_over_speed_is_scaled_uniformly(arm):
    rig, proc, watch = arm()
    rig.q = [0.1, 0.2, 0.3, -0.4, 0.5, -0.6, 0.7]
    rig.spin_until(lambda: rig.driver_states[-1] == (NAMES, rig.q), 1.0, "joint_states republish the encoders")

    wanted = {"s1": 0.1, "s2": -0.2, "s3": 0.3, "e1": 0.0, "e2": -0.05, "w1": 0.4, "w2": -0.3}
    stamp = rig.command([wanted[n] for n in reversed(NAMES)], names=list(reversed(NAMES)))  # any order
    assert rig.answer(stamp) == [wanted[n] for n in NAMES]

    too_fast = [2.0 * QD_MAX[0], QD_MAX[1], -0.5 * QD_MAX[2], 0.0, 0.1, -0.2, 0.3]  # s1 twice its maximum
    sent = rig.answer(rig.command(too_fast))
    assert sent == pytest.approx([v / 2.0 for v in too_fast], rel=1e-12)  # the same direction, half the speed
    assert sent[0] == QD_MAX[0] and all(abs(v) <= m for v, m in zip(sent, QD_MAX))

    rig.spin_until(lambda: rig.count("clamped") == 1 and rig.count("commands") == 2, 2.0, "/diagnostics counts")
    assert rig.count("refused") == 0 and rig.diagnostics["last_error"] == ""

    # Shut down while commands flow (so no watchdog stop is due): the driver's last word is a stop.
    flowing = every_period(lambda: rig.command([0.1] * N))
    rig.spin_until(lambda: not zeros(rig.sent[-1][2]), 1.0, "the arm moves", every=flowing)
    proc.terminate()
    rig.spin_until(lambda: proc.poll() is not None, 10.0, "the driver exits", every=flowing)
    rig.spin_for(0.2, "the last messages arrive")
    assert zeros(rig.sent[-1][2]) and proc.returncode == 0, watch.text()
    assert "Traceback" not in watch.text()


INVALID = [
    (dict(velocities=[0.1] * N, age_s=1.0), "joint_velocity_cmd is 1.0"),  # stale: the limit is 0.3 s
    (dict(velocities=[0.1] * N, names=[*NAMES[:-1], "x"]), "joint_velocity_cmd names"),
    (dict(velocities=[0.1] * (N + 1), names=[*NAMES, "s"]), "joint_velocity_cmd names"),
    (dict(velocities=[0.1] * 6, names=list(Hp3jc.joint_names)), "joint_velocity_cmd names"),  # the other arm's
    (dict(velocities=[0.1] * (N - 1)), f"{N - 1} velocities for the {N} joints"),
    (dict(velocities=[0.1, math.nan, *[0.1] * (N - 2)]), "not finite"),
]


def test_invalid_commands_are_answered_with_zeros_and_reported(arm):
    rig, _, watch = arm()
    for refused, (case, reason) in enumerate(INVALID, start=1):
        assert zeros(rig.answer(rig.command(**case))), reason  # answered, so a lockstep sim goes on, and not moved
        rig.spin_until(lambda: rig.count("refused") == refused and reason in rig.diagnostics["last_error"], 2.0,
                       f"/diagnostics reports the refusal: {reason}")
    assert rig.count("commands") == 0
    first = INVALID[0][1]  # the log is throttled: the first refusal is the one logged
    assert watch.wait_for(lambda line: "[ERROR]" in line and f"refused command: {first}" in line, 1.0)
    assert rig.answer(rig.command([0.2] * N)) == [0.2] * N  # and a valid command after them moves the arm


def test_a_nan_joint_position_holds_the_arm_and_hostile_stamps_do_not_kill_the_driver(arm):
    rig, proc, watch = arm()
    s = NAMES.index("s1")
    rig.q[s] = math.nan  # a comparison with NaN is False: no limit would ever stop it
    rig.spin_until(lambda: math.isnan(rig.driver_states[-1][1][s]), 1.0, "the driver has the NaN position")
    assert zeros(rig.answer(rig.command([0.5] + [0.0] * (N - 1))))
    rig.spin_until(lambda: "joint state is not finite" in rig.diagnostics["last_error"], 2.0, "the refusal is reported")
    rig.q[s] = 0.0
    rig.spin_until(lambda: rig.driver_states[-1][1][s] == 0.0, 1.0, "the driver has a finite position again")

    # stamps rclpy's own Time would raise on, or that lie in the future: refused, and the driver lives on
    for sec, nanosec in ((-1, 0), (10, 2 ** 32 - 1), (2 ** 31 - 1, 0)):
        msg = rig._joint_state(name=list(NAMES), position=[], velocity=[0.1] * N, effort=[])
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
        rig.cmd_pub.publish(msg)
    ahead = rig.command([0.1] * N, age_s=-10.0)  # stamped 10 s ahead
    assert zeros(rig.answer(ahead))
    rig.spin_until(lambda: rig.count("refused") >= 5, 2.0, "every hostile command is counted as refused")
    assert proc.poll() is None, watch.text()
    assert rig.answer(rig.command([0.2] * N)) == [0.2] * N  # and a good command after them moves the arm


def test_a_joint_near_a_limit_moves_only_away_from_it(arm):
    u, b = NAMES.index("e1"), NAMES.index("w1")
    rig, _, _ = arm("joints.limit_margin:=0.1")
    rig.q[u] = float(ARM.qlim[u, 1]) - 0.08  # within the margin of the upper limit
    rig.q[b] = float(ARM.qlim[b, 0]) - 0.01  # already past the lower one
    rig.spin_until(lambda: rig.driver_states[-1][1] == rig.q, 1.0, "the driver has the new positions")

    towards = [0.1, 0.0, 0.0, 0.2, 0.3, -0.2, 0.4]  # e1 up, w1 down
    assert rig.answer(rig.command(towards)) == [0.1, 0.0, 0.0, 0.0, 0.3, 0.0, 0.4]
    away = [0.1, 0.0, 0.0, -0.2, 0.3, 0.2, 0.4]
    assert rig.answer(rig.command(away)) == away
    rig.spin_until(lambda: rig.count("limit_stops") == 1, 2.0, "/diagnostics counts the limit stop")

    rig.q[u] = float(ARM.qlim[u, 1]) - 0.12  # outside the margin: free again
    rig.q[b] = float(ARM.qlim[b, 0]) + 0.12
    rig.spin_until(lambda: rig.driver_states[-1][1] == rig.q, 1.0, "the driver has the new positions")
    assert rig.answer(rig.command(towards)) == towards


def test_the_watchdog_stops_the_arm_when_commands_stop(arm):
    rig, _, watch = arm("watchdog_timeout:=0.3")
    last = [0.0]

    def command() -> None:
        rig.command([0.1] * N)
        last[0] = time.monotonic()

    rig.spin_for(0.5, "commanding at 20 Hz", every=every_period(command))
    rig.spin_until(lambda: not zeros(rig.sent[-1][2]), 0.5, "the arm moves")
    n = len(rig.sent)
    rig.spin_until(lambda: any(zeros(v) for _, _, v in rig.sent[n:]), 1.0, "the watchdog stops the arm")
    stopped_after = time.monotonic() - last[0]
    assert 0.25 <= stopped_after <= 0.5, stopped_after
    n = len(rig.sent)
    rig.spin_for(0.3, "held stopped", invariant=lambda: all(zeros(v) for _, _, v in rig.sent[n:]))
    assert len(rig.sent) >= n + 5  # the stop is repeated at publish_rate, not sent once
    rig.spin_until(lambda: rig.count("watchdog_trips") == 1 and rig.diagnostics["level"] == 1, 2.0,
                   "/diagnostics: one trip, WARN")
    assert watch.wait_for(lambda line: "watchdog: no command for 0.3 s: stopping" in line, 1.0)


def test_the_e_stop_holds_the_arm_until_released_and_a_fresh_command_comes(arm):
    rig, _, watch = arm("watchdog_timeout:=2.0")  # so that no stop below is the watchdog's
    flowing = every_period(lambda: rig.command([0.1] * N))
    rig.spin_until(lambda: rig.sent and not zeros(rig.sent[-1][2]), 1.0, "the arm moves", every=flowing)

    n = len(rig.sent)
    rig.e_stop(True)
    took = rig.spin_until(lambda: any(zeros(v) for _, _, v in rig.sent[n:]), 0.3, "the e-stop stops the arm",
                          every=flowing)
    n = len(rig.sent)
    rig.spin_for(0.6, "held while commands keep coming", every=flowing,
                 invariant=lambda: all(zeros(v) for _, _, v in rig.sent[n:]))
    rig.spin_until(lambda: rig.diagnostics["level"] == 2 and rig.diagnostics["message"] == "emergency stop", 2.0,
                   "/diagnostics: emergency stop, ERROR")
    assert rig.count("e_stops") == 1 and rig.count("refused") == 0

    rig.e_stop(False)
    assert watch.wait_for(lambda line: "emergency stop released" in line, 2.0)
    n = len(rig.sent)
    rig.spin_for(0.3, "released, still stopped without a fresh command",
                 invariant=lambda: all(zeros(v) for _, _, v in rig.sent[n:]))
    assert len(rig.sent) > n  # held by the driver's stops from the release on, not by silence
    assert zeros(rig.answer(rig.command([0.1] * N, age_s=1.0)))  # a stale one does not resume
    assert rig.answer(rig.command([0.1] * N)) == [0.1] * N  # a fresh one does
    assert "EMERGENCY STOP: the arm held stopped until e_stop is released" in watch.text()
    assert took < 0.3


@pytest.mark.parametrize("reliability", ["RELIABLE", "BEST_EFFORT"])
def test_an_e_stop_from_a_plain_volatile_publisher_is_heard(arm, reliability):
    """As `ros2 topic pub /ns/e_stop std_msgs/msg/Bool "{data: true}"` sends it (volatile), or a panel (best effort)."""
    from vs_runtime.ros import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    rig, _, _ = arm()
    assert rig.answer(rig.command([0.1] * N)) == [0.1] * N
    qos = QoSProfile(depth=10, reliability=getattr(ReliabilityPolicy, reliability), durability=DurabilityPolicy.VOLATILE)
    pub = rig.node.create_publisher(rig._bool, "e_stop", qos)
    rig.spin_until(lambda: pub.get_subscription_count() > 0, 10.0, "the driver's e_stop reader matches")
    pub.publish(rig._bool(data=True))
    # ros2 topic pub --once sends one reliable sample, which must arrive; a best-effort panel repeats
    # its state, as it must, for a best-effort sample may be lost
    again = (lambda: pub.publish(rig._bool(data=True))) if reliability == "BEST_EFFORT" else None
    rig.spin_until(lambda: rig.count("e_stops") >= 1, 2.0, "the driver latches the e-stop", every=again)
    assert zeros(rig.answer(rig.command([0.1] * N)))


def test_no_motion_before_the_first_joint_state(arm):
    rig, _, _ = arm(publish_states=False)
    rig.spin_for(0.2, "no joint state, no joint_states from the driver", invariant=lambda: not rig.driver_states)
    assert zeros(rig.answer(rig.command([0.1] * N)))
    rig.spin_until(lambda: rig.count("refused") == 1, 2.0, "/diagnostics counts the refusal")
    assert "before the arm reported a joint state" in rig.diagnostics["last_error"]
    assert all(zeros(v) for _, _, v in rig.sent)

    rig.publish_states = True
    rig.spin_until(lambda: rig.driver_states, 2.0, "joint_states from the driver")
    assert rig.answer(rig.command([0.1] * N)) == [0.1] * N


def test_a_backend_other_than_sim_is_refused_at_start():
    out = subprocess.run(vs_command("run", "vs_drivers", "arm_driver", "--ros-args", "-p", "backend:=hardware"),
                         capture_output=True, text=True, timeout=30, env=private_env())
    assert out.returncode == 1
    assert "backend must be 'sim' (the only arm backend so far), got 'hardware'" in out.stdout + out.stderr


def test_arm_model_hp3jc_gives_the_hp3jcs_joints_and_limits(arm):
    hp3jc = Hp3jc()
    names = list(hp3jc.joint_names)
    rig, _, watch = arm("arm.model:=hp3jc", names=names)
    assert "arm Motoman HP3JC" in watch.text()
    rig.spin_until(lambda: rig.diagnostics.get("arm") == "hp3jc", 2.0, "/diagnostics names the arm")
    lows = [float(v) for v in rig.diagnostics["position_min"].split()]
    highs = [float(v) for v in rig.diagnostics["position_max"].split()]
    assert lows == pytest.approx(hp3jc.qlim[:, 0], abs=1e-6) and highs == pytest.approx(hp3jc.qlim[:, 1], abs=1e-6)
    assert rig.answer(rig.command([0.1] * 6)) == [0.1] * 6
    # its own speeds: the HP3JC's L (150 deg/s) is the limit a vector over every speed is scaled to
    l_max = float(hp3jc.qd_max[1])
    sent = rig.answer(rig.command([0.0, 3.0 * l_max, 0.0, 0.0, 0.0, 0.0]))
    assert sent == pytest.approx([0.0, l_max, 0.0, 0.0, 0.0, 0.0], rel=1e-12)
    # the PA-10's names are not this arm's
    assert zeros(rig.answer(rig.command([0.1] * 7, names=NAMES)))
    rig.spin_until(lambda: "joint_velocity_cmd names" in rig.diagnostics["last_error"], 2.0, "the refusal is reported")


@pytest.mark.parametrize("params, reason", [
    (["arm.model:=puma560"], "arm.model must be one of ['pa10', 'hp3jc'], got 'puma560'"),
    # hp3jc's names with the PA-10's limits: the lengths of the vectors tell
    (["joints.names:=[s, l, u, r, b, t]"], "joints.velocity_max must be 6 finite numbers"),
])
def test_an_unknown_arm_model_or_joints_of_another_arm_are_refused_at_start(params, reason):
    args = ["run", "vs_drivers", "arm_driver", "--ros-args"]
    for p in params:
        args += ["-p", p]
    out = subprocess.run(vs_command(*args), capture_output=True, text=True, timeout=30, env=private_env())
    assert out.returncode == 1
    assert reason in out.stdout + out.stderr
