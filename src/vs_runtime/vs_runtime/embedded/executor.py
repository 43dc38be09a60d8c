"""Single-threaded executor with rclpy's spin semantics, on a Cyclone DDS wait set."""
from __future__ import annotations

import time

from cyclonedds.core import GuardCondition, WaitSet

from vs_runtime.embedded.context import Context, default_context

# Blocking waits are capped so that a signal (Ctrl-C) reaches Python promptly: a handler only runs
# when the main thread is back in the interpreter. Data still wakes the wait set at once.
_MAX_WAIT_S = 0.05


class ExternalShutdownException(Exception):
    """The context was shut down while spinning (rclpy.executors.ExternalShutdownException)."""


class SingleThreadedExecutor:
    def __init__(self, *, context: Context | None = None) -> None:
        self.context = context or default_context
        self._nodes: list = []
        self._waitset = None
        self._guard = None
        self._signature = None

    def add_node(self, node) -> bool:
        if node in self._nodes:
            return False
        self._nodes.append(node)
        return True

    def remove_node(self, node) -> None:
        if node in self._nodes:
            self._nodes.remove(node)

    def get_nodes(self) -> list:
        return list(self._nodes)

    def _rebuild(self) -> None:
        signature = tuple((id(n), n.entities_version) for n in self._nodes)
        if signature == self._signature and self._waitset is not None:
            return
        participant = self.context.participant
        if self._guard is not None:
            self.context.remove_wakeup(self._guard)
        self._waitset = WaitSet(participant)
        self._guard = GuardCondition(participant)
        self._waitset.attach(self._guard)
        self.context.add_wakeup(self._guard)
        for node in self._nodes:
            for sub in node.subscriptions:
                self._waitset.attach(sub.condition)
        self._signature = signature

    def spin_once(self, timeout_sec: float | None = None) -> None:
        if not self.context.ok():
            raise ExternalShutdownException()
        self._rebuild()
        timers = [t for n in self._nodes for t in n.timers]
        subs = [s for n in self._nodes for s in n.subscriptions]
        ready = [t for t in timers if t.is_ready()]
        if not ready:
            wait = _MAX_WAIT_S if timeout_sec is None or timeout_sec < 0 else min(timeout_sec, _MAX_WAIT_S)
            pending = [t.time_until_next_call() for t in timers if not t.clock.ros_time_is_active]
            pending = [p for p in pending if p is not None]
            if pending:
                wait = min(wait, max(0.0, min(pending) / 1e9))
            if wait > 0:
                self._waitset.wait(int(wait * 1e9))
            self._guard.set(False)
        for sub in subs:
            if sub._reader is None:
                continue
            for msg in sub.take():
                sub.callback(msg)
        for timer in timers:
            if timer.is_ready():
                timer.call()

    def spin(self) -> None:
        while self.context.ok():
            self.spin_once()
        raise ExternalShutdownException()

    def spin_until_future_complete(self, future, timeout_sec: float | None = None) -> None:
        deadline = None if timeout_sec is None else time.monotonic() + timeout_sec
        while self.context.ok() and not future.done():
            if deadline is not None and time.monotonic() >= deadline:
                return
            self.spin_once(timeout_sec=_MAX_WAIT_S)

    def shutdown(self, timeout_sec: float | None = None) -> bool:
        if self._guard is not None:
            self.context.remove_wakeup(self._guard)
        self._nodes = []
        return True
