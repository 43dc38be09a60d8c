"""The drivers' one hardware contract (vs_drivers.hardware_interface, issue 8 point 6).

Every backend of the four drivers is a HardwareInterface and nothing more a node could call; then the
contract at work: an in-memory robot driven through GuardedDriver's holds and exit, and through
command_guard.stop_on_exit, the paths every velocity driver's safety takes whatever robot is below.
"""
from __future__ import annotations

import inspect

import pytest

from fake_logger import Log
from vs_drivers import arm_driver_node, icaro_driver_node, nxc100_backends, pioneer_backend, pioneer_hardware
from vs_drivers.command_guard import CommandGuard, stop_on_exit
from vs_drivers.guarded_driver import GuardedDriver
from vs_drivers.hardware_interface import HardwareInterface

BACKENDS = {
    "pioneer sim": pioneer_backend.SimBackend,
    "pioneer hardware": pioneer_hardware.HardwareBackend,
    "nxc100 sim": nxc100_backends.SimBackend,
    "nxc100 hardware": nxc100_backends.HardwareBackend,
    "arm sim": arm_driver_node.SimBackend,
    "icaro sim": icaro_driver_node.SimBackend,
    "icaro hardware": icaro_driver_node.HardwareBackend,
}
CONTRACT = {name for name, _ in inspect.getmembers(HardwareInterface) if not name.startswith("_")}


# --------------------------------------------------------------------------- the classes


def test_the_base_class_cannot_be_instantiated_and_names_its_abstract_methods():
    with pytest.raises(TypeError):
        HardwareInterface()
    assert HardwareInterface.__abstractmethods__ == {"read", "write", "stop", "close"}
    assert CONTRACT == {"read", "write", "stop", "close", "faults", "silence", "publishers"}


@pytest.mark.parametrize("name", list(BACKENDS))
def test_every_backend_is_a_hardware_interface_implementing_every_abstract_method(name):
    cls = BACKENDS[name]
    assert issubclass(cls, HardwareInterface)
    assert not inspect.isabstract(cls), f"{name} leaves {sorted(cls.__abstractmethods__)} abstract"
    for method in HardwareInterface.__abstractmethods__:
        assert getattr(cls, method) is not getattr(HardwareInterface, method), f"{name} does not implement {method}"
        assert len(inspect.signature(getattr(cls, method)).parameters) == \
            len(inspect.signature(getattr(HardwareInterface, method)).parameters), f"{name}.{method}"


@pytest.mark.parametrize("name", list(BACKENDS))
def test_a_backend_offers_nodes_the_contract_and_nothing_else(name):
    """What a robot has beyond the contract is in its command and state types, not in extra methods."""
    public = {n for n, _ in inspect.getmembers(BACKENDS[name], callable) if not n.startswith("_")}
    assert public <= CONTRACT, f"{name} has methods outside the contract: {sorted(public - CONTRACT)}"


def test_the_old_interface_classes_are_gone():
    assert not hasattr(pioneer_backend, "PioneerBackend")
    assert not hasattr(nxc100_backends, "ArmBackend")


# --------------------------------------------------------------------------- the contract at work


class Publisher:
    """A writer whose readers acknowledge at once: it records that the exiting driver waited for them."""

    topic_name = "sim/cmd"

    def __init__(self) -> None:
        self.waited = 0

    def wait_for_all_acked(self, _timeout) -> bool:
        self.waited += 1
        return True


class MemoryRobot(HardwareInterface[float, float]):
    """A one-axis robot in memory: its speed is what was written, a stop zeroes it; ``reporting`` False is silent."""

    def __init__(self) -> None:
        self.speed = 0.0
        self.reporting = True
        self.fail_stop = ""  # a device failure on stop, with this reason
        self.calls: list[tuple] = []
        self.closed = False
        self.publishers = (Publisher(),)

    def read(self) -> float | None:
        return self.speed if self.reporting else None

    def write(self, command: float, stamp) -> None:
        self.calls.append(("write", command, stamp))
        self.speed = command

    def stop(self, stamp) -> None:
        self.calls.append(("stop", stamp))
        if self.fail_stop:
            raise RuntimeError(self.fail_stop)
        self.speed = 0.0

    def close(self) -> None:
        self.calls.append(("close",))
        self.closed = True


class Clock:
    def now(self):
        from vs_runtime.ros import Time

        return Time(nanoseconds=42)


class FakeNode:
    """The little of a Node that GuardedDriver uses."""

    def __init__(self) -> None:
        self.log = Log()
        self.destroyed = False

    def get_clock(self) -> Clock:
        return Clock()

    def get_logger(self) -> Log:
        return self.log

    def destroy_node(self) -> None:
        self.destroyed = True


class Driver(GuardedDriver, FakeNode):
    held = "the test robot"

    def __init__(self, backend: HardwareInterface) -> None:
        super().__init__()
        self.p = {"backend_timeout": 1.0}
        self.guard = CommandGuard(0.5, 0.3, self.log, "the test robot")
        self.backend = backend
        assert self.guard.accept(42, 42, [0.4], "cmd", [1.0])  # commanded: the guard is not holding yet


def test_a_partial_backend_is_refused_at_construction():
    class NoClose(HardwareInterface):
        def read(self):
            return None

        def write(self, command, stamp):
            pass

        def stop(self, stamp):
            pass

    with pytest.raises(TypeError, match="close"):
        NoClose()


def test_the_default_silence_comes_from_read():
    robot = MemoryRobot()
    assert robot.silence() == "" and robot.faults() == {}
    robot.reporting = False
    assert "does not report" in robot.silence()


def test_a_silent_robot_is_stopped_once_through_the_contract_and_stopped_and_closed_on_exit():
    robot = MemoryRobot()
    driver = Driver(robot)
    robot.write(0.4, "cmd stamp")
    driver.hold_if_silent()
    assert robot.speed == 0.4 and [c[0] for c in robot.calls] == ["write"]  # it reports: not held

    robot.reporting = False
    driver.hold_if_silent()
    driver.hold_if_silent()
    assert [c[0] for c in robot.calls] == ["write", "stop"], "one stop as the guard trips"
    assert robot.speed == 0.0 and driver.guard.tripped
    assert ("error", "no state from the test robot for 1.0 s of wall time: stopping") in driver.log.lines

    driver.on_e_stop(type("Bool", (), {"data": True})())
    assert [c[0] for c in robot.calls] == ["write", "stop", "stop"] and driver.guard.e_stopped

    robot.write(0.2, "late")
    driver.destroy_node()
    assert [c[0] for c in robot.calls][-2:] == ["stop", "close"] and robot.speed == 0.0 and robot.closed
    assert robot.publishers[0].waited == 1 and driver.destroyed


def test_a_device_failure_on_stop_is_counted_or_logged_never_raised():
    robot = MemoryRobot()
    robot.fail_stop = "link lost"
    driver = Driver(robot)
    robot.reporting = False
    driver.hold_if_silent()
    assert driver.guard.counts["backend_errors"] == 1 and driver.guard.last_error == "link lost"

    log = Log()
    stop_on_exit(robot, None, log, "the test robot")
    assert log.lines == [("error", "could not stop the test robot on exit: link lost")]
    stop_on_exit(None, None, log, "the test robot")  # a node that failed before it had a backend
    assert len(log.lines) == 1
