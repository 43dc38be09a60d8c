"""diagnostic_msgs helpers: every node reports its health on /diagnostics the same way.

They live in the runtime package because the runtime itself reports on /diagnostics (each node's cost,
:mod:`vs_runtime.cost`) and vs_runtime must not depend on vs_common, which depends on it;
:mod:`vs_common.diagnostics` is where node code imports them from.
"""
from __future__ import annotations

from typing import Any

OK, WARN, ERROR, STALE = 0, 1, 2, 3
DIAGNOSTICS_TOPIC = "/diagnostics"


def diagnostic_array(stamp: Any, name: str, level: int, message: str, values: dict | None = None,
                     hardware_id: str = "") -> Any:
    """A DiagnosticArray with one status; ``level`` is OK, WARN, ERROR or STALE."""
    from vs_runtime.interfaces import DiagnosticArray, DiagnosticStatus, KeyValue

    if level not in (OK, WARN, ERROR, STALE):
        raise ValueError(f"diagnostic level must be OK, WARN, ERROR or STALE, got {level}")
    status = DiagnosticStatus(name=name, message=message, hardware_id=hardware_id,
                              values=[KeyValue(key=str(k), value=str(v)) for k, v in (values or {}).items()])
    # rclpy's byte fields take bytes, ours take ints; the class constants are right in either world
    status.level = [DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR, DiagnosticStatus.STALE][level]
    msg = DiagnosticArray(status=[status])
    msg.header.stamp = stamp
    return msg

