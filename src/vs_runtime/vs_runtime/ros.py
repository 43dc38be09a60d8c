"""The one runtime module node code imports: rclpy itself where ROS 2 is installed, else ours.

Everything here has rclpy's name and signature, so a node written against it runs unchanged under
``ros2 run`` and under ``vs run``. ``run_node`` is the usual main() body of an rclpy node.
"""
from __future__ import annotations

from typing import Callable

from vs_runtime.backend import use_rclpy

if use_rclpy():
    from rclpy import init, ok, shutdown, spin, spin_once, try_shutdown
    from rclpy.clock import Clock, ClockType
    from rclpy.duration import Duration
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.qos import (
        DurabilityPolicy,
        HistoryPolicy,
        QoSProfile,
        ReliabilityPolicy,
        qos_profile_sensor_data,
        qos_profile_system_default,
    )
    from rclpy.time import Time

    RUNTIME = "rclpy"
else:
    from vs_runtime.embedded import (
        Clock,
        ClockType,
        Duration,
        DurabilityPolicy,
        ExternalShutdownException,
        HistoryPolicy,
        Node,
        Parameter,
        QoSProfile,
        ReliabilityPolicy,
        SingleThreadedExecutor,
        Time,
        init,
        ok,
        qos_profile_sensor_data,
        qos_profile_system_default,
        shutdown,
        spin,
        spin_once,
        try_shutdown,
    )

    RUNTIME = "dds"

# A latched topic (camera_info, static config): late joiners get the last sample, as in ROS 2.
qos_profile_latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)


def run_node(factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """init, build the node, spin until Ctrl-C / SIGTERM / shutdown, clean up. Returns an exit code."""
    import faulthandler
    import signal
    import sys

    faulthandler.enable()  # a crash in native code (DDS, pybullet) still says where it happened
    init(args=args)
    node = None
    try:
        try:
            node = factory()
        except (ValueError, TypeError, KeyError, OSError, RuntimeError) as exc:
            # a configuration error: say what it is, without a traceback, and fail
            print(f"[FATAL] [{getattr(factory, '__name__', 'node')}]: cannot start: {exc}", file=sys.stderr, flush=True)
            return 1
        spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        # one Ctrl-C stops the node; a second one must not interrupt its clean-up (a recorder closing its bag)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        if node is not None:
            node.destroy_node()
        try_shutdown()
    return 0


__all__ = [
    "Clock", "ClockType", "Duration", "DurabilityPolicy", "ExternalShutdownException", "HistoryPolicy", "Node",
    "Parameter", "QoSProfile", "ReliabilityPolicy", "SingleThreadedExecutor", "Time", "init", "ok",
    "qos_profile_latched", "qos_profile_sensor_data", "qos_profile_system_default", "run_node", "shutdown",
    "spin", "spin_once", "try_shutdown", "RUNTIME",
]
