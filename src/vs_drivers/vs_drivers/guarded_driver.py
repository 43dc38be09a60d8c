"""What every velocity driver node does with its CommandGuard and its backend, whatever it drives.

A mixin for the driver nodes (put it before ``Node``): they set ``self.guard`` (a
:class:`~vs_drivers.command_guard.CommandGuard`), ``self.backend`` (a
:class:`~vs_drivers.hardware_interface.HardwareInterface`) and ``held`` (what a stop holds, for the
log), and get the e-stop callback, the watchdog's hold, the hold of a robot fallen silent, the stamp
of the stops they send of their own accord, and a stop on exit.

A robot that stops reporting is held: a backend's ``read()`` is None while its device has not
reported for ``backend_timeout`` (s of wall time, default ``BACKEND_TIMEOUT_S``), and
``start_loops`` checks that on a steady clock, because a simulator that is stopped or dies stops
/clock too, and then no timer on simulated time runs: the guard trips (a fresh command resumes, once
the robot reports again) and the backend gets a stop at once, which a stopped simulator applies as it
resumes, before it steps on. Commands meanwhile are refused by the driver (answered with zeros). A
simulator waiting in lockstep is not silent: it repeats /clock (``hear_clock``).

A driver does not move until it knows the e-stop state (a restarted driver would otherwise answer
the commands streaming in before the latched ``true`` reached it). ``subscribe_e_stop`` declares
two parameters for that, on every node that calls it:

* ``e_stop.wait`` (s, default 0.5): with no e_stop sample and no latched e_stop publisher
  matched, how long discovery gets to find one, after the start and after the first command,
  before the e-stop is taken as released. A latched publisher that is matched holds the robot
  until its value comes, however long (the rule: vs_common.e_stop.EStopStart). Raise it
  where discovery is slow (several hosts, Wi-Fi).
* ``e_stop.required`` (bool, default false): true holds the robot until an e_stop sample is heard,
  however long: for a robot that must not run without a live e-stop source.
"""
from __future__ import annotations

from vs_runtime.interfaces import Clock as ClockMsg
from vs_runtime.ros import Clock, ClockType, Duration, QoSProfile, ReliabilityPolicy, Time
# E_STOP_DEFAULTS: what every driver declares through subscribe_e_stop, part of this module's API
from vs_common.e_stop import E_STOP_DEFAULTS, EStopWatch, subscribe_e_stop as subscribe_any_e_stop  # noqa: F401
from vs_drivers.command_guard import SilenceWatch, stop_on_exit
from vs_drivers.hardware_interface import HardwareInterface

# s of wall time without a report from the robot before it is held: as long as the Pioneer hardware
# backend gives the base's SIPs (vs_drivers.pioneer_hardware.SIP_SILENCE_S)
BACKEND_TIMEOUT_S = 1.0
EXIT_ACK_TIMEOUT_S = 0.5  # s an exiting driver waits for the readers to acknowledge its last stop


def hear_clock(node, watch: SilenceWatch) -> None:
    """Count each /clock message as a word from the simulator: one that waits in lockstep for the graph
    sends no state but repeats its clock (vs_sim.sim_node.HEARTBEAT_S): it is alive."""
    node.create_subscription(ClockMsg, "/clock", lambda _msg: watch.heard(),
                             QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))


def subscribe_e_stop(node, callback) -> EStopWatch:
    """:func:`vs_common.e_stop.subscribe_e_stop`; on a :class:`GuardedDriver` the guard then holds the robot
    until the e-stop state is known (see the module docstring)."""
    watch = subscribe_any_e_stop(node, callback)
    if isinstance(node, GuardedDriver):
        node.e_stop_watch = watch
        node.guard.await_e_stop(watch.start)
        watch.log_hold()
    return watch


class GuardedDriver:
    held = "the robot"

    def hold_stamp(self):
        """The stamp of a stop the driver sends of its own accord (CommandGuard.hold_stamp_ns)."""
        return Time(nanoseconds=self.guard.hold_stamp_ns()).to_msg()

    def on_e_stop(self, msg) -> None:
        """std_msgs/Bool on ``e_stop``: true stops and latches, false releases."""
        if self.guard.e_stop(msg.data):
            self.guard.call(lambda: self.backend.stop(self.hold_stamp()))

    def hold_if_tripped(self, now_ns: int) -> None:
        """Run the watchdog; while the robot must be held (tripped, nothing yet, e-stop, e-stop not
        known yet), send a stop."""
        watch = getattr(self, "e_stop_watch", None)
        if watch is not None:
            self.guard.e_stop_unknown(watch.latched_publishers())
        if self.guard.tick(now_ns):
            self.guard.call(lambda: self.backend.stop(self.hold_stamp()))

    def start_loops(self) -> None:
        """What every guarded driver runs, once its backend, guard and publishers exist: the e-stop's
        readers, its ``tick`` every control period (``publish_rate``) on the node's clock, the same period on
        the steady clock to hold the robot if its backend has fallen silent (see the module docstring: it
        runs when /clock does not), and its ``report`` every second."""
        subscribe_e_stop(self, self.on_e_stop)
        period_s = 1.0 / self.p["publish_rate"]
        self.create_timer(period_s, self.tick)
        self.create_timer(period_s, self.hold_if_silent, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.create_timer(1.0, self.report)

    def hold_if_silent(self) -> None:
        """A backend with no state (``read()`` None: silent, or not reported yet) trips the guard; the
        robot gets a stop as it trips (a stopped simulator applies it when it resumes)."""
        if self.backend.read() is None and self.guard.hold(f"no state from {self.held} for "
                                                            f"{self.p['backend_timeout']} s of wall time: stopping"):
            self.guard.call(lambda: self.backend.stop(self.hold_stamp()))

    def destroy_node(self) -> None:
        # the backend is absent when the node failed before it had one
        backend: HardwareInterface | None = getattr(self, "backend", None)
        stop_on_exit(backend, self.get_clock().now().to_msg(), self.get_logger(), self.held)
        # A stop sent over topics goes out after publish() returns (Fast DDS writes asynchronously), and a
        # writer destroyed before its readers have it loses it: 1 exit in 12 ended on a moving command.
        for pub in (backend.publishers if backend is not None else ()):
            if not pub.wait_for_all_acked(Duration(seconds=EXIT_ACK_TIMEOUT_S)):
                self.get_logger().warning(f"the stop on {pub.topic_name} was not acknowledged within "
                                          f"{EXIT_ACK_TIMEOUT_S} s")
        super().destroy_node()
