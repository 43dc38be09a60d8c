"""``vs top``: what each node costs, from the ``<node>: cost`` statuses on /diagnostics (vs_runtime.cost).

Live it listens and prints a table every ``--every`` s (``--once``: one table, then exit); on a recording
(``--bag DIR``) it prints the whole run's. A node's figures are over the time between the first and the
last of its reports that the table covers (with a single report: its last second, and its callbacks since
the node started). Sorted by CPU, so the node to move to another machine comes first. Nodes sharing a
process each show that process's CPU. Drops: messages sent to a node's subscriptions that its callbacks
never got; "n/a" where they are not counted (the embedded runtime: Cyclone DDS gives no sequence numbers;
a topic with several publishers), "+?" where some of them are not. /clock ticks the next one
overwrote are not drops (vs_runtime.cost).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass

from vs_runtime.cost import NodeCost, parse_status

COLUMNS = ("node", "cpu %", "costliest callback", "cpu ms/call", "max ms", "calls", "drops")


@dataclass(frozen=True)
class Row:
    node: str
    cpu_pct: float
    callback: str
    ms_per_call: float | None
    max_ms: float | None
    calls: int
    drops: str


def summarize(reports: list[NodeCost]) -> Row:
    """One node's row from its reports, oldest first (a restarted node: from its restart on)."""
    restart = max((i for i in range(1, len(reports)) if reports[i].uptime_s < reports[i - 1].uptime_s), default=0)
    reports = reports[restart:]
    first, last = reports[0], reports[-1]
    span = last.uptime_s - first.uptime_s
    cpu_pct = 100.0 * (last.cpu_s - first.cpu_s) / span if span > 0 else last.cpu_pct
    base = first.callbacks if span > 0 else {}
    spent: dict[str, tuple[float, int]] = {}
    drops, counted, uncounted = 0, False, False
    for label, now in last.callbacks.items():
        before = base.get(label)
        spent[label] = (now.cpu_ms - (before.cpu_ms if before else 0.0), now.calls - (before.calls if before else 0))
        if isinstance(now.drops, int):
            drops += now.drops - (before.drops if before and isinstance(before.drops, int) else 0)
            counted = True
        elif now.drops is not None:
            uncounted = True
    if not spent:
        return Row(last.node, cpu_pct, "-", None, None, 0, "-")
    label = max(spent, key=lambda k: spent[k][0])
    cpu_ms, calls = spent[label]
    peaks = [r.callbacks[label].max_ms for r in reports
             if label in r.callbacks and r.callbacks[label].max_ms is not None]
    if not counted:
        drops_text = "n/a" if uncounted else "-"
    else:
        drops_text = f"{drops}+?" if uncounted else str(drops)
    return Row(last.node, cpu_pct, label, cpu_ms / calls if calls else None, max(peaks, default=None), calls,
               drops_text)


def table(rows: list[Row]) -> str:
    """The rows as aligned text, costliest node first."""
    def ms(value: float | None) -> str:
        return "-" if value is None else f"{value:.3f}"

    cells = [COLUMNS] + [(r.node, f"{r.cpu_pct:.1f}", r.callback, ms(r.ms_per_call), ms(r.max_ms), str(r.calls),
                          r.drops) for r in sorted(rows, key=lambda r: -r.cpu_pct)]
    widths = [max(len(row[i]) for row in cells) for i in range(len(COLUMNS))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(row, widths)).rstrip() for row in cells)


def collect(statuses, into: dict[str, list[NodeCost]], skip: str = "") -> None:
    """Add every cost status among ``statuses`` to ``into`` (node -> its reports), but ``skip``'s."""
    for status in statuses:
        try:
            cost = parse_status(status)
        except ValueError as exc:
            print(f"vs top: {exc}", file=sys.stderr)
            continue
        if cost is not None and cost.node != skip:
            into.setdefault(cost.node, []).append(cost)


def from_bag(bag: str) -> list[Row]:
    from vs_runtime.diagnostics import DIAGNOSTICS_TOPIC
    from vs_tools.bag_analysis import read_topic

    reports: dict[str, list[NodeCost]] = {}
    for _, msg in read_topic(bag, DIAGNOSTICS_TOPIC):
        collect(msg.status, reports)
    return [summarize(r) for r in reports.values()]


def live(every: float, once: bool, wait: float) -> int:
    from vs_runtime.diagnostics import DIAGNOSTICS_TOPIC
    from vs_runtime.interfaces import DiagnosticArray
    from vs_runtime.ros import Node, init, spin_once, try_shutdown

    init(args=[])
    node = Node(f"vs_top_{os.getpid()}")
    me = node.get_fully_qualified_name()
    reports: dict[str, list[NodeCost]] = {}
    node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, lambda m: collect(m.status, reports, me), 100)
    try:
        # a table covers ``every`` s of reports from the first one heard: discovery of a graph's nodes by a
        # new participant takes seconds (Fast DDS announces itself every 3 s), which is not the graph's silence
        due, silent_until = None, time.monotonic() + wait
        while True:
            spin_once(node, timeout_sec=0.1)
            now = time.monotonic()
            if due is None and reports:
                due = now + every
            if due is None:
                if now >= silent_until:
                    print(f"vs top: no cost report on {DIAGNOSTICS_TOPIC} within {wait:g} s", file=sys.stderr,
                          flush=True)
                    if once:
                        return 1
                    silent_until = now + wait
                continue
            if now < due:
                continue
            print(table([summarize(r) for r in reports.values()]) + "\n", flush=True)
            if once:
                return 0
            # the next table covers what comes next, from each node's latest report on
            reports = {name: r[-1:] for name, r in reports.items()}
            due += every
    except KeyboardInterrupt:
        return 0
    finally:
        node.destroy_node()
        try_shutdown()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="vs top", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--bag", metavar="DIR", help="a recording (rosbag2 directory) instead of the live graph")
    parser.add_argument("--every", type=float, default=3.0, metavar="S",
                        help="seconds of reports per live table (default 3: every node reports once a second)")
    parser.add_argument("--once", action="store_true", help="live: print one table and exit")
    parser.add_argument("--wait", type=float, default=10.0, metavar="S",
                        help="live: seconds to wait for the first report before saying there is none (default 10)")
    ns = parser.parse_args(argv)
    if not ns.every > 0 or not ns.wait > 0:
        parser.error(f"--every and --wait must be positive, got {ns.every} and {ns.wait}")
    if ns.bag is None:
        return live(ns.every, ns.once, ns.wait)
    from rosbags.rosbag2 import ReaderError

    try:
        rows = from_bag(ns.bag)
    except (OSError, ValueError, ReaderError) as exc:  # no such directory, no /diagnostics, a broken bag
        print(f"vs top: {exc}", file=sys.stderr)
        return 1
    if not rows:
        print(f"vs top: {ns.bag} holds no cost report on /diagnostics", file=sys.stderr)
        return 1
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
