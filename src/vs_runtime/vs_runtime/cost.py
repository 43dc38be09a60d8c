"""What each node costs, on /diagnostics: CPU time per callback, calls, drops, and its process's CPU.

Every node built from ``vs_runtime.ros.Node`` gets this without code of its own: that class is
:class:`CostAccounting` mixed into the runtime's node (rclpy's or the embedded one). Each subscription
and timer callback is timed on the thread CPU clock (what the callback burnt, not its waits for the GIL
or for I/O) and on the wall clock; the process's CPU (getrusage) adds what DDS's own threads and the
deserialisation cost. Once a second on the steady clock (sim time may stall or race) one status,
``<node fqn>: cost``, goes out. ``VS_NODE_COST=off`` leaves a node unaccounted, for
bench/bench_node_cost.py to measure what the accounting costs.

Drops are the messages a publisher sent that the callback never got: gaps in the publisher's sequence
numbers, which rclpy hands over with each message (Fast DDS fills them in). Fast DDS's own message_lost
event undercounts: a burst of 2000 into a slow best-effort reader, 60 taken, 1940 gaps, 1186 "lost",
as a full KEEP_LAST queue overwrites without an event. Cyclone DDS gives Python no sequence numbers,
and its sample_lost status stayed 0 in the same burst (1617 dropped): the embedded runtime says so
rather than publish a 0.
"""
from __future__ import annotations

import inspect
import os
import resource
import time
from dataclasses import dataclass, field
from typing import Any, Callable

REPORT_PERIOD_S = 1.0
STATUS_SUFFIX = ": cost"
ENV_VAR = "VS_NODE_COST"
NOT_REPORTED = "not reported"
# the keys of one callback's figures are "<label>: <field>"
CALLS, CPU_MS, WALL_MS, MEAN_MS, MAX_MS, DROPS = "calls", "cpu ms", "wall ms", "cpu ms/call", "cpu ms/call max", "drops"
# /clock's drops are ticks the next one overwrote in a queue of 1, as the time source asks: no lost work, no WARN
SUPERSEDED, CLOCK_TOPIC = "superseded", "/clock"
PROCESS_CPU_PCT, PROCESS_CPU_S, UPTIME_S = "process cpu %", "process cpu s", "uptime s"


def enabled() -> bool:
    value = os.environ.get(ENV_VAR, "on").strip().lower()
    if value not in ("on", "off", "1", "0", ""):
        raise ValueError(f"{ENV_VAR}={value!r}: expected on or off")
    return value not in ("off", "0")


def process_cpu_ns() -> int:
    """User and system CPU of every thread of this process so far."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return int((usage.ru_utime + usage.ru_stime) * 1e9)


class CallbackCost:
    """One callback's calls and times: totals since it was made, mean and max over the last report."""

    def __init__(self, label: str) -> None:
        self.label = label
        self.calls = self.cpu_ns = self.wall_ns = 0
        self._window_calls = self._window_cpu_ns = self._window_max_ns = 0

    def add(self, cpu_ns: int, wall_ns: int) -> None:
        self.calls += 1
        self.cpu_ns += cpu_ns
        self.wall_ns += wall_ns
        self._window_calls += 1
        self._window_cpu_ns += cpu_ns
        self._window_max_ns = max(self._window_max_ns, cpu_ns)

    def values(self) -> dict[str, str]:
        """Its figures for one report; the window starts again."""
        n = self._window_calls
        figures = {CALLS: str(self.calls), CPU_MS: f"{self.cpu_ns / 1e6:.3f}", WALL_MS: f"{self.wall_ns / 1e6:.3f}",
                   MEAN_MS: f"{self._window_cpu_ns / n / 1e6:.4f}" if n else "-",
                   MAX_MS: f"{self._window_max_ns / 1e6:.4f}" if n else "-"}
        self._window_calls = self._window_cpu_ns = self._window_max_ns = 0
        return {f"{self.label}: {k}": v for k, v in figures.items()}


class SubscriptionCost(CallbackCost):
    """A subscription's, with its drops counted from the publisher's sequence numbers where there are any."""

    def __init__(self, label: str, publisher_count: Callable[[], int] | None = None, no_drops: str = "",
                 drops_key: str = DROPS) -> None:
        super().__init__(label)
        self.drops = 0
        self.drops_key = drops_key  # SUPERSEDED for /clock
        self.publisher_count = publisher_count  # set once the subscription exists
        self.no_drops = no_drops  # why drops are not counted; empty while they are
        self._last_seq: int | None = None
        self._reported_drops = 0

    def sequence(self, seq: int | None) -> None:
        if self.no_drops:
            return
        if not seq:  # rmw's "unsupported" (rmw_cyclonedds_cpp under rclpy)
            self.no_drops = f"{NOT_REPORTED} (the middleware gives no sequence numbers)"
        elif self._last_seq is not None and seq <= self._last_seq:
            # a restarted publisher starts again from 1; two publishers interleave, and with no writer id
            # in rclpy's message info their numbers cannot be told apart
            if self.publisher_count is not None and self.publisher_count() > 1:
                self.no_drops = f"{NOT_REPORTED} (several publishers)"
        elif self._last_seq is not None:
            self.drops += seq - self._last_seq - 1
        self._last_seq = seq

    def new_drops(self) -> int:
        """Drops (not superseded /clock ticks) since the last call."""
        new, self._reported_drops = self.drops - self._reported_drops, self.drops
        return 0 if self.no_drops or self.drops_key != DROPS else new

    def values(self) -> dict[str, str]:
        return {**super().values(), f"{self.label}: {self.drops_key}": self.no_drops or str(self.drops)}


def _takes_message_info(callback: Callable) -> bool:
    """Whether rclpy would hand ``callback`` (message, message info): as rclpy.Subscription decides it."""
    try:
        inspect.signature(callback).bind(object())
        return False
    except TypeError:
        return True


def timed(cost: CallbackCost, callback: Callable) -> Callable:
    """``callback`` with its thread CPU and wall time added to ``cost``, also when it raises."""
    cpu_clock, wall_clock = time.thread_time_ns, time.perf_counter_ns

    def counted(*args: Any) -> Any:
        wall, cpu = wall_clock(), cpu_clock()  # the wall interval holds the CPU one
        try:
            return callback(*args)
        finally:
            cost.add(cpu_clock() - cpu, wall_clock() - wall)

    return counted


def timed_with_sequence(cost: SubscriptionCost, callback: Callable) -> Callable:
    """rclpy's form of :func:`timed` for a subscription: it takes the message info (two parameters) to
    count gaps in the publisher's sequence numbers, and passes it on only to a callback that wants it."""
    inner = timed(cost, callback)
    wants_info = _takes_message_info(callback)

    def counted(msg: Any, info: dict) -> Any:
        cost.sequence(info.get("publication_sequence_number"))
        return inner(msg, info) if wants_info else inner(msg)

    return counted


class CostAccounting:
    """Mixed into the runtime's Node by vs_runtime.ros: accounts every subscription and timer made
    through it and reports them once a second. Its own report timer and publisher are not accounted."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self._costs: list[CallbackCost] = []  # before the node's own init, which may subscribe to /clock
        self._cost_on = enabled()
        super().__init__(*args, **kwargs)
        if not self._cost_on:
            return
        from vs_runtime.diagnostics import DIAGNOSTICS_TOPIC
        from vs_runtime.interfaces import DiagnosticArray
        from vs_runtime.ros import Clock, ClockType

        self._cost_since = (time.perf_counter_ns(), process_cpu_ns())
        self._cost_last = self._cost_since
        self._cost_pub = super().create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        super().create_timer(REPORT_PERIOD_S, self._publish_cost, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def create_subscription(self, msg_type: type, topic: str, callback: Callable, qos_profile: Any,
                            **kwargs: Any) -> Any:
        if not self._cost_on:
            return super().create_subscription(msg_type, topic, callback, qos_profile, **kwargs)
        from vs_runtime.ros import RUNTIME

        name = self.resolve_topic_name(topic)
        drops_key = SUPERSEDED if name == CLOCK_TOPIC else DROPS
        if RUNTIME == "rclpy":
            cost = SubscriptionCost(self._cost_label(f"sub {name}"), drops_key=drops_key)
            counted = timed_with_sequence(cost, callback)
        else:
            cost = SubscriptionCost(self._cost_label(f"sub {name}"), drops_key=drops_key,
                                    no_drops=f"{NOT_REPORTED} (Cyclone DDS gives no sequence numbers)")
            counted = timed(cost, callback)
        sub = super().create_subscription(msg_type, topic, counted, qos_profile, **kwargs)
        cost.publisher_count = sub.get_publisher_count
        self._costs.append(cost)
        return sub

    def create_timer(self, timer_period_sec: float, callback: Callable, *args: Any, **kwargs: Any) -> Any:
        if not self._cost_on:
            return super().create_timer(timer_period_sec, callback, *args, **kwargs)
        name = getattr(callback, "__name__", type(callback).__name__)
        cost = CallbackCost(self._cost_label(f"timer {timer_period_sec:g} s {name}"))
        timer = super().create_timer(timer_period_sec, timed(cost, callback), *args, **kwargs)
        self._costs.append(cost)
        return timer

    def _cost_label(self, label: str) -> str:
        """``label``, or ``label #2``, ``#3``... where the node has one of that name already."""
        taken = {c.label for c in self._costs}
        unique, n = label, 1
        while unique in taken:
            n += 1
            unique = f"{label} #{n}"
        return unique

    def _publish_cost(self) -> None:
        from vs_runtime.diagnostics import OK, WARN, diagnostic_array

        wall, cpu = time.perf_counter_ns(), process_cpu_ns()
        cpu_pct = 100.0 * (cpu - self._cost_last[1]) / max(1, wall - self._cost_last[0])
        self._cost_last = (wall, cpu)
        values = {PROCESS_CPU_PCT: f"{cpu_pct:.1f}", PROCESS_CPU_S: f"{cpu / 1e9:.3f}",
                  UPTIME_S: f"{(wall - self._cost_since[0]) / 1e9:.3f}"}
        dropped = sum(c.new_drops() for c in self._costs if isinstance(c, SubscriptionCost))
        for cost in self._costs:
            values.update(cost.values())
        message = f"process cpu {cpu_pct:.1f} %" + (f", {dropped} dropped since the last report" if dropped else "")
        self._cost_pub.publish(diagnostic_array(self.get_clock().now().to_msg(),
                                                self.get_fully_qualified_name() + STATUS_SUFFIX,
                                                WARN if dropped else OK, message, values))


@dataclass
class CallbackFigures:
    """One callback's figures in one report, read back."""

    calls: int = 0
    cpu_ms: float = 0.0
    wall_ms: float = 0.0
    mean_ms: float | None = None  # over the report's window; None: no call in it
    max_ms: float | None = None
    drops: int | str | None = None  # None: not a subscription, or /clock (its are SUPERSEDED); str: why not counted


@dataclass
class NodeCost:
    """One ``<node>: cost`` status read back (from a live message or a recording)."""

    node: str
    cpu_pct: float
    cpu_s: float
    uptime_s: float
    callbacks: dict[str, CallbackFigures] = field(default_factory=dict)


def _number(text: str) -> float | None:
    return None if text == "-" else float(text)


def parse_status(status: Any) -> NodeCost | None:
    """The cost a DiagnosticStatus reports, or None if it is not a cost status."""
    if not status.name.endswith(STATUS_SUFFIX):
        return None
    values = {kv.key: kv.value for kv in status.values}
    try:
        cost = NodeCost(status.name[:-len(STATUS_SUFFIX)], float(values[PROCESS_CPU_PCT]),
                        float(values[PROCESS_CPU_S]), float(values[UPTIME_S]))
        for key, text in values.items():
            label, sep, what = key.rpartition(": ")
            if not sep:
                continue
            figures = cost.callbacks.setdefault(label, CallbackFigures())
            if what == CALLS:
                figures.calls = int(text)
            elif what in (CPU_MS, WALL_MS, MEAN_MS, MAX_MS):
                setattr(figures, {CPU_MS: "cpu_ms", WALL_MS: "wall_ms", MEAN_MS: "mean_ms", MAX_MS: "max_ms"}[what],
                        _number(text))
            elif what == DROPS:
                figures.drops = int(text) if text.isdigit() else text
    except (KeyError, ValueError) as exc:
        raise ValueError(f"{status.name}: not a cost status this version reads ({exc})") from None
    return cost
