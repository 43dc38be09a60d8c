"""QoS profiles with rclpy's names, and their Cyclone DDS policies as rmw_cyclonedds sets them."""
from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

from cyclonedds.qos import Policy, Qos
from cyclonedds.util import duration


class ReliabilityPolicy(IntEnum):
    SYSTEM_DEFAULT = 0
    RELIABLE = 1
    BEST_EFFORT = 2


class DurabilityPolicy(IntEnum):
    SYSTEM_DEFAULT = 0
    TRANSIENT_LOCAL = 1
    VOLATILE = 2


class HistoryPolicy(IntEnum):
    SYSTEM_DEFAULT = 0
    KEEP_LAST = 1
    KEEP_ALL = 2


@dataclass(frozen=True)
class QoSProfile:
    """rclpy.qos.QoSProfile: unspecified fields take ROS 2's defaults (reliable, volatile, keep-last)."""

    depth: int = 10
    reliability: ReliabilityPolicy = ReliabilityPolicy.RELIABLE
    durability: DurabilityPolicy = DurabilityPolicy.VOLATILE
    history: HistoryPolicy = HistoryPolicy.KEEP_LAST
    lifespan_ns: int = 0  # 0: infinite

    def __post_init__(self) -> None:
        if self.history == HistoryPolicy.KEEP_LAST and self.depth < 1:
            raise ValueError(f"QoS depth must be at least 1 for KEEP_LAST, got {self.depth}")


def as_profile(qos: "QoSProfile | int") -> QoSProfile:
    """rclpy accepts a bare depth where a profile is expected."""
    if isinstance(qos, QoSProfile):
        return qos
    if isinstance(qos, int) and not isinstance(qos, bool):
        return QoSProfile(depth=qos)
    raise TypeError(f"expected a QoSProfile or a history depth, got {qos!r}")


qos_profile_system_default = QoSProfile()
qos_profile_services_default = QoSProfile()
qos_profile_parameters = QoSProfile(depth=1000)
qos_profile_sensor_data = QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT)
qos_profile_rosout_default = QoSProfile(depth=1000, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                                        lifespan_ns=10_000_000_000)


def to_cyclone(profile: QoSProfile, type_hash: str | None = None) -> Qos:
    """Cyclone policies of a profile; XCDR1 on every endpoint, as ROS 2 peers require, and the type's
    RIHS01 hash in the user data, ``typehash=RIHS01_...;`` as rmw_dds_common writes it (what
    `ros2 topic info -v` shows, and how Jazzy peers tell two types of one name apart)."""
    policies = [
        Policy.DataRepresentation(use_cdrv0_representation=True),
        Policy.History.KeepAll if profile.history == HistoryPolicy.KEEP_ALL
        else Policy.History.KeepLast(profile.depth),
        Policy.Reliability.BestEffort if profile.reliability == ReliabilityPolicy.BEST_EFFORT
        else Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)),
        Policy.Durability.TransientLocal if profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
        else Policy.Durability.Volatile,
    ]
    if profile.lifespan_ns:
        policies.append(Policy.Lifespan(profile.lifespan_ns))
    if type_hash is not None:
        policies.append(Policy.Userdata(f"typehash={type_hash};".encode()))
    return Qos(*policies)


__all__ = [
    "QoSProfile", "ReliabilityPolicy", "DurabilityPolicy", "HistoryPolicy", "as_profile",
    "qos_profile_system_default", "qos_profile_sensor_data", "qos_profile_parameters",
    "qos_profile_services_default", "qos_profile_rosout_default", "to_cyclone",
]
