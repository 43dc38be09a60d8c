"""rclpy.node.Node on Cyclone DDS, with ROS 2's names, QoS, parameters, clock and logging."""
from __future__ import annotations

import os
import sys
import threading
import time
from typing import Any, Callable

from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState
from cyclonedds.internal import InvalidSample
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from vs_runtime import rosargs
from vs_runtime.embedded.clock import Clock, ClockType, Duration, Time
from vs_runtime.embedded.context import Context, default_context
from vs_runtime.embedded.params import (
    InvalidParameterTypeException,
    Parameter,
    ParameterAlreadyDeclaredException,
    ParameterNotDeclaredException,
    ParameterType,
    SetParametersResult,
    checked,
)
from vs_runtime.interfaces import type_hash, type_name_of
from vs_runtime.embedded.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    as_profile,
    qos_profile_rosout_default,
    to_cyclone,
)

_LEVELS = {"DEBUG": 10, "INFO": 20, "WARN": 30, "ERROR": 40, "FATAL": 50}
_ROS_PREFIX = "rt"


def _dds_topic_name(fqn: str) -> str:
    return f"{_ROS_PREFIX}{fqn}"


class Publisher:
    def __init__(self, node: "Node", msg_type: type, topic: str, qos: QoSProfile) -> None:
        self.msg_type = msg_type
        self.topic_name = topic
        self.qos_profile = qos
        participant = node.context.participant
        self._topic = node._topic(msg_type, topic)
        self._writer = DataWriter(participant, self._topic, qos=to_cyclone(qos, type_hash(type_name_of(msg_type))))

    def publish(self, msg) -> None:
        """Publish a message, or (as rclpy allows) its serialised CDR bytes, which are checked first."""
        if isinstance(msg, (bytes, bytearray, memoryview)):
            self._publish_serialized(bytes(msg))
            return
        if not isinstance(msg, self.msg_type):
            raise TypeError(
                f"publisher on {self.topic_name} expects {self.msg_type.__ros_type__}, got {type(msg).__name__}")
        self._writer.write(msg)

    def wait_for_all_acked(self, timeout=None) -> bool:
        """rclpy's: wait until every matched reliable reader has acknowledged what was published (``timeout``
        a Duration; None: for ever). True if they all have."""
        ns = -1 if timeout is None else int(timeout.nanoseconds)
        return bool(self._writer.wait_for_acks(ns if ns >= 0 else 2 ** 63 - 1))

    def _publish_serialized(self, data: bytes) -> None:
        from cyclonedds._clayer import ddspy_write

        if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
            raise ValueError(f"publisher on {self.topic_name}: not a classic CDR buffer (header {data[:4].hex()})")
        try:
            self.msg_type.deserialize(data)
        except Exception as exc:
            raise ValueError(f"publisher on {self.topic_name}: bytes are not a {self.msg_type.__ros_type__}: {exc}") \
                from None
        ret = ddspy_write(self._writer._ref, data.ljust((len(data) + 3) & ~3, b"\0"))
        if ret < 0:
            raise RuntimeError(f"publisher on {self.topic_name}: DDS write failed ({ret})")

    def get_subscription_count(self) -> int:
        return len(self._writer.get_matched_subscriptions())

    def destroy(self) -> None:
        self._writer = None


class Subscription:
    """A reader whose samples the executor hands to ``callback`` (raw CDR bytes when ``raw``)."""

    def __init__(self, node: "Node", msg_type: type, topic: str, callback: Callable,
                 qos: QoSProfile, raw: bool) -> None:
        self.msg_type = msg_type
        self.topic_name = topic
        self.callback = callback
        self.qos_profile = qos
        self.raw = raw
        participant = node.context.participant
        self._topic = node._topic(msg_type, topic)
        self._reader = DataReader(participant, self._topic, qos=to_cyclone(qos, type_hash(type_name_of(msg_type))))
        self.condition = ReadCondition(self._reader, SampleState.Any | ViewState.Any | InstanceState.Any)
        self._batch = max(qos.depth, 16)

    def take(self) -> list:
        if self.raw:
            from cyclonedds._clayer import ddspy_take

            mask = SampleState.Any | ViewState.Any | InstanceState.Any
            return [bytes(data) for data, info in ddspy_take(self._reader._ref, mask, self._batch)
                    if info.valid_data]
        return [s for s in self._reader.take(self._batch) if not isinstance(s, InvalidSample)]

    def get_publisher_count(self) -> int:
        return len(self._reader.get_matched_publications())

    def destroy(self) -> None:
        self._reader = None


class Timer:
    def __init__(self, period_sec: float, callback: Callable, clock: Clock) -> None:
        if not period_sec > 0:
            raise ValueError(f"timer period must be positive, got {period_sec}")
        self.timer_period_ns = int(round(period_sec * 1e9))
        self.callback = callback
        self.clock = clock
        self._canceled = False
        self._next_ns = clock.now().nanoseconds + self.timer_period_ns

    def time_until_next_call(self) -> int | None:
        if self._canceled:
            return None
        now = self.clock.now().nanoseconds
        if self._next_ns - now > self.timer_period_ns:
            # the clock went back (a restarted simulator, /clock replayed): as rcl does, the timer starts
            # again from now instead of waiting for time to catch up with the old timeline
            self._next_ns = now + self.timer_period_ns
        return self._next_ns - now

    def is_ready(self) -> bool:
        left = self.time_until_next_call()
        return left is not None and left <= 0

    def call(self) -> None:
        now = self.clock.now().nanoseconds
        # as rcl does: the next call stays on the period grid, missed periods are skipped, not burst
        self._next_ns += self.timer_period_ns
        if self._next_ns <= now:
            behind = (now - self._next_ns) // self.timer_period_ns + 1
            self._next_ns += behind * self.timer_period_ns
        self.callback()

    def cancel(self) -> None:
        self._canceled = True

    def is_canceled(self) -> bool:
        return self._canceled

    def reset(self) -> None:
        self._canceled = False
        self._next_ns = self.clock.now().nanoseconds + self.timer_period_ns

    def destroy(self) -> None:
        self._canceled = True


class RcutilsLogger:
    """rclpy's logger: ``[LEVEL] [seconds.nanoseconds] [name]: message`` on stdout, and /rosout."""

    def __init__(self, name: str, node: "Node | None" = None, level: str = "INFO") -> None:
        self.name = name
        self._node = node
        self._level = _LEVELS[level]
        self._once: set = set()
        self._last: dict = {}

    def set_level(self, level) -> None:
        self._level = _LEVELS[level] if isinstance(level, str) else int(level)

    def get_effective_level(self) -> int:
        return self._level

    def get_child(self, suffix: str) -> "RcutilsLogger":
        return RcutilsLogger(f"{self.name}.{suffix}", self._node)

    def _log(self, level: str, message: str, once: bool = False, throttle_duration_sec: float | None = None,
             skip_first: bool = False) -> bool:
        if _LEVELS[level] < self._level:
            return False
        caller = sys._getframe(2)
        key = (caller.f_code.co_filename, caller.f_lineno)
        if once:
            if key in self._once:
                return False
            self._once.add(key)
        if throttle_duration_sec is not None:
            now = time.monotonic()
            last = self._last.get(key)
            if last is None and skip_first:
                self._last[key] = now
                return False
            if last is not None and now - last < throttle_duration_sec:
                return False
            self._last[key] = now
        stamp = time.time_ns()
        sys.stdout.write(f"[{level}] [{stamp // 1_000_000_000}.{stamp % 1_000_000_000:09d}] [{self.name}]: {message}\n")
        sys.stdout.flush()
        if self._node is not None:
            self._node._rosout(_LEVELS[level], self.name, str(message), caller, stamp)
        return True

    def debug(self, message: str, **kw) -> bool:
        return self._log("DEBUG", message, **kw)

    def info(self, message: str, **kw) -> bool:
        return self._log("INFO", message, **kw)

    def warning(self, message: str, **kw) -> bool:
        return self._log("WARN", message, **kw)

    warn = warning

    def error(self, message: str, **kw) -> bool:
        return self._log("ERROR", message, **kw)

    def fatal(self, message: str, **kw) -> bool:
        return self._log("FATAL", message, **kw)


class Node:
    """The subset of rclpy.node.Node this project uses, with rclpy's signatures."""

    def __init__(self, node_name: str, *, context: Context | None = None, cli_args: list[str] | None = None,
                 namespace: str | None = None, use_global_arguments: bool = True,
                 parameter_overrides: list[Parameter] | None = None,
                 allow_undeclared_parameters: bool = False,
                 automatically_declare_parameters_from_overrides: bool = False,
                 start_parameter_services: bool = True, enable_rosout: bool = True) -> None:
        self.context = context or default_context
        if not self.context.ok():
            raise RuntimeError("the ROS context is not initialised: call init() before creating a node")
        args = [self.context.args] if use_global_arguments else []
        if cli_args:
            args.append(rosargs.parse_ros_args(["--ros-args", *cli_args]))
        name, ns = node_name, namespace or ""
        for a in args:
            name = a.node_name or name
            ns = a.namespace or ns
        self._name = rosargs.validate_node_name(name)
        self._namespace = rosargs.validate_namespace(ns or "/")
        # the node's own arguments first: rcl tries local remap rules before global ones
        self._remaps = [rule for a in reversed(args) for rule in a.remaps]
        self._allow_undeclared = allow_undeclared_parameters
        self._parameters: dict[str, Parameter] = {}
        self._on_set: list[Callable] = []
        self._overrides = self._collect_overrides(args)
        for p in parameter_overrides or []:
            self._overrides[p.name] = p.value
        self.publishers: list[Publisher] = []
        self.subscriptions: list[Subscription] = []
        self.timers: list[Timer] = []
        self.entities_version = 0
        self._topics: dict[str, Topic] = {}
        self._lock = threading.RLock()
        self._clock = Clock(ClockType.ROS_TIME)
        logger_name = (self._namespace.strip("/").replace("/", ".") + "." if self._namespace != "/" else "") + self._name
        level = next((a.logger_levels.get(logger_name) or a.log_level for a in reversed(args)
                      if a.logger_levels.get(logger_name) or a.log_level), "INFO")
        self._rosout_pub = None
        self._logger = RcutilsLogger(logger_name, self if enable_rosout else None, level)
        if enable_rosout:
            from vs_runtime.embedded.messages import Log

            self._rosout_pub = Publisher(self, Log, "/rosout", qos_profile_rosout_default)
        self._clock_sub = None
        self.declare_parameter("use_sim_time", False)
        self._apply_use_sim_time(self.get_parameter("use_sim_time").value)
        if automatically_declare_parameters_from_overrides:
            for pname, value in self._overrides.items():
                if pname not in self._parameters:
                    self.declare_parameter(pname, value)
        self.context.nodes.append(self)
        self.context.announce()

    # -- names -------------------------------------------------------------------------------
    def get_name(self) -> str:
        return self._name

    def get_namespace(self) -> str:
        return self._namespace

    def get_fully_qualified_name(self) -> str:
        return ("" if self._namespace == "/" else self._namespace) + "/" + self._name

    def resolve_topic_name(self, topic: str, *, only_expand: bool = False) -> str:
        fqn = rosargs.expand_topic_name(topic, self._name, self._namespace)
        if only_expand:
            return fqn
        return rosargs.remap_topic(fqn, self._remaps, self._name, self._namespace)

    def _topic(self, msg_type: type, fqn: str) -> Topic:
        topic = self._topics.get(fqn)
        if topic is None:
            topic = Topic(self.context.participant, _dds_topic_name(fqn), msg_type)
            self._topics[fqn] = topic
        elif topic.data_type is not msg_type:
            raise TypeError(f"topic {fqn} is already used with type {topic.data_type.__ros_type__}")
        return topic

    # -- endpoints ---------------------------------------------------------------------------
    def create_publisher(self, msg_type: type, topic: str, qos_profile: QoSProfile | int, *,
                         callback_group=None, event_callbacks=None, qos_overriding_options=None) -> Publisher:
        # callback groups mean nothing to one thread of callbacks (as in rclpy's single-threaded executor)
        _refuse_unimplemented("create_publisher", event_callbacks=event_callbacks,
                              qos_overriding_options=qos_overriding_options)
        _check_msg_type(msg_type)
        pub = Publisher(self, msg_type, self.resolve_topic_name(topic), as_profile(qos_profile))
        with self._lock:
            self.publishers.append(pub)
        self.context.announce()
        return pub

    def create_subscription(self, msg_type: type, topic: str, callback: Callable, qos_profile: QoSProfile | int,
                            *, callback_group=None, event_callbacks=None, qos_overriding_options=None,
                            raw: bool = False) -> Subscription:
        _refuse_unimplemented("create_subscription", event_callbacks=event_callbacks,
                              qos_overriding_options=qos_overriding_options)
        _check_msg_type(msg_type)
        sub = Subscription(self, msg_type, self.resolve_topic_name(topic), callback, as_profile(qos_profile), raw)
        with self._lock:
            self.subscriptions.append(sub)
            self.entities_version += 1
        self.context.announce()
        self.context.wake()
        return sub

    def create_timer(self, timer_period_sec: float, callback: Callable, callback_group=None,
                     clock: Clock | None = None, autostart: bool = True) -> Timer:
        _refuse_unimplemented("create_timer", autostart=None if autostart else autostart)
        timer = Timer(timer_period_sec, callback, clock or self._clock)
        with self._lock:
            self.timers.append(timer)
            self.entities_version += 1
        self.context.wake()
        return timer

    def destroy_publisher(self, pub: Publisher) -> bool:
        with self._lock:
            if pub in self.publishers:
                self.publishers.remove(pub)
                pub.destroy()
                return True
        return False

    def destroy_subscription(self, sub: Subscription) -> bool:
        with self._lock:
            if sub in self.subscriptions:
                self.subscriptions.remove(sub)
                sub.destroy()
                self.entities_version += 1
                return True
        return False

    def destroy_timer(self, timer: Timer) -> bool:
        with self._lock:
            if timer in self.timers:
                self.timers.remove(timer)
                timer.destroy()
                self.entities_version += 1
                return True
        return False

    def destroy_node(self) -> None:
        with self._lock:
            for t in self.timers:
                t.destroy()
            for s in self.subscriptions:
                s.destroy()
            for p in self.publishers:
                p.destroy()
            self.timers, self.subscriptions, self.publishers = [], [], []
            self._rosout_pub = None
            self.entities_version += 1
        if self in self.context.nodes:
            self.context.nodes.remove(self)
            self.context.announce()
        if self.context.default_executor is not None:
            self.context.default_executor.remove_node(self)

    # -- clock and logging -------------------------------------------------------------------
    def get_clock(self) -> Clock:
        return self._clock

    def get_logger(self) -> RcutilsLogger:
        return self._logger

    def _apply_use_sim_time(self, enabled: bool) -> None:
        from vs_runtime.embedded.messages import Clock as ClockMsg

        if enabled and self._clock_sub is None:
            self._clock._set_ros_time_override(0)
            self._clock_sub = self.create_subscription(
                ClockMsg, "/clock", self._on_clock, QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        elif not enabled and self._clock_sub is not None:
            self.destroy_subscription(self._clock_sub)
            self._clock_sub = None
            self._clock._set_ros_time_override(None)

    def _on_clock(self, msg) -> None:
        self._clock._set_ros_time_override(msg.clock.sec * 1_000_000_000 + msg.clock.nanosec)

    def _rosout(self, level: int, name: str, text: str, frame, stamp_ns: int) -> None:
        pub = self._rosout_pub
        if pub is None:
            return
        from vs_runtime.embedded.messages import Log

        sec, nsec = divmod(self.get_clock().now().nanoseconds if self._clock.ros_time_is_active else stamp_ns,
                           1_000_000_000)
        msg = Log(level=level, name=name, msg=text, file=os.path.basename(frame.f_code.co_filename),
                  function=frame.f_code.co_name, line=frame.f_lineno)
        msg.stamp.sec, msg.stamp.nanosec = sec, nsec
        try:
            pub.publish(msg)
        except Exception:  # a log line must never take the node down
            pass

    # -- graph ---------------------------------------------------------------------------------
    def get_topic_names_and_types(self) -> list[tuple[str, list[str]]]:
        """Every topic some other participant publishes or subscribes to, with its ROS types."""
        from vs_runtime.embedded.context import ros_type_of

        found: dict[str, set] = {}
        for kind in ("pub", "sub"):
            for e in self.context.graph.endpoints(kind, include_own=True):
                found.setdefault(e.topic_name[len(_ROS_PREFIX):], set()).add(ros_type_of(e.type_name))
        return sorted((name, sorted(types)) for name, types in found.items())

    def get_node_names_and_namespaces(self) -> list[tuple[str, str]]:
        return self.context.graph.node_names_and_namespaces()

    def get_publishers_info_by_topic(self, topic_name: str) -> list["TopicEndpointInfo"]:
        return self._endpoint_info("pub", topic_name)

    def get_subscriptions_info_by_topic(self, topic_name: str) -> list["TopicEndpointInfo"]:
        return self._endpoint_info("sub", topic_name)

    def _endpoint_info(self, kind: str, topic_name: str) -> list["TopicEndpointInfo"]:
        from vs_runtime.embedded.context import ros_type_of

        fqn = self.resolve_topic_name(topic_name)
        return [TopicEndpointInfo(ros_type_of(e.type_name), qos_from_cyclone(e.qos))
                for e in self.context.graph.endpoints(kind, include_own=True)
                if e.topic_name == _dds_topic_name(fqn)]

    def count_publishers(self, topic_name: str) -> int:
        return len(self.get_publishers_info_by_topic(topic_name))

    def count_subscribers(self, topic_name: str) -> int:
        return len(self.get_subscriptions_info_by_topic(topic_name))

    # -- parameters --------------------------------------------------------------------------
    def _collect_overrides(self, args: list[rosargs.RosArgs]) -> dict[str, Any]:
        # rcl's table of node patterns, applied as rclpy applies it (rosargs.node_param_overrides)
        return rosargs.node_param_overrides(args, self.get_fully_qualified_name())

    def declare_parameter(self, name: str, value: Any = None, descriptor=None,
                          ignore_override: bool = False) -> Parameter:
        if name in self._parameters:
            raise ParameterAlreadyDeclaredException(f"parameter {name!r} is already declared")
        declared = ParameterType.from_parameter_value(value)
        if not ignore_override and name in self._overrides:
            value = checked(name, declared, self._overrides[name], "the command line / parameter file")
        param = Parameter(name, declared if declared != ParameterType.NOT_SET else None, value)
        self._parameters[name] = param
        return param

    def declare_parameters(self, namespace: str, parameters: list[tuple]) -> list[Parameter]:
        prefix = f"{namespace}." if namespace else ""
        return [self.declare_parameter(prefix + p[0], p[1] if len(p) > 1 else None) for p in parameters]

    def has_parameter(self, name: str) -> bool:
        return name in self._parameters

    def get_parameter(self, name: str) -> Parameter:
        if name in self._parameters:
            return self._parameters[name]
        if self._allow_undeclared:
            return Parameter(name, ParameterType.NOT_SET, None)
        raise ParameterNotDeclaredException(name)

    def get_parameter_or(self, name: str, alternative_value: Parameter | None = None) -> Parameter:
        return self._parameters.get(name, alternative_value)

    def get_parameters(self, names: list[str]) -> list[Parameter]:
        return [self.get_parameter(n) for n in names]

    def get_parameters_by_prefix(self, prefix: str) -> dict[str, Parameter]:
        dotted = prefix + "." if prefix else ""
        return {n[len(dotted):]: p for n, p in self._parameters.items() if n.startswith(dotted)}

    def add_on_set_parameters_callback(self, callback: Callable[[list[Parameter]], SetParametersResult]) -> None:
        self._on_set.insert(0, callback)

    def set_parameters(self, parameters: list[Parameter]) -> list[SetParametersResult]:
        results = []
        for p in parameters:
            if p.name not in self._parameters and not self._allow_undeclared:
                raise ParameterNotDeclaredException(p.name)
            current = self._parameters.get(p.name)
            if current is not None and current.type_ != ParameterType.NOT_SET:
                try:
                    checked(p.name, current.type_, p.value, "set_parameters")
                except InvalidParameterTypeException as exc:
                    results.append(SetParametersResult(False, str(exc)))
                    continue
            verdict = SetParametersResult(True)
            for cb in self._on_set:
                verdict = cb([p])
                if not verdict.successful:
                    break
            if verdict.successful:
                self._parameters[p.name] = p
                if p.name == "use_sim_time":
                    self._apply_use_sim_time(bool(p.value))
            results.append(verdict)
        return results


class TopicEndpointInfo:
    def __init__(self, topic_type: str, qos_profile: QoSProfile) -> None:
        self.topic_type = topic_type
        self.qos_profile = qos_profile


def qos_from_cyclone(qos) -> QoSProfile:
    """The ROS profile a discovered endpoint offers (what `ros2 topic info -v` shows)."""
    fields = {}
    for policy in qos:
        # cyclonedds names policy classes "Scope.Kind" (e.g. "Reliability.BestEffort")
        scope, kind = getattr(policy, "__scope__", ""), type(policy).__name__.rsplit(".", 1)[-1]
        if scope == "Reliability":
            fields["reliability"] = ReliabilityPolicy.BEST_EFFORT if kind == "BestEffort" else ReliabilityPolicy.RELIABLE
        elif scope == "Durability":
            fields["durability"] = (DurabilityPolicy.TRANSIENT_LOCAL if kind in ("TransientLocal", "Transient", "Persistent")
                                    else DurabilityPolicy.VOLATILE)
        elif scope == "History":
            if kind == "KeepAll":
                fields["history"] = HistoryPolicy.KEEP_ALL
            else:
                fields["depth"] = max(1, int(getattr(policy, "depth", 1)))
    return QoSProfile(**fields)


def _refuse_unimplemented(what: str, **options) -> None:
    """rclpy options this runtime does not implement are refused by name, never silently ignored."""
    given = sorted(name for name, value in options.items() if value is not None)
    if given:
        raise NotImplementedError(f"{what}: {', '.join(given)} not implemented by the embedded runtime "
                                  "(VS_RUNTIME=dds); run this node on rclpy for it")


def _check_msg_type(msg_type: type) -> None:
    if not hasattr(msg_type, "__ros_type__"):
        raise TypeError(f"{msg_type!r} is not a message class of the embedded runtime: "
                        "take it from vs_runtime.embedded.messages")


__all__ = ["Node", "Publisher", "Subscription", "Timer", "Time", "Duration", "Clock", "ClockType"]
