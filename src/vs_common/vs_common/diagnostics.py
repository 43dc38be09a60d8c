"""diagnostic_msgs helpers: every node reports its health on /diagnostics the same way.

Defined in :mod:`vs_runtime.diagnostics`, since the runtime reports each node's cost there too.
"""
from __future__ import annotations

from vs_runtime.diagnostics import DIAGNOSTICS_TOPIC, ERROR, OK, STALE, WARN, diagnostic_array

__all__ = ["DIAGNOSTICS_TOPIC", "ERROR", "OK", "STALE", "WARN", "diagnostic_array"]
