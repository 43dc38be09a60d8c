"""A stand-in for a node's logger in tests of code that logs: it keeps (level, message) of every line."""
from __future__ import annotations


class Log:
    """Logger-like: ``lines`` holds (level, message) of every line, in order; rclpy's keyword options (a
    throttle, say) are taken and ignored."""

    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def _keep(self, level: str, message: str) -> None:
        self.lines.append((level, message))

    def error(self, message: str, **_kw) -> None:
        self._keep("error", message)

    def warning(self, message: str, **_kw) -> None:
        self._keep("warning", message)

    def info(self, message: str, **_kw) -> None:
        self._keep("info", message)
