"""The simulator's lockstep: whether simulated time may run on, and how fast (no middleware here).

In lockstep, simulated time stops after each camera frame until every lockstep topic has answered it
with a message stamped exactly with the frame's time. A frame unanswered for ``timeout`` wall seconds
switches to free running, at the real-time factor, until the graph answers a frame in full again. Until
the graph has answered its first frame, an unanswered frame only lets the next one go, still in
lockstep, for up to ``startup_timeout``: a graph coming up on a loaded machine (Python imports, DDS
discovery along the chain) took more than 5 s, and time run free meanwhile would be time the controller
never saw; and a first frame or its answer may be lost while discovery is one-sided (a writer that has
not matched its reader yet sends it nothing), so waiting on that one frame could last for ever. No robot
moves before the graph answers, so the wait costs no safety.
The simulator node (vs_sim.sim_node) feeds the gate its frames, the answers' stamps and the wall clock.
"""
from __future__ import annotations

import math

LOCKSTEP, FREE_RUNNING = "lockstep", "free_running"


class LockstepGate:
    """Whether simulated time may run on, from the camera frames published and the answers received.

    In lockstep, time stops after each frame until every topic has answered it: a message stamped
    exactly with the frame's time. A frame unanswered for ``timeout`` wall seconds switches to free
    running: frames are no longer waited for (a dead graph would otherwise get one frame per time-out,
    and a watchdog on simulated time would take minutes of wall time to fire), but the gate keeps
    track of the last ``memory`` frames, the one that timed out among them; the first of them answered
    on every topic switches back to lockstep for the frames that follow. Wall times are in seconds,
    stamps in nanoseconds.
    """

    def __init__(self, topics: list[str], timeout: float, memory: int = 100,
                 startup_timeout: float | None = None) -> None:
        if not topics:
            raise ValueError("a lockstep gate needs at least one topic")
        startup_timeout = timeout if startup_timeout is None else startup_timeout
        for name, value in (("lockstep.timeout", timeout), ("lockstep.startup_timeout", startup_timeout)):
            if not (value > 0 and math.isfinite(value)):
                raise ValueError(f"{name} must be a finite number of seconds > 0, got {value}")
        if memory < 1:
            raise ValueError(f"memory must be at least one frame, got {memory}")
        self.topics = tuple(topics)
        self.timeout = float(timeout)
        self.startup_timeout = float(startup_timeout)
        self.started = False  # whether the graph has answered a frame in full yet
        self.first_frame_at: float | None = None  # wall time of the first frame
        self.startup_skips = 0  # frames let go unanswered while the graph came up
        self.memory = memory
        self.state = LOCKSTEP
        self.timeouts = 0
        self.awaiting: dict[str, int] = {}  # lockstep: topic -> stamp of the frame it has not answered yet
        self.awaiting_since = 0.0
        self.unanswered: dict[int, set[str]] = {}  # free running: frame stamp -> topics yet to answer it
        self.free_since = 0.0
        self.silent: list[str] = []  # the topics that did not answer the frame that timed out

    def frame(self, stamp_ns: int, now: float) -> None:
        """A frame of time ``stamp_ns`` has been published at wall time ``now``."""
        if self.state == LOCKSTEP:
            self.awaiting = dict.fromkeys(self.topics, stamp_ns)
            self.awaiting_since = now
            if self.first_frame_at is None:
                self.first_frame_at = now
            return
        self.unanswered[stamp_ns] = set(self.topics)
        while len(self.unanswered) > self.memory:
            del self.unanswered[next(iter(self.unanswered))]  # dicts keep order: the oldest first

    def answer(self, topic: str, stamp_ns: int) -> bool:
        """A message on ``topic`` stamped ``stamp_ns``; True if it brought the gate back to lockstep.

        Only a frame's exact stamp counts: a stop a driver sends of its own accord carries an older one.
        """
        if self.state == LOCKSTEP:
            if self.awaiting.get(topic) == stamp_ns:
                del self.awaiting[topic]
                self.started = self.started or not self.awaiting
            return False
        waiting = self.unanswered.get(stamp_ns)
        if waiting is None:
            return False
        waiting.discard(topic)
        if waiting:
            return False
        # answered in full: the graph is back, and the next frame is waited for again
        self.state, self.unanswered, self.started = LOCKSTEP, {}, True
        return True

    def blocked(self, now: float) -> bool:
        """Whether simulated time must stand still at wall time ``now``; past the time-out, switches to
        free running (see :attr:`state`, :attr:`timeouts`) and returns False."""
        if self.state == FREE_RUNNING or not self.awaiting:
            return False
        if now - self.awaiting_since < self.timeout:
            return True
        if not self.started and now - self.first_frame_at < self.startup_timeout:
            self.startup_skips += 1  # the next frame goes out, still in lockstep
            self.awaiting = {}
            return False
        self.timeouts += 1
        self.silent = sorted(self.awaiting)
        stamp = next(iter(self.awaiting.values()))
        self.state, self.free_since = FREE_RUNNING, now
        self.unanswered = {stamp: set(self.awaiting)}  # a slow graph's late answer to it counts too
        self.awaiting = {}
        return False

    def rate(self, real_time_factor: float) -> float:
        """Simulated seconds per wall second for a simulator asked for ``real_time_factor`` (0: as fast
        as lockstep allows). Free running, 0 is 1: with nobody answering there is nothing to wait for,
        and unbounded speed would let the robot drive on for simulated seconds before a watchdog's
        stop (sent on /clock's news) could reach it."""
        if real_time_factor <= 0 and self.state == FREE_RUNNING:
            return 1.0
        return real_time_factor
