"""Process faults in a running closed-loop graph, and what its driver then commands the robot.

A member of the MARCO or the stereo IBVS simulation graph (the controller, a detector, the
simulator) is stopped (SIGSTOP, then SIGCONT) or killed (SIGKILL) while the robot moves; a node of
ours beside the graph (vs_tools.demo.graph_run) records every command the driver sends the simulated
robot (``outputs``) with the wall time and the simulated time (/clock) of its arrival. A fault's
figure is the time from the signal until every output channel's newest command is all zeros.

What bounds it, from the graph's parameters (:class:`Bounds`): a dead or stopped controller or
detector leaves the lockstep simulator waiting for the answer to its frame, with simulated time
standing still, for ``lockstep.timeout`` (wall s); then it runs free, and the driver's
``watchdog_timeout`` (simulated s) stops a robot without commands. A stopped or dead simulator stops
/clock, so no watchdog on simulated time fires: the driver holds a robot whose simulator has sent
nothing for ``backend_timeout`` (wall s).
"""
from __future__ import annotations

import os
import signal
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from vs_runtime.rosargs import node_param_overrides, parse_ros_args
from vs_tools.launcher import NodeSpec, write_inline_params

VICTIMS = ("controller", "detector", "sim")
SIGNALS = {"SIGSTOP": signal.SIGSTOP, "SIGKILL": signal.SIGKILL}


@dataclass(frozen=True)
class GraphCase:
    """A scenario (config/launch/SCENARIO.launch.yaml), the node names that play each part, and the
    driver's topics to the simulated robot."""

    scenario: str
    namespace: str
    driver: str
    driver_module: str  # whose DEFAULTS hold the parameters the graph leaves unset
    parts: dict  # victim -> node name
    outputs: tuple  # (topic under the namespace, "twist" | "joints")


GRAPHS = {
    "marco": GraphCase("marco_sim", "/marco", "pioneer_driver", "vs_drivers.pioneer_driver_node",
                       {"controller": "marco_kinematics", "detector": "blob_detector", "sim": "sim"},
                       (("sim/cmd_vel", "twist"), ("sim/pan_tilt/cmd", "joints"))),
    "stereo_ibvs": GraphCase("stereo_ibvs_sim", "/stereo_ibvs", "arm_driver", "vs_drivers.arm_driver_node",
                             {"controller": "stereo_servo", "detector": "left_detector", "sim": "sim"},
                             (("sim/joint_velocity", "joints"),)),
}


def node_parameters(spec: NodeSpec, defaults: dict) -> dict:
    """The parameters the launcher gives the node of ``spec`` (as rcl resolves them), over ``defaults``."""
    with tempfile.TemporaryDirectory() as tmp:
        inline = write_inline_params(spec, Path(tmp))
        given = node_param_overrides([parse_ros_args(spec.ros_args(inline))],
                                     f"{spec.namespace.rstrip('/')}/{spec.name}")
    return {**defaults, **given}


@dataclass(frozen=True)
class Bounds:
    """What the graph's parameters allow a fault before the driver's output is zero."""

    watchdog_s: float  # driver, simulated s
    backend_s: float  # driver, wall s
    period_s: float  # driver's control period (its steady-clock check of the backend runs at it)
    max_age_s: float  # driver, max_command_age
    lockstep_s: float  # simulator, wall s
    free_rate: float  # simulated s per wall s once the simulator runs free
    frame_s: float  # simulator, camera.period
    step_s: float  # simulator, time_step: /clock advances by it

    @classmethod
    def of(cls, case: GraphCase, specs: list[NodeSpec]) -> "Bounds":
        import importlib

        from vs_sim.lockstep import FREE_RUNNING, LockstepGate
        from vs_sim.node_scenes import SCENES
        from vs_sim.sim_node import COMMON

        by_name = {s.name: s for s in specs}
        driver = node_parameters(by_name[case.driver], importlib.import_module(case.driver_module).DEFAULTS)
        given = node_parameters(by_name["sim"], {})
        sim = {**COMMON, **SCENES[given.get("scene", COMMON["scene"])].PARAMETERS, **given}
        free = LockstepGate(["any"], 1.0)  # its rule for the rate of free running
        free.state = FREE_RUNNING
        return cls(float(driver["watchdog_timeout"]), float(driver["backend_timeout"]),
                   1.0 / float(driver["publish_rate"]), float(driver["max_command_age"]),
                   float(sim["lockstep.timeout"]), free.rate(float(sim["real_time_factor"])),
                   float(sim["camera.period"]), float(sim["time_step"]))

    def wall_s(self, victim: str) -> float:
        """Wall s from the fault to a zero output: the simulator's silence (``sim``), or the lockstep
        time-out plus the watchdog in free running; plus a frame the simulator may still step on an
        answer already sent, and a control period."""
        if victim == "sim":
            return self.backend_s + self.period_s
        return self.lockstep_s + (self.frame_s + self.watchdog_s) / self.free_rate + self.period_s

    def sim_s(self, victim: str) -> float:
        """Simulated s from the fault to a zero output: none pass while the simulator is stopped; else
        the frame stepped on an answer already sent, the watchdog, and its control tick (on simulated time)."""
        return 0.0 if victim == "sim" else self.frame_s + self.watchdog_s + self.period_s

    def seen_sim_s(self, victim: str) -> float:
        """:meth:`sim_s` as this process's clock measures it: its /clock may lag the driver's by a frame,
        and the driver's tick on simulated time comes at the first /clock at or past it, up to a step late
        (CI: 0.587 s seen against a bound of 0.587 s without that step)."""
        return self.sim_s(victim) + self.frame_s + self.step_s

    def describe(self, victim: str) -> str:
        if victim == "sim":
            return f"backend_timeout {self.backend_s:g} s + a control period {self.period_s:g} s"
        return (f"lockstep.timeout {self.lockstep_s:g} s + (camera.period {self.frame_s:.3g} s + watchdog_timeout "
                f"{self.watchdog_s:g} s) / {self.free_rate:g} x real time + a control period {self.period_s:g} s")


@dataclass
class Sent:
    """One command the driver sent the simulated robot."""

    wall: float
    sim: float  # /clock as our node had it at arrival
    channel: str
    values: tuple
    stamp: float  # its header stamp, s: the camera frame it answers

    @property
    def moves(self) -> bool:
        return any(v != 0.0 for v in self.values)


@dataclass
class FaultResult:
    graph: str
    victim: str
    signal: str
    wall_s: float  # from the signal to a zero output
    sim_s: float
    bound_wall_s: float
    recovered_s: float | None = None  # wall s from SIGCONT to motion again (SIGSTOP only)


class FaultRun:
    """One running graph (``launcher``, ``node`` of vs_tools.demo.graph_run) under faults, recorded."""

    def __init__(self, name: str, launcher, node) -> None:
        from vs_runtime.interfaces import JointState, TwistStamped

        self.name, self.case = name, GRAPHS[name]
        self.launcher, self.node = launcher, node
        self.bounds = Bounds.of(self.case, launcher.specs)
        self.sent: list[Sent] = []
        self.channels = [topic for topic, _ in self.case.outputs]
        for topic, kind in self.case.outputs:
            if kind == "twist":
                node.create_subscription(TwistStamped, f"{self.case.namespace}/{topic}", self._twist(topic), 1000)
            else:
                node.create_subscription(JointState, f"{self.case.namespace}/{topic}", self._joints(topic), 1000)

    def _record(self, channel: str, values, stamp) -> None:
        self.sent.append(Sent(time.monotonic(), self.node.sim_time, channel, tuple(values),
                              stamp.sec + stamp.nanosec * 1e-9))

    def _twist(self, channel: str) -> Callable:
        return lambda m: self._record(channel, (m.twist.linear.x, m.twist.angular.z), m.header.stamp)

    def _joints(self, channel: str) -> Callable:
        return lambda m: self._record(channel, m.velocity, m.header.stamp)

    # -- what the driver commands ------------------------------------------------------------------
    def _newest(self, since: int) -> list[Sent | None]:
        return [next((s for s in reversed(self.sent[since:]) if s.channel == c), None) for c in self.channels]

    def moving(self, since: int = 0) -> bool:
        """Some channel's newest command (after index ``since``) moves the robot."""
        return any(s is not None and s.moves for s in self._newest(since))

    def at_rest(self, since: int) -> bool:
        """Every channel has had a command after index ``since``, and its newest is all zeros."""
        return all(s is not None and not s.moves for s in self._newest(since))

    def pid(self, victim: str) -> int:
        return self.launcher.procs[f"{self.case.namespace.strip('/')}/{self.case.parts[victim]}"].pid

    def _log_tail(self, chars: int = 2500) -> str:
        """The end of what the graph has printed so far (the launcher's log file), or why there is none."""
        name = getattr(self.launcher.out, "name", None)
        try:
            return Path(name).read_text()[-chars:] if isinstance(name, str) else "(the launcher logs to a stream)"
        except OSError as exc:
            return f"(the launcher's log {name}: {exc})"

    def take_delivered(self, most: int = 20) -> None:
        """Run the callbacks of what has already reached our node (up to ``most``), without waiting."""
        from vs_runtime.ros import spin_once

        for _ in range(most):
            spin_once(self.node, timeout_sec=0.0)

    def spin_until(self, predicate, timeout: float, what: str, invariant=None) -> float:
        """Spin until ``predicate()``; returns the wall s it took. AssertionError naming ``what`` after
        ``timeout`` s or when ``invariant()`` (a string: what broke, "" while it holds) says so."""
        from vs_runtime.ros import spin_once

        start = time.monotonic()
        while True:
            broken = invariant() if invariant is not None else ""
            if broken:
                raise AssertionError(f"{self.name}: {broken}, while waiting for: {what}")
            if predicate():
                return time.monotonic() - start
            if time.monotonic() - start > timeout:
                # the graph's own words say which link went quiet (once: a controller silent for 60 s after
                # SIGCONT, with no lockstep resumption in the simulator's log)
                raise AssertionError(f"{self.name}: not within {timeout:g} s: {what} (sim {self.node.sim_time:.3f} s, "
                                     f"{len(self.sent)} driver commands seen); graph log:\n{self._log_tail()}")
            spin_once(self.node, timeout_sec=0.01)

    # -- one fault ------------------------------------------------------------------------------
    def fault(self, victim: str, sig: str, slack_s: float, hold_s: float = 0.5,
              recover_timeout: float = 60.0) -> FaultResult:
        """Apply ``sig`` to ``victim`` while the robot moves; wait for a zero output (for the simulator,
        within its bound plus ``slack_s`` of wall time; else within its bound in simulated time), hold the fault ``hold_s`` more (nothing may move), then, for
        SIGSTOP, SIGCONT and wait until the loop moves the robot again. Nothing may move on a stale
        frame (:meth:`stale`) from the fault on.

        An expectation that breaks raises AssertionError; the times are returned either way they held.
        """
        bound = self.bounds.wall_s(victim)
        self.spin_until(lambda: self.moving(), recover_timeout, "the robot is driven before the fault")
        if sig == "SIGKILL":
            next(s for s in self.launcher.specs if s.name == self.case.parts[victim]).required = False
        n, wall0, sim0 = len(self.sent), time.monotonic(), self.node.sim_time
        os.kill(self.pid(victim), SIGNALS[sig])
        sim_bound = self.bounds.seen_sim_s(victim)

        def in_bounds() -> str:
            # wall time: the deadline a loaded machine may need; simulated time: the bound itself (a machine
            # that cannot simulate at the real-time factor takes longer in wall time, not in simulated time)
            ran = self.node.sim_time - sim0
            if ran > sim_bound and not self.at_rest(n):
                # our node takes one message per spin: a /clock past the bound may have been taken while the
                # stop, sent before it, waited behind it (CI, loaded: 0.597 s seen against 0.590 s)
                self.take_delivered()
                if not self.at_rest(n):
                    return f"simulated time ran {ran:.3f} s past the fault, beyond {sim_bound:.3f} s, without a stop"
            return self.stale(n)

        self.spin_until(lambda: self.at_rest(n), bound + slack_s if victim == "sim" else recover_timeout,
                        f"{sig} of the {victim}: every output zero within {self.bounds.describe(victim)} "
                        f"(+ {slack_s:g} s of slack)", invariant=in_bounds)
        stop = max((s for s in self.sent[n:]), key=lambda s: s.wall)
        result = FaultResult(self.name, victim, sig, stop.wall - wall0, stop.sim - sim0, bound)
        k = len(self.sent)

        def nothing_moves() -> str:
            moved = [s for s in self.sent[k:] if s.moves]
            return f"{len(moved)} moving command(s) after the stop, first {moved[0]}" if moved else ""

        end = time.monotonic() + hold_s
        self.spin_until(lambda: time.monotonic() >= end, hold_s + 5.0, f"the {victim} held by {sig}",
                        invariant=nothing_moves)
        if sig != "SIGSTOP":
            return result
        os.kill(self.pid(victim), signal.SIGCONT)
        result.recovered_s = self.spin_until(lambda: self.moving(k), recover_timeout,
                                             f"the loop moves the robot again after SIGCONT of the {victim}",
                                             invariant=lambda: self.stale(n))
        return result

    def stale(self, since: int) -> str:
        """What moved the robot, after index ``since``, on a frame older than ``max_command_age`` when it
        arrived ("" if nothing did). /clock as our node has it may be ahead of the driver's by the frame
        the simulator steps on the answer: that much more is allowed."""
        limit = self.bounds.max_age_s + self.bounds.frame_s
        old = [s for s in self.sent[since:] if s.moves and s.sim - s.stamp > limit + 1e-9]
        return f"{len(old)} moving command(s) on frames older than {limit:.3f} s, first {old[0]}" if old else ""
