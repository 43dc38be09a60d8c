"""The e-stop as every node that moves a robot, or sequences one, hears it: the start-up rule and the readers.

Plain rule (:class:`EStopStart`, no middleware) and the node side (:class:`EStopWatch`,
:func:`subscribe_e_stop`). The drivers' guard builds on them (vs_drivers.guarded_driver); a node that is
not a driver but must not advance while the e-stop is on or unknown (the I.Ca.Ro. task) uses them as
they are, without depending on the drivers' package.
"""
from __future__ import annotations

import math
import time
from typing import Callable

from vs_runtime.interfaces import Bool
from vs_runtime.ros import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_latched

# Three readers, because each alone misses one kind of e-stop. Only a transient-local reader gets a
# latched value published before the driver started. A reliable, volatile one gets `ros2 topic pub`
# (reliable, volatile) even when the writer matches it before it has matched the writer: the writer
# repairs the sample. A best-effort, volatile one matches every writer, a best-effort panel included;
# alone it would lose a single reliable sample sent in that discovery gap.
E_STOP_QOS = (qos_profile_latched,
              QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE),
              QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE))

E_STOP_DEFAULTS = {"e_stop.wait": 0.5, "e_stop.required": False}


class EStopStart:
    """Whether a driver that has just started knows the e-stop state (``known``), and why not yet.

    DDS never says that no e-stop publisher exists, only which ones discovery has found so far
    (finding one participant took from 2 ms to 1.6 s on a loaded host), nor that a writer it found
    has no latched value for it (a value took up to 0.37 s after its writer matched). So:

    * the first e_stop sample makes the state known, whatever it says;
    * while a latched (transient-local) e_stop writer is matched and no sample has come, the
      robot is held, however long: that writer's value is on its way, or it has never published
      and its state is unknown (a latched e-stop publisher must publish its state). ``waiting``
      says so, for the log;
    * with no latched writer matched, the e-stop is taken as released once ``wait_s`` has passed
      since the start and since the first command arrived: the commands' arrival shows discovery
      has reached their sender (an e-stop publisher in the same process is matched by then) and is
      under way with the other participants; ``wait_s`` is what those get. A robot cannot move
      before its first command, so this costs ``wait_s`` of latency once. A volatile e_stop
      publisher holds nothing back: it has no value for a reader that joins, its next sample counts
      when it comes.

    With ``required``, only a sample will do: a robot that must not run without a live e-stop
    source waits for one however long. (Two e-stop publishers that disagree are taken in the order
    their samples arrive, as ever.)

    ``clock`` gives nanoseconds of a steady clock: discovery runs in wall time whatever the ROS clock
    does (a simulated one may not even run yet at start).
    """

    def __init__(self, wait_s: float, required: bool, clock: Callable[[], int] = time.monotonic_ns) -> None:
        if not (math.isfinite(wait_s) and wait_s >= 0):
            raise ValueError(f"e_stop.wait must be a finite number of seconds >= 0, got {wait_s}")
        self.wait_s = wait_s
        self.required = bool(required)
        self._clock = clock
        self._start_ns = clock()
        self._wait_ns = int(wait_s * 1e9)
        self._first_command_ns: int | None = None
        self.known = False
        self.reason = ""  # "heard", or why the e-stop was taken as released
        self.waiting = ""  # why it is still held once the wait is over, "" otherwise

    def heard(self) -> None:
        """An e_stop sample arrived: the state is what it says."""
        if not self.known:
            self.known, self.reason, self.waiting = True, "heard", ""

    def commanded(self) -> None:
        """A command arrived (valid or not): its sender has been discovered."""
        if self._first_command_ns is None:
            self._first_command_ns = self._clock()

    def poll(self, latched_publishers: int) -> bool:
        """True once the state is known; ``latched_publishers``: latched e_stop writers matched now."""
        if self.known:
            return True
        now = self._clock()
        if now - self._start_ns < self._wait_ns:
            return False
        if self.required:
            self.waiting = "e_stop.required: holding until an e_stop sample comes"
        elif latched_publishers:
            self.waiting = (f"{latched_publishers} latched e_stop publisher(s) matched, none has sent its value: "
                            "holding until one does")
        elif self._first_command_ns is not None and now - self._first_command_ns >= self._wait_ns:
            self.known, self.waiting = True, ""
            self.reason = (f"no latched e_stop publisher found {(now - self._first_command_ns) / 1e9:.2f} s after "
                           f"the first command, {(now - self._start_ns) / 1e9:.2f} s after the start")
        return self.known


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
    It gets the e-stop as the readers know it together: on while any reader's last sample says on. The
    node asks the returned watch (``known()``, after ``start.commanded()`` on each command) before it
    moves, and says so (``log_hold()``).
    """
    return EStopWatch(node, callback)
