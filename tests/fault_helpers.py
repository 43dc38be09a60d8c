"""Rigs for tests/test_driver_faults.py: the test process is a driver's simulator, its clock and its controller.

Each rig runs one driver process (``backend:=sim``, ``use_sim_time:=true``) and, in the test's node:

* publishes ``/clock`` itself (:class:`SimClock`): simulated time the test can run, freeze, jump and
  restart, paced so that it never runs more than ``LEAD_S`` ahead of the driver's own clock (as the
  project's lockstep simulator waits for its graph): on a loaded machine the driver's time to a stop,
  read in its own clock, is then what the driver does and not how late the scheduler ran it;
* plays the robot behind the driver's sim/* topics (states in, commands recorded with the sim time
  and wall time they arrived at);
* streams valid commands, stamped as ``stamp_ns()`` says (fresh by default), and keeps a latched
  ``e_stop`` publisher.

The driver's clock is read from the stamps of the state it publishes each control tick (odom or
joint_states; the tick also runs its watchdog): /clock paces on it. pioneer_driver stamps its state when
the simulator measured it (never later than its ``now``), the others with their ``now``; the rig's state
goes out every 20 ms, so either is the driver's clock to within a tick, except across a jump forward.
"""
from __future__ import annotations

import math
import signal
import subprocess
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from graph_helpers import OutputWatcher, vs_command

S = 1_000_000_000  # ns per s
LEAD_S = 0.15  # s of simulated time /clock may run ahead of the driver's clock (its tick is 20-50 ms)
STEP_S = 0.01  # s of wall time between two /clock messages; simulated time runs at a real-time factor of 1
COMMAND_PERIOD_S = 0.02  # the controller's 50 Hz
STATE_PERIOD_S = 0.02  # the simulated robot's state rate
START_TIMEOUT_S = 30.0  # a cold start of a node process on a loaded 2-core machine


class SimClock:
    """Simulated time as the test's simulator publishes it on /clock (``now_ns``)."""

    def __init__(self, node, start_ns: int, behind: Callable[[], int | None]) -> None:
        from vs_runtime.interfaces import Clock

        self._msg = Clock
        self._pub = node.create_publisher(Clock, "/clock", 10)
        self.now_ns = start_ns
        self.jumped_to_ns = 0  # where the last discontinuity landed
        self.running = True
        self.silent = False  # a simulator stopped or dead: not even a frozen clock (with running False)
        self._behind = behind  # the driver's clock (ns) or None while unknown: pacing
        self._last_wall = self.published_wall = time.monotonic()
        self.steps: list[Callable[[float], None]] = []  # called with each step of simulated time (s)

    def tick(self) -> None:
        """Advance and publish, once per STEP_S of wall time; frozen: the same time again (a simulator
        that waits in lockstep repeats its clock, vs_sim.sim_node.HEARTBEAT_S); silent: nothing."""
        wall = time.monotonic()
        if wall - self._last_wall < STEP_S:
            return
        dt = min(wall - self._last_wall, 2 * STEP_S)
        self._last_wall = wall
        if self.silent:
            return
        if not self.running:
            self._publish()
            return
        driver = self._behind()
        # the driver stamps its state when it was measured: one measured before a jump forward says nothing
        # of where the driver's clock is now, and pacing on it would hold /clock back for good
        if driver is None or driver < self.jumped_to_ns or self.now_ns - driver < LEAD_S * S:
            self.now_ns += int(dt * S)
            for step in self.steps:
                step(dt)
        self._publish()

    def jump_to(self, ns: int) -> None:
        """A discontinuity (a jump, a restarted simulator): no simulated time passes in it."""
        self.now_ns = self.jumped_to_ns = ns
        self._publish()

    def _publish(self) -> None:
        msg = self._msg()
        msg.clock.sec, msg.clock.nanosec = divmod(self.now_ns, S)
        self._pub.publish(msg)
        self.published_wall = time.monotonic()


@dataclass
class Sent:
    """One command the driver sent the simulated robot."""

    wall: float  # time.monotonic() at arrival
    sim_ns: int  # the test's simulated time at arrival
    channel: str
    values: tuple
    stamp_ns: int  # the command's header stamp


@dataclass
class Stop:
    """How long after a fault the driver's output was at rest: wall s, and s of the driver's own clock."""

    wall_s: float
    sim_s: float


class DriverRig:
    """One driver process and the test's node around it. Subclasses name the driver and its topics."""

    executable = ""
    ready = "backend sim"
    channels: tuple[str, ...] = ()
    tick_s = 0.05  # the driver's control period (1 / publish_rate)
    watchdog_s = 0.5
    max_age_s = 0.3
    backend_s = 1.0  # backend_timeout, wall s
    params: tuple[str, ...] = ()
    command_period_s = COMMAND_PERIOD_S

    def __init__(self, env: dict, runtime: str, name: str) -> None:
        from vs_runtime.interfaces import Bool
        from vs_runtime.ros import Node, qos_profile_latched

        self.env, self.runtime = env, runtime
        self.node = Node(name)
        self._bool = Bool
        self.driver_clock_ns: int | None = None  # the stamp of the driver's newest state message
        self.clock = SimClock(self.node, 100 * S, lambda: self.driver_clock_ns)
        self.e_stop_pub = self.node.create_publisher(Bool, "e_stop", qos_profile_latched)
        self.e_stop(False)  # a latched e-stop states its value: a driver holds still until it hears it
        self.sent: list[Sent] = []
        self.states: list[tuple[int, float]] = []  # (driver stamp ns, wall) of each state the driver published
        self.streaming = False
        self.stamp_ns: Callable[[], int] = lambda: self.clock.now_ns  # the controller's stamps: fresh
        self._due_command = self._due_state = 0.0
        self.state_wall = time.monotonic()  # when the simulator's state last went out
        self.last_stamp_ns: int | None = None  # of the newest command published
        self.proc: subprocess.Popen | None = None
        self.watch: OutputWatcher | None = None
        self.procs: list[subprocess.Popen] = []

    # -- the driver process ---------------------------------------------------------------------
    def start(self) -> None:
        """Start the driver and wait, streaming and ticking meanwhile, until it answers the stream."""
        args = ["run", "vs_drivers", self.executable, "--ros-args", "-p", "backend:=sim", "-p", "use_sim_time:=true"]
        for p in self.params:
            args += ["-p", p]
        self.proc = subprocess.Popen(vs_command(*args), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     env=dict(self.env, VS_RUNTIME=self.runtime))
        self.procs.append(self.proc)
        self.watch = OutputWatcher(self.proc)
        self.until(lambda: self.ready in self.watch.text(), START_TIMEOUT_S, f"{self.executable} starts")

    def kill(self) -> None:
        """SIGKILL: a crash, with no orderly stop to lean on; returns once its last messages are in."""
        if self.proc is None:
            return
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10)
        self.proc = None  # not a death to report: until() watches the running driver only
        self.driver_clock_ns = None  # no driver to pace the clock by: the simulator runs free
        n = [len(self.sent), time.monotonic()]

        def quiet() -> bool:  # nothing more from the dead process for 0.2 s
            if len(self.sent) != n[0]:
                n[:] = [len(self.sent), time.monotonic()]
            return time.monotonic() - n[1] >= 0.2

        self.until(quiet, 5.0, "the killed driver's last messages arrive")

    def recover(self) -> None:
        """After a case that failed: a new driver process, released e-stop, clock running, no stream."""
        self.kill()
        self.streaming, self.clock.running, self.clock.silent = False, True, False
        self.e_stop(False)
        self.start()

    def close(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        self.node.destroy_node()

    def log(self) -> str:
        return self.watch.text() if self.watch else ""

    # -- the controller -------------------------------------------------------------------------
    def e_stop(self, value: bool) -> None:
        self.e_stop_pub.publish(self._bool(data=value))

    def silent_e_stop(self) -> None:
        """Replace the latched e_stop publisher by one that has published nothing yet: a driver that
        matches it has a latched value on its way, as after any start, held back as long as the test likes."""
        from vs_runtime.ros import qos_profile_latched

        self.node.destroy_publisher(self.e_stop_pub)
        self.e_stop_pub = self.node.create_publisher(self._bool, "e_stop", qos_profile_latched)

    def command(self, stamp_ns: int) -> None:
        """Publish one valid command that moves the robot, stamped ``stamp_ns``."""
        raise NotImplementedError

    def publish_state(self) -> None:
        """Publish the simulated robot's state on the driver's sim/* topics."""
        raise NotImplementedError

    # -- what the driver did --------------------------------------------------------------------
    def _sent(self, channel: str, values, stamp) -> None:
        self.sent.append(Sent(time.monotonic(), self.clock.now_ns, channel, tuple(values),
                              stamp.sec * S + stamp.nanosec))

    def _state(self, stamp) -> None:
        if self.proc is None:
            return  # a late state of a killed driver: it must not pace the clock
        self.driver_clock_ns = stamp.sec * S + stamp.nanosec
        self.states.append((self.driver_clock_ns, time.monotonic()))

    @staticmethod
    def moves(sent: Sent) -> bool:
        return any(v != 0.0 for v in sent.values)

    def last(self, channel: str) -> Sent | None:
        return next((s for s in reversed(self.sent) if s.channel == channel), None)

    def moving(self, since: int = 0) -> bool:
        """The newest command on some channel, among those after index ``since``, moves the robot."""
        lasts = [next((s for s in reversed(self.sent[since:]) if s.channel == c), None) for c in self.channels]
        return any(s is not None and self.moves(s) for s in lasts)

    def at_rest(self, since: int) -> bool:
        """Every channel's newest command after index ``since`` is a stop."""
        lasts = [next((s for s in reversed(self.sent[since:]) if s.channel == c), None) for c in self.channels]
        return all(s is not None and not self.moves(s) for s in lasts)

    def moving_since(self, since: int) -> list[Sent]:
        return [s for s in self.sent[since:] if self.moves(s)]

    @property
    def sim_bound_s(self) -> float:
        """The most simulated time a stop measured by :meth:`time_to_rest` may take after a fault with a
        working watchdog: the watchdog, plus the LEAD_S by which the test's clock (what the measure reads)
        may run ahead of the driver's when the driver lags (CI saw 0.538 s against a 0.5 s watchdog)."""
        return self.watchdog_s + LEAD_S

    def time_to_rest(self, since: int, wall0: float, sim0_ns: int, timeout: float, what: str) -> Stop:
        """Wait until the output is at rest after a fault at (``wall0``, ``sim0_ns``); how long it took.

        The simulated time is the test's clock when the stop arrived: the driver's clock cannot be
        ahead of what the test has published, so this bounds the driver's own time to the stop from
        above (and the pacing keeps it within LEAD_S of it).
        """
        self.until(lambda: self.at_rest(since), timeout, what)
        stop = max((s for s in self.sent[since:] if s.channel in self.channels), key=lambda s: s.wall)
        return Stop(stop.wall - wall0, (stop.sim_ns - sim0_ns) / S)

    # -- the loop ------------------------------------------------------------------------------------
    def step(self) -> None:
        self.clock.tick()
        now = time.monotonic()
        if self.clock.running and now >= self._due_state:
            self._due_state = now + STATE_PERIOD_S
            self.publish_state()
            self.state_wall = now
        if self.streaming and now >= self._due_command:
            self._due_command = now + self.command_period_s
            self.last_stamp_ns = self.stamp_ns()
            self.command(self.last_stamp_ns)

    def quiesce(self) -> None:
        """Stop the stream, and wait until the driver has answered its last command on every channel:
        after this, only the driver's own accord (its watchdog) can change its output."""
        self.streaming = False
        self.until(lambda: all((s := self.last(c)) is not None and s.stamp_ns == self.last_stamp_ns
                               for c in self.channels), 2.0, "the driver answers the last command")

    def until(self, predicate, timeout: float, what: str, invariant=None) -> float:
        """Run the rig until ``predicate()``; AssertionError naming ``what`` after ``timeout`` s of wall
        time, or as soon as ``invariant()`` fails. Returns the wall seconds it took."""
        from vs_runtime.ros import spin_once

        start = time.monotonic()
        while True:
            self.step()
            if invariant is not None:
                assert invariant(), f"broken while waiting for: {what}; driver log:\n{self.log()[-3000:]}"
            if predicate():
                return time.monotonic() - start
            if self.proc is not None and self.proc.poll() is not None:
                raise AssertionError(f"{self.executable} died while waiting for: {what}\n{self.log()[-3000:]}")
            if time.monotonic() - start > timeout:
                raise AssertionError(f"not within {timeout} s: {what}; sim {self.clock.now_ns / S:.3f} s, driver "
                                     f"clock {self.driver_clock_ns}; driver log:\n{self.log()[-3000:]}")
            spin_once(self.node, timeout_sec=0.002)

    def run_for(self, seconds: float, what: str, invariant=None) -> None:
        end = time.monotonic() + seconds
        self.until(lambda: time.monotonic() >= end, seconds + 5.0, what, invariant)

    def drive(self, what: str = "the driver moves the robot on fresh commands", timeout: float = 10.0) -> None:
        """Fresh commands streaming, until every channel moves."""
        self.stamp_ns = lambda: self.clock.now_ns
        self.clock.running = self.streaming = True
        n = len(self.sent)
        self.until(lambda: all(any(s.channel == c and self.moves(s) for s in self.sent[n:]) for c in self.channels)
                   and self.moving(n), timeout, what)

    # -- motion, whatever the driver: for the cases all drivers share ---------------------------------
    def mark(self) -> int:
        """Where to count motions from (see ``motions``)."""
        return len(self.sent)

    def motions(self, mark: int) -> list[Sent]:
        """Every moving command the driver sent the robot since ``mark``."""
        return self.moving_since(mark)

    @staticmethod
    def stamp_of(motion: Sent) -> int | None:
        """The stamp of the command a motion answers (None: it answers none)."""
        return motion.stamp_ns


class PioneerRig(DriverRig):
    """pioneer_driver: cmd_vel and pan_tilt/cmd in; sim/cmd_vel and sim/pan_tilt/cmd out; odom its clock."""

    executable = "pioneer_driver"
    channels = ("base", "head")
    tick_s = 1.0 / 20.0

    def __init__(self, env: dict, runtime: str) -> None:
        super().__init__(env, runtime, "fault_rig_pioneer")
        from vs_runtime.interfaces import JointState, Odometry, TwistStamped

        self._twist, self._joints, self._odom = TwistStamped, JointState, Odometry
        self.cmd_pub = self.node.create_publisher(TwistStamped, "cmd_vel", 10)
        self.head_pub = self.node.create_publisher(JointState, "pan_tilt/cmd", 10)
        self.odom_pub = self.node.create_publisher(Odometry, "sim/odom", 10)
        self.sim_joints_pub = self.node.create_publisher(JointState, "sim/joint_states", 10)
        # deep: every command the driver sends must be seen, even while this process is busy
        self.node.create_subscription(TwistStamped, "sim/cmd_vel",
                                      lambda m: self._sent("base", (m.twist.linear.x, m.twist.angular.z),
                                                           m.header.stamp), 1000)
        self.node.create_subscription(JointState, "sim/pan_tilt/cmd",
                                      lambda m: self._sent("head", m.velocity, m.header.stamp), 1000)
        self.node.create_subscription(Odometry, "odom", lambda m: self._state(m.header.stamp), 100)
        self.state_stamps: list[int] = []  # of each simulated state published

    def command(self, stamp_ns: int) -> None:
        sec, nanosec = divmod(stamp_ns, S)
        twist = self._twist()
        twist.header.stamp.sec, twist.header.stamp.nanosec = sec, nanosec
        twist.twist.linear.x, twist.twist.angular.z = 0.1, 0.1
        self.cmd_pub.publish(twist)
        head = self._joints(name=["pan", "tilt"], position=[], velocity=[0.2, 0.05], effort=[])
        head.header.stamp.sec, head.header.stamp.nanosec = sec, nanosec
        self.head_pub.publish(head)

    state_offset_ns = 0  # the simulated state's stamp against /clock (a measurement's age, or a fault)

    def publish_state(self) -> None:
        odom = self._odom()
        odom.header.stamp.sec, odom.header.stamp.nanosec = divmod(self.clock.now_ns + self.state_offset_ns, S)
        self.state_stamps.append(self.clock.now_ns + self.state_offset_ns)
        odom.pose.pose.orientation.w = 1.0
        self.odom_pub.publish(odom)
        joints = self._joints(name=["pan", "tilt"], position=[0.0, 0.0], velocity=[0.0, 0.0], effort=[])
        joints.header.stamp = odom.header.stamp
        self.sim_joints_pub.publish(joints)


class ArmRig(DriverRig):
    """arm_driver (the PA-10): joint_velocity_cmd in; sim/joint_velocity out; joint_states its clock."""

    executable = "arm_driver"
    channels = ("arm",)
    tick_s = 1.0 / 50.0

    def __init__(self, env: dict, runtime: str) -> None:
        super().__init__(env, runtime, "fault_rig_arm")
        from vs_control.pa10 import Pa10
        from vs_runtime.interfaces import JointState

        self.names = list(Pa10.joint_names)
        self._joints = JointState
        self.cmd_pub = self.node.create_publisher(JointState, "joint_velocity_cmd", 10)
        self.sim_joints_pub = self.node.create_publisher(JointState, "sim/joint_states", 10)
        self.node.create_subscription(JointState, "sim/joint_velocity",
                                      lambda m: self._sent("arm", m.velocity, m.header.stamp), 1000)
        self.node.create_subscription(JointState, "joint_states", lambda m: self._state(m.header.stamp), 100)

    def command(self, stamp_ns: int) -> None:
        msg = self._joints(name=self.names, position=[], velocity=[0.1] * len(self.names), effort=[])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, S)
        self.cmd_pub.publish(msg)

    def publish_state(self) -> None:
        msg = self._joints(name=self.names, position=[0.0] * len(self.names), velocity=[0.0] * len(self.names),
                           effort=[])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(self.clock.now_ns, S)
        self.sim_joints_pub.publish(msg)


@dataclass
class Move:
    """A joint target the NXC-100 driver sent its simulated arm, and the goal it is the move to."""

    wall: float
    sim_ns: int
    goal_stamp_ns: int | None  # of the published goal whose inverse kinematics it is; None: no such goal


class Nxc100Rig(DriverRig):
    """nxc100_driver: goal in; sim/joint_command out (a move, or a hold where the arm is); joint_states its clock.

    The simulated arm moves to each joint target at the commanded speeds, all joints arriving
    together, in simulated time (frozen when the clock is). ``moves`` keeps each command that sends
    the arm somewhere else than where it is, with the stamp of the goal it answers.
    """

    executable = "nxc100_driver"
    channels = ("arm",)
    tick_s = 1.0 / 50.0
    max_age_s = 1.0  # max_goal_age
    speed_fraction = 0.3  # the default: moves of about 0.1 s between goals, which pile up while one runs
    params = (f"speed_fraction:={speed_fraction}",)
    command_period_s = 0.05  # a camera's 20 Hz

    def __init__(self, env: dict, runtime: str) -> None:
        super().__init__(env, runtime, "fault_rig_nxc100")
        from vs_control.hp3jc import Hp3jc
        from vs_drivers.nxc100_backends import JOINT_NAMES
        from vs_runtime.interfaces import DiagnosticStatus, JointState, PointStamped

        self.arm = Hp3jc()
        self._names = list(JOINT_NAMES)
        self._joints, self._point = JointState, PointStamped
        self.q = np.array(self.arm.ikine([0.40, 0.0, 0.50]))
        self._target: np.ndarray | None = None
        self._speeds = np.ones(6)
        self.goals: list[tuple[np.ndarray, int]] = []  # (xyz, stamp ns) of every goal published
        self.moves: list[Move] = []
        self.status: dict = {}
        self._angle = 0.0
        self.goal_pub = self.node.create_publisher(PointStamped, "goal", 100)
        self.sim_joints_pub = self.node.create_publisher(JointState, "sim/joint_states", 10)
        self.node.create_subscription(JointState, "sim/joint_command", self._on_command, 1000)
        self.node.create_subscription(JointState, "joint_states", lambda m: self._state(m.header.stamp), 100)
        self.node.create_subscription(DiagnosticStatus, "move_status", self._on_status, 100)
        self.clock.steps.append(self._advance)

    def _on_status(self, msg) -> None:
        self.status = {"message": msg.message, **{kv.key: kv.value for kv in msg.values}}

    def _on_command(self, msg) -> None:
        target = np.array(msg.position, dtype=float)
        moving = bool(np.max(np.abs(target - self.q)) > 1e-3)
        self._sent("arm", (1.0 if moving else 0.0,), msg.header.stamp)
        if moving:
            xyz = self.arm.fkine(target)[:3, 3]
            stamps = [stamp for g, stamp in self.goals if np.linalg.norm(g - xyz) < 1e-4]
            self.moves.append(Move(time.monotonic(), self.clock.now_ns, stamps[-1] if stamps else None))
        self._target, self._speeds = target, np.maximum(np.array(msg.velocity, dtype=float), 1e-6)

    def _advance(self, dt: float) -> None:
        """The arm moves for ``dt`` s of simulated time towards its target, every joint arriving together."""
        if self._target is None:
            return
        left = self._target - self.q
        duration = float(np.max(np.abs(left) / self._speeds))
        if duration <= dt:
            self.q, self._target = self._target.copy(), None
        else:
            self.q = self.q + left * (dt / duration)

    def goal_at(self, angle: float) -> np.ndarray:
        """A point of a circle of radius 0.1 m in the plane x = 0.40 m, inside the workspace and reachable."""
        return np.array([0.40, 0.1 * math.cos(angle), 0.50 + 0.1 * math.sin(angle)])

    def command(self, stamp_ns: int) -> None:
        self._angle += 0.3  # 3 cm on: each goal a move of its own, a turn at each one
        xyz = self.goal_at(self._angle)
        msg = self._point()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, S)
        msg.header.frame_id = "base_link"
        msg.point.x, msg.point.y, msg.point.z = (float(v) for v in xyz)
        self.goals.append((xyz, stamp_ns))
        self.goal_pub.publish(msg)

    def publish_state(self) -> None:
        moving = self._target is not None
        rate = (self._target - self.q) if moving else np.zeros(6)
        msg = self._joints(name=self._names, position=[float(v) for v in self.q],
                           velocity=[float(v) for v in np.clip(rate, -1.0, 1.0)], effort=[])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(self.clock.now_ns, S)
        self.sim_joints_pub.publish(msg)

    def mark(self) -> int:
        return len(self.moves)

    def motions(self, mark: int) -> list[Move]:
        return self.moves[mark:]

    @staticmethod
    def stamp_of(motion: Move) -> int | None:
        return motion.goal_stamp_ns

    def arm_moving(self) -> bool:
        return self._target is not None

    def drive(self, what: str = "the driver moves the arm on fresh goals", timeout: float = 10.0) -> None:
        """Fresh goals streaming, until two moves to goals stamped from now on."""
        self.stamp_ns = lambda: self.clock.now_ns
        self.clock.running = self.streaming = True
        n, t0 = len(self.moves), self.clock.now_ns
        self.until(lambda: sum(mv.goal_stamp_ns is not None and mv.goal_stamp_ns >= t0 for mv in self.moves[n:]) >= 2,
                   timeout, what)
