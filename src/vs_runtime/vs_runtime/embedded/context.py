"""The process-wide ROS context of the embedded runtime: one DDS participant, as rmw_cyclonedds has.

Domain and discovery follow ROS 2's environment: ``ROS_DOMAIN_ID`` (0 by default) and
``ROS_AUTOMATIC_DISCOVERY_RANGE`` (SUBNET by default; LOCALHOST keeps every packet on the loopback
interface with unicast discovery to localhost, OFF talks to nobody but this process; the older
``ROS_LOCALHOST_ONLY=1`` means LOCALHOST), ``ROS_STATIC_PEERS`` (semicolon-separated addresses).
A user's own ``CYCLONEDDS_URI`` is applied after ours, so it wins.
"""
from __future__ import annotations

import os
import signal
import sys
import threading
from importlib import resources

from vs_runtime.rosargs import RosArgs, parse_ros_args
from vs_runtime.transport import pin_malloc_thresholds


class NotInitializedError(RuntimeError):
    pass


def discovery_range() -> str:
    value = os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "").strip().upper()
    if not value or value == "SYSTEM_DEFAULT":
        value = "LOCALHOST" if os.environ.get("ROS_LOCALHOST_ONLY") == "1" else "SUBNET"
    if value not in ("SUBNET", "LOCALHOST", "OFF"):
        raise ValueError(f"ROS_AUTOMATIC_DISCOVERY_RANGE={value!r}: expected SUBNET, LOCALHOST, OFF or SYSTEM_DEFAULT")
    return value


def domain_id() -> int:
    text = os.environ.get("ROS_DOMAIN_ID", "").strip() or "0"
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"ROS_DOMAIN_ID={text!r} is not an integer") from None
    if not 0 <= value <= 232:
        raise ValueError(f"ROS_DOMAIN_ID={value} is outside 0..232")
    return value


def cyclone_config() -> str:
    """The Cyclone configuration string: our shipped file, the discovery range, the user's URI."""
    base = resources.files("vs_runtime").joinpath("config/cyclonedds.xml").read_text()
    parts = [base]
    rng = discovery_range()
    peers = [p for p in os.environ.get("ROS_STATIC_PEERS", "").split(";") if p.strip()]
    user = os.environ.get("CYCLONEDDS_URI", "").strip()
    # Cyclone refuses an interface selected twice: where the user's configuration picks interfaces,
    # the discovery range adds none of its own (the user's choice of interface is theirs)
    loopback = "" if _selects_interfaces(user) else (
        "<Interfaces><NetworkInterface address=\"127.0.0.1\"/></Interfaces>")
    if rng == "LOCALHOST":
        peers = ["localhost"] + peers
        parts.append(
            f"<CycloneDDS><Domain id=\"any\"><General>{loopback}"
            "<AllowMulticast>false</AllowMulticast></General></Domain></CycloneDDS>")
    elif rng == "OFF":
        parts.append(
            f"<CycloneDDS><Domain id=\"any\"><General>{loopback}"
            "<AllowMulticast>false</AllowMulticast></General>"
            "<Discovery><ParticipantIndex>none</ParticipantIndex></Discovery></Domain></CycloneDDS>")
        peers = []
    if peers:
        peer_xml = "".join(f"<Peer address=\"{p.strip()}\"/>" for p in peers)
        parts.append(
            "<CycloneDDS><Domain id=\"any\"><Discovery><ParticipantIndex>auto</ParticipantIndex>"
            f"<MaxAutoParticipantIndex>32</MaxAutoParticipantIndex><Peers>{peer_xml}</Peers>"
            "</Discovery></Domain></CycloneDDS>")
    if user:
        parts.append(user)
    return ",".join(parts)


def _selects_interfaces(uri: str) -> bool:
    """Whether a CYCLONEDDS_URI (inline XML, or comma-separated files) chooses network interfaces."""
    texts = []
    for item in (part.strip() for part in uri.split(",")):
        if item.startswith("<"):
            texts.append(item)
        elif item:
            path = item[len("file://"):] if item.startswith("file://") else item
            try:
                texts.append(open(path).read())
            except OSError:
                pass  # Cyclone itself says what is wrong with the file
    return any(tag in text for text in texts for tag in ("<NetworkInterface", "<NetworkInterfaceAddress"))


class Context:
    def __init__(self) -> None:
        self.args: RosArgs | None = None
        self._participant = None
        self._domain = None
        self._lock = threading.Lock()
        self._shutdown_event = threading.Event()
        self._guards: list = []
        self._graph = None
        self._discovery_writer = None
        self.default_executor = None  # what spin()/spin_once() without an executor use, as rclpy's global one
        self.nodes: list = []

    def init(self, args: list[str] | None) -> None:
        if self.args is not None and not self._shutdown_event.is_set():
            raise RuntimeError("init() called twice without shutdown()")
        pin_malloc_thresholds()
        self.args = parse_ros_args(list(sys.argv if args is None else args))
        self._shutdown_event.clear()

    def ok(self) -> bool:
        return self.args is not None and not self._shutdown_event.is_set()

    @property
    def participant(self):
        if not self.ok():
            raise NotInitializedError("the ROS context is not initialised: call init() first")
        with self._lock:
            if self._participant is None:
                from cyclonedds.domain import Domain, DomainParticipant
                from cyclonedds.qos import Policy, Qos

                did = domain_id()
                self._domain = Domain(did, cyclone_config())
                # rmw_cyclonedds tells peers its security enclave in the participant's user data
                self._participant = DomainParticipant(did, qos=Qos(Policy.Userdata(b"enclave=/;")))
            return self._participant

    @property
    def graph(self) -> "GraphCache":
        if self._graph is None:
            self._graph = GraphCache(self.participant)
        return self._graph

    def announce(self) -> None:
        """Tell the ROS graph which nodes this participant holds, as rmw does on ros_discovery_info.

        ``ros2 node list`` and ``ros2 node info`` on a ROS 2 machine find our nodes from this, and so
        does ``vs node list``.
        """
        if not self.ok() or self._participant is None:
            return
        from vs_runtime.embedded.messages import get_message

        info_type = get_message("rmw_dds_common/msg/ParticipantEntitiesInfo")
        node_type = get_message("rmw_dds_common/msg/NodeEntitiesInfo")
        gid_type = get_message("rmw_dds_common/msg/Gid")
        if self._discovery_writer is None:
            from cyclonedds.pub import DataWriter
            from cyclonedds.topic import Topic

            from vs_runtime.embedded.qos import DurabilityPolicy, QoSProfile, to_cyclone

            qos = to_cyclone(QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
            topic = Topic(self._participant, "ros_discovery_info", info_type, qos=qos)
            self._discovery_writer = DataWriter(self._participant, topic, qos=qos)

        def gid(entity) -> object:
            return gid_type(data=list(entity.guid.bytes))

        nodes = [node_type(node_namespace=n.get_namespace(), node_name=n.get_name(),
                           reader_gid_seq=[gid(s._reader) for s in n.subscriptions if s._reader is not None],
                           writer_gid_seq=[gid(p._writer) for p in n.publishers if p._writer is not None])
                 for n in self.nodes]
        self._discovery_writer.write(info_type(gid=gid(self._participant), node_entities_info_seq=nodes))

    def add_wakeup(self, guard) -> None:
        self._guards.append(guard)

    def remove_wakeup(self, guard) -> None:
        if guard in self._guards:
            self._guards.remove(guard)

    def wake(self) -> None:
        for guard in list(self._guards):
            guard.set(True)

    def shutdown(self) -> None:
        if self.args is None or self._shutdown_event.is_set():
            raise RuntimeError("shutdown() called on a context that is not initialised")
        for node in list(self.nodes):
            node.destroy_node()
        self._shutdown_event.set()
        self.wake()
        self._guards = []  # they belong to the participant that goes now
        self.default_executor = None
        self._discovery_writer = None
        self._participant = None
        self._domain = None
        self._graph = None


default_context = Context()


def install_signal_handlers() -> None:
    """Ctrl-C stops the node, and SIGTERM behaves like it, as rclpy arranges.

    SIGINT is set explicitly: a process started in the background by a non-interactive shell
    inherits SIGINT ignored, and Python then never raises KeyboardInterrupt.
    """
    if threading.current_thread() is threading.main_thread():
        def _term(signum, frame):
            raise KeyboardInterrupt
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, _term)


class GraphCache:
    """What DDS discovery knows of every ROS endpoint, from Cyclone's built-in topics."""

    def __init__(self, participant) -> None:
        from cyclonedds.builtin import BuiltinDataReader, BuiltinTopicDcpsPublication, BuiltinTopicDcpsSubscription

        self._own = participant.guid
        self._readers = {"pub": BuiltinDataReader(participant, BuiltinTopicDcpsPublication),
                         "sub": BuiltinDataReader(participant, BuiltinTopicDcpsSubscription)}
        self._endpoints: dict[str, dict] = {"pub": {}, "sub": {}}
        self._participant = participant
        self._nodes_reader = None
        self._nodes: dict[bytes, list[tuple[str, str]]] = {}

    def node_names_and_namespaces(self) -> list[tuple[str, str]]:
        """(name, namespace) of every node announced on ros_discovery_info, by ROS 2 processes too."""
        if self._nodes_reader is None:
            from cyclonedds.sub import DataReader
            from cyclonedds.topic import Topic

            from vs_runtime.embedded.messages import get_message
            from vs_runtime.embedded.qos import DurabilityPolicy, QoSProfile, to_cyclone

            info_type = get_message("rmw_dds_common/msg/ParticipantEntitiesInfo")
            topic = Topic(self._participant, "ros_discovery_info", info_type,
                          qos=to_cyclone(QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)))
            self._nodes_reader = DataReader(self._participant, topic, qos=to_cyclone(
                QoSProfile(depth=100, durability=DurabilityPolicy.TRANSIENT_LOCAL)))
        from cyclonedds.internal import InvalidSample

        for sample in self._nodes_reader.take(N=100):
            if not isinstance(sample, InvalidSample):
                self._nodes[bytes(sample.gid.data)] = [(n.node_name, n.node_namespace)
                                                       for n in sample.node_entities_info_seq]
        alive = {e.participant_key.bytes for kind in ("pub", "sub") for e in self.endpoints(kind, include_own=True)}
        return sorted({n for gid, nodes in self._nodes.items() if gid in alive for n in nodes})

    def refresh(self) -> None:
        from cyclonedds.core import InstanceState
        from cyclonedds.internal import InvalidSample

        for kind, reader in self._readers.items():
            for sample in reader.take(N=256):
                valid = not isinstance(sample, InvalidSample)
                key = sample.key if valid else getattr(sample.key_sample, "key", None)
                alive = sample.sample_info.instance_state == InstanceState.Alive
                if not (valid and alive):
                    self._endpoints[kind].pop(key, None)  # the endpoint went away
                elif (isinstance(sample.topic_name, str) and sample.topic_name.startswith("rt/")
                      and "::dds_::" in (sample.type_name or "")):
                    self._endpoints[kind][key] = sample

    def endpoints(self, kind: str, include_own: bool = False) -> list:
        self.refresh()
        return [e for e in self._endpoints[kind].values() if include_own or e.participant_key != self._own]


def ros_type_of(dds_type: str) -> str:
    """``sensor_msgs::msg::dds_::Image_`` -> ``sensor_msgs/msg/Image``."""
    pkg, kind, _, name = dds_type.split("::")
    return f"{pkg}/{kind}/{name[:-1] if name.endswith('_') else name}"
