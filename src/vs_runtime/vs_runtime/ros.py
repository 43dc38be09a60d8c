"""The one runtime module node code imports: rclpy itself where ROS 2 is installed, else ours.

Everything here has rclpy's name and signature, so a node written against it runs unchanged under
``ros2 run`` and under ``vs run``. ``run_node`` is the usual main() body of an rclpy node.
"""
from __future__ import annotations

from typing import Callable

from vs_runtime.backend import use_rclpy

if use_rclpy():
    from vs_runtime.transport import apply_profiles

    apply_profiles()  # before rclpy creates a participant: Fast DDS reads its profile then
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


def _where(exc: BaseException) -> str:
    """Where a callback's exception came from: the project's innermost frame, and the innermost one."""
    import traceback
    from pathlib import Path

    frames = traceback.extract_tb(exc.__traceback__)
    ours = [f for f in frames if "/vs_" in f.filename and "/vs_runtime/" not in f.filename]
    picked = [f for f in (ours[-1] if ours else None, frames[-1] if frames else None) if f is not None]
    return ", in ".join(dict.fromkeys(f"{f.name} at {Path(f.filename).name}:{f.lineno}" for f in picked)) or "?"


def run_node(factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """init, build the node, spin until Ctrl-C / SIGTERM / shutdown, clean up. Returns an exit code.

    A signal only ends the spin loop: the context stays valid through ``destroy_node``, so a driver
    still publishes its last stop. rclpy's own handlers would shut the context down at the signal
    (and that stop would fail), so they are not installed; the loop wakes every 0.1 s to look.
    """
    import faulthandler
    import signal
    import sys
    import threading

    faulthandler.enable()  # a crash in native code (DDS, pybullet) still says where it happened
    if RUNTIME == "rclpy":
        from rclpy.signals import SignalHandlerOptions

        init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    else:
        init(args=args)
    stop = threading.Event()
    # set explicitly: a process started in the background by a script inherits SIGINT ignored
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    node = None
    try:
        try:
            node = factory()
        except (ValueError, TypeError, KeyError, OSError, RuntimeError) as exc:
            # a configuration error: say what it is, without a traceback, and fail
            print(f"[FATAL] [{getattr(factory, '__name__', 'node')}]: cannot start: {exc}", file=sys.stderr, flush=True)
            return 1
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        failures = 0
        while ok() and not stop.is_set():
            try:
                executor.spin_once(timeout_sec=0.1)
            except (KeyboardInterrupt, ExternalShutdownException):
                raise
            except Exception as exc:  # noqa: BLE001  (whatever a callback raised on its input)
                # bad input must not end a node: a dead driver no longer stops its robot, a dead
                # detector stops the graph. The input is dropped, the fault said in one line with its place.
                failures += 1
                node.get_logger().error(f"a callback failed on its input, which is dropped ({failures} so far): "
                                        f"{type(exc).__name__}: {exc} ({_where(exc)})", throttle_duration_sec=2.0)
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
