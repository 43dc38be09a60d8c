"""What every velocity driver node does with its CommandGuard and its backend, whatever it drives.

A mixin for the driver nodes (put it before ``Node``): they set ``self.guard`` (a
:class:`~vs_drivers.command_guard.CommandGuard`), ``self.backend`` (with ``stop(stamp)`` and
``close()``) and ``held`` (what a stop holds, for the log), and get the e-stop callback, the
watchdog's hold, the hold of a robot fallen silent, the stamp of the stops they send of their own
accord, and a stop on exit.

A robot that stops reporting is held: a backend's ``state()`` is None while its device has not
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
  until its value comes, however long (the rule: vs_drivers.command_guard.EStopStart). Raise it
  where discovery is slow (several hosts, Wi-Fi).
* ``e_stop.required`` (bool, default false): true holds the robot until an e_stop sample is heard,
  however long: for a robot that must not run without a live e-stop source.
"""
from __future__ import annotations

from vs_runtime.interfaces import Bool, Clock as ClockMsg
from vs_runtime.ros import Clock, ClockType, Duration, DurabilityPolicy, QoSProfile, ReliabilityPolicy, Time, qos_profile_latched
from vs_drivers.command_guard import EStopStart, SilenceWatch, stop_on_exit

# Three readers, because each alone misses one kind of e-stop. Only a transient-local reader gets a
# latched value published before the driver started. A reliable, volatile one gets `ros2 topic pub`
# (reliable, volatile) even when the writer matches it before it has matched the writer: the writer
# repairs the sample. A best-effort, volatile one matches every writer, a best-effort panel included;
# alone it would lose a single reliable sample sent in that discovery gap.
E_STOP_QOS = (qos_profile_latched,
              QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE),
              QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE))


E_STOP_DEFAULTS = {"e_stop.wait": 0.5, "e_stop.required": False}
# s of wall time without a report from the robot before it is held: as long as the Pioneer hardware
# backend gives the base's SIPs (vs_drivers.pioneer_hardware.SIP_SILENCE_S)
BACKEND_TIMEOUT_S = 1.0
EXIT_ACK_TIMEOUT_S = 0.5  # s an exiting driver waits for the readers to acknowledge its last stop


def hear_clock(node, watch: SilenceWatch) -> None:
    """Count each /clock message as a word from the simulator: one that waits in lockstep for the graph
    sends no state but repeats its clock (vs_sim.sim_node.HEARTBEAT_S): it is alive."""
    node.create_subscription(ClockMsg, "/clock", lambda _msg: watch.heard(),
                             QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))


class EStopWatch:
    """The e_stop readers of one node and what it knows of the e-stop since it started (``start``)."""

    def __init__(self, node, callback) -> None:
        for name, default in E_STOP_DEFAULTS.items():
            if not node.has_parameter(name):
                node.declare_parameter(name, default)
        wait, required = (node.get_parameter(name).value for name in E_STOP_DEFAULTS)
        self.start = EStopStart(float(wait), bool(required))
        self._log = node.get_logger()
        self._callback = callback
        # The last value each reader heard. A sample reaches every reader its writer matches, in no set order
        # between readers: a release that one reader delivers late must not undo a stop that another has
        # delivered since. So the e-stop is on while any reader's last value is on.
        self._last: list[bool | None] = [None] * len(E_STOP_QOS)
        self._readers = [node.create_subscription(Bool, "e_stop", lambda msg, i=i: self._on_sample(i, msg), qos)
                         for i, qos in enumerate(E_STOP_QOS)]

    def log_hold(self) -> None:
        """Say, once at start, that the node holds still until it knows the e-stop, and for how long."""
        self._log.info("waiting to hear e_stop: holding still until a sample comes (e_stop.required)"
                       if self.start.required else
                       f"waiting to hear e_stop: holding still until a sample comes, or {self.start.wait_s} s pass "
                       "after the first command with no latched e_stop publisher found")

    def _on_sample(self, reader: int, msg) -> None:
        self._last[reader] = bool(msg.data)
        self.start.heard()
        self._callback(Bool(data=any(value for value in self._last if value is not None)))

    def latched_publishers(self) -> int:
        """Latched e_stop writers matched with the transient-local reader: the ones with a value to deliver."""
        return self._readers[0].get_publisher_count()

    def known(self) -> bool:
        """Whether the e-stop state is known yet (for a node without a CommandGuard); logs as the guard does."""
        if self.start.known:
            return True
        said = self.start.waiting
        if self.start.poll(self.latched_publishers()):
            self._log.warning(f"e_stop taken as released: {self.start.reason}")
        elif self.start.waiting != said:
            self._log.warning(f"e_stop not known yet: {self.start.waiting}")
        return self.start.known


def subscribe_e_stop(node, callback) -> EStopWatch:
    """``e_stop`` (std_msgs/Bool) from any publisher a user is likely to use, latched ones included.

    A sample arrives on every reader it matches: ``callback`` must take a repeated value as it takes one.
    It gets the e-stop as the readers know it together: on while any reader's last sample says on.
    On a :class:`GuardedDriver`, the guard then holds the robot until the e-stop state is known (see
    the module docstring); another node asks the returned watch (``known()``, after ``start.commanded()``
    on each command) before it moves, and says so (``log_hold()``).
    """
    watch = EStopWatch(node, callback)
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
        """A backend with no state (``state()`` None: silent, or not reported yet) trips the guard; the
        robot gets a stop as it trips (a stopped simulator applies it when it resumes)."""
        if self.backend.state() is None and self.guard.hold(f"no state from {self.held} for "
                                                            f"{self.p['backend_timeout']} s of wall time: stopping"):
            self.guard.call(lambda: self.backend.stop(self.hold_stamp()))

    def destroy_node(self) -> None:
        # the backend is absent when the node failed before it had one
        backend = getattr(self, "backend", None)
        stop_on_exit(backend, self.get_clock().now().to_msg(), self.get_logger(), self.held)
        # A stop sent over topics goes out after publish() returns (Fast DDS writes asynchronously), and a
        # writer destroyed before its readers have it loses it: 1 exit in 12 ended on a moving command.
        for pub in getattr(backend, "publishers", ()):
            if not pub.wait_for_all_acked(Duration(seconds=EXIT_ACK_TIMEOUT_S)):
                self.get_logger().warning(f"the stop on {pub.topic_name} was not acknowledged within "
                                          f"{EXIT_ACK_TIMEOUT_S} s")
        super().destroy_node()
