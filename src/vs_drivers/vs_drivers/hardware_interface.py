"""The one contract between a driver node and the robot below it, in the spirit of ros2_control's SystemInterface.

Every driver node (Pioneer, NXC-100, arm, I.Ca.Ro.) owns safety itself: stale and invalid commands,
limits, watchdog, e-stop (vs_drivers.command_guard, vs_drivers.guarded_driver). What it needs from a
robot is then the same whatever the robot and whether it is simulated: read what it reports, write
what the node has checked, stop it, and let it go. One contract keeps a new backend (a real arm, a
new simulator) from growing its own vocabulary that every node and the shared safety code would have
to learn, and lets those be tested against any backend.

What a robot truly has beyond that is typed, not an extra method: the command type names what it can
be told (a base twist or a head rate for the Pioneer, a point-to-point move or the release of a hold
for the NXC-100, a torque or the gripper's valve for the I.Ca.Ro.), the state type what it says (the
NXC-100's move in progress, the valve as the robot reports it).

Every method returns promptly (a device behind a link is served by the backend's own thread). A command
or a stop the device cannot take (a lost link, a closed backend) raises RuntimeError with its reason,
which the node counts and reports, never crashing on it; what the robot says of its own troubles is in
its state (the NXC-100's fault) or in ``faults()``.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, Generic, TypeVar

Stamp = Any  # builtin_interfaces/Time of the command (or None where no topic carries one)
CommandT = TypeVar("CommandT")
StateT = TypeVar("StateT")


class HardwareInterface(ABC, Generic[CommandT, StateT]):
    """A robot as its driver node sees it.

    ``publishers``: the ROS publishers that carry a stop (a backend over topics). A writer destroyed
    before its readers have the last stop loses it, so vs_drivers.guarded_driver waits for them on exit;
    a backend that owns a device link has none.
    """

    publishers: tuple[Any, ...] = ()

    @abstractmethod
    def read(self) -> StateT | None:
        """The newest state; None while the robot has not reported yet, or while it counts as silent:
        a node never moves a robot it cannot see."""

    @abstractmethod
    def write(self, command: CommandT, stamp: Stamp) -> None:
        """Send ``command``, already checked and limited by the node: a backend refuses only what the
        robot itself would."""

    @abstractmethod
    def stop(self, stamp: Stamp) -> None:
        """Zero motion now (brakes, or the controller's hold, where the robot has them): what the
        watchdog, the e-stop and a silent robot all come down to."""

    @abstractmethod
    def close(self) -> None:
        """Leave the robot stopped and release the device; a second call is harmless."""

    def faults(self) -> dict[str, Any]:
        """Counters and link states for /diagnostics: what an operator needs to tell a flaky link from a dead one."""
        return {}

    def silence(self) -> str:
        """Why the robot counts as silent, "" while it reports: the node's refusals say it."""
        return "" if self.read() is not None else "the robot does not report its state (not yet, or no longer)"
