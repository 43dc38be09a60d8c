"""The one runtime module node code imports: rclpy itself where ROS 2 is installed, else ours.

Everything here has rclpy's name and signature, so a node written against it runs unchanged under
``ros2 run`` and under ``vs run``. ``run_node`` is the usual main() body of an rclpy node.
"""
from __future__ import annotations

from contextlib import contextmanager
from typing import Callable, Iterator

from vs_runtime.backend import use_rclpy
from vs_runtime.cost import CostAccounting

if use_rclpy():
    from vs_runtime.transport import apply_profiles, pin_malloc_thresholds

    apply_profiles()  # before rclpy creates a participant: Fast DDS reads its profile then
    pin_malloc_thresholds()  # before any image buffer (or DDS thread) exists
    from rclpy import init, ok, shutdown, spin, spin_once, try_shutdown
    from rclpy.clock import Clock, ClockType
    from rclpy.duration import Duration
    from rclpy.exceptions import NameValidationException, ParameterException
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.node import Node as _RuntimeNode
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
    _RUNTIME_CONFIG_ERRORS: tuple[type[Exception], ...] = (ParameterException, NameValidationException)
else:
    from vs_runtime.embedded import (
        Clock,
        ClockType,
        Duration,
        DurabilityPolicy,
        ExternalShutdownException,
        HistoryPolicy,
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
    from vs_runtime.embedded import Node as _RuntimeNode

    RUNTIME = "dds"
    _RUNTIME_CONFIG_ERRORS = ()  # the embedded runtime's are ValueErrors


class Node(CostAccounting, _RuntimeNode):
    """The runtime's Node, reporting what its callbacks cost on /diagnostics (vs_runtime.cost)."""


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


@contextmanager
def _rcl_errors_unlogged(argv: list[str]) -> Iterator[None]:
    """rcl logs a bare "Failed to parse global arguments" before rclpy raises the reason, which run_node
    says in one line: rcl's logger is quiet meanwhile, unless the command line sets its level itself."""
    if RUNTIME != "rclpy" or any("rcl:=" in a for a in argv):
        yield
        return
    from rclpy import logging

    before = logging.get_logger_level("rcl")
    logging.set_logger_level("rcl", logging.LoggingSeverity.FATAL)
    try:
        yield
    finally:
        logging.set_logger_level("rcl", before)


def _node_being_built(exc: BaseException) -> Node | None:
    """The node whose constructor raised ``exc``: the outermost ``self`` on its way that is a named Node."""
    import traceback

    for frame, _ in traceback.walk_tb(exc.__traceback__):
        candidate = frame.f_locals.get("self")
        if isinstance(candidate, Node):
            try:
                candidate.get_logger()
            except Exception:  # noqa: BLE001  (its Node.__init__ had not got that far)
                continue
            return candidate
    return None


CLEANUP_REPORT_S = 4.0  # s of a node's clean-up after which its threads' stacks are printed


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

    from pathlib import Path

    from vs_runtime.rosargs import command_line_problem

    faulthandler.enable()  # a crash in native code (DDS, pybullet) still says where it happened
    options = {}
    if RUNTIME == "rclpy":
        from rclpy.signals import SignalHandlerOptions

        options["signal_handler_options"] = SignalHandlerOptions.NO
    try:
        with _rcl_errors_unlogged(sys.argv if args is None else args):
            init(args=args, **options)
    except Exception as exc:  # noqa: BLE001  (rclpy's argument errors have no common base but Exception)
        problem = command_line_problem(exc)
        if problem is None:
            raise
        # no node exists yet to log it: the program says it under its own name
        program = Path((sys.argv if args is None else args or ["node"])[0]).name
        print(f"[FATAL] [{program}]: invalid --ros-args: {problem}", file=sys.stderr, flush=True)
        return 2
    stop = threading.Event()
    # set explicitly: a process started in the background by a script inherits SIGINT ignored
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    node = None
    try:
        try:
            node = factory()
        except (ValueError, TypeError, KeyError, OSError, RuntimeError, *_RUNTIME_CONFIG_ERRORS) as exc:
            # a configuration error: say what it is, without a traceback, and fail; in the node's logger
            # (its name is the node's, as ROS logs it) where the node got far enough to have one
            problem = f"cannot start: {' '.join(str(exc).split())}"
            half_built = _node_being_built(exc)
            if half_built is not None:
                half_built.get_logger().fatal(problem)
            else:
                print(f"[FATAL] [{getattr(factory, '__name__', 'node')}]: {problem}", file=sys.stderr, flush=True)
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
        # a clean-up that hangs (seen once under load: a controller outlived SIGINT and SIGTERM until the
        # launcher's SIGKILL) says where, while it still can
        faulthandler.dump_traceback_later(CLEANUP_REPORT_S)
        if node is not None:
            node.destroy_node()
        try_shutdown()
        faulthandler.cancel_dump_traceback_later()
    return 0


__all__ = [
    "Clock", "ClockType", "Duration", "DurabilityPolicy", "ExternalShutdownException", "HistoryPolicy", "Node",
    "Parameter", "QoSProfile", "ReliabilityPolicy", "SingleThreadedExecutor", "Time", "init", "ok",
    "qos_profile_latched", "qos_profile_sensor_data", "qos_profile_system_default", "run_node", "shutdown",
    "spin", "spin_once", "try_shutdown", "RUNTIME",
]
