"""The embedded runtime: rclpy's API on Eclipse Cyclone DDS, for machines without ROS 2."""
from __future__ import annotations

from vs_runtime.embedded.clock import Clock, ClockType, Duration, Time
from vs_runtime.embedded.context import Context, default_context, install_signal_handlers
from vs_runtime.embedded.executor import ExternalShutdownException, SingleThreadedExecutor
from vs_runtime.embedded.node import Node
from vs_runtime.embedded.params import (
    InvalidParameterTypeException,
    Parameter,
    ParameterNotDeclaredException,
    SetParametersResult,
)
from vs_runtime.embedded.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
    qos_profile_system_default,
)


def init(*, args: list[str] | None = None, context: Context | None = None) -> None:
    (context or default_context).init(args)
    install_signal_handlers()


def ok(*, context: Context | None = None) -> bool:
    return (context or default_context).ok()


def shutdown(*, context: Context | None = None) -> None:
    (context or default_context).shutdown()


def try_shutdown(*, context: Context | None = None) -> None:
    ctx = context or default_context
    if ctx.ok():
        ctx.shutdown()


def _executor(node, executor: SingleThreadedExecutor | None) -> SingleThreadedExecutor:
    if executor is None:
        if node.context.default_executor is None:
            node.context.default_executor = SingleThreadedExecutor(context=node.context)
        executor = node.context.default_executor
    executor.add_node(node)
    return executor


def spin_once(node, *, executor: SingleThreadedExecutor | None = None, timeout_sec: float | None = None) -> None:
    _executor(node, executor).spin_once(timeout_sec=timeout_sec)


def spin(node, executor: SingleThreadedExecutor | None = None) -> None:
    _executor(node, executor).spin()


__all__ = [
    "Clock", "ClockType", "Duration", "Time", "Context", "Node", "Parameter", "SetParametersResult",
    "SingleThreadedExecutor", "ExternalShutdownException", "InvalidParameterTypeException",
    "ParameterNotDeclaredException", "QoSProfile", "ReliabilityPolicy", "DurabilityPolicy", "HistoryPolicy",
    "qos_profile_sensor_data", "qos_profile_system_default", "init", "ok", "shutdown", "try_shutdown",
    "spin", "spin_once",
]
