"""What every velocity driver node does with its CommandGuard and its backend, whatever it drives.

A mixin for the driver nodes (put it before ``Node``): they set ``self.guard`` (a
:class:`~vs_drivers.command_guard.CommandGuard`), ``self.backend`` (with ``stop(stamp)`` and
``close()``) and ``held`` (what a stop holds, for the log), and get the e-stop callback, the
watchdog's hold, the stamp of the stops they send of their own accord, and a stop on exit.
"""
from __future__ import annotations

from vs_runtime.interfaces import Bool
from vs_runtime.ros import DurabilityPolicy, QoSProfile, ReliabilityPolicy, Time, qos_profile_latched
from vs_drivers.command_guard import stop_on_exit

# A best-effort, volatile reader matches every writer, whatever its QoS: `ros2 topic pub` (reliable,
# volatile), a latched supervisor, a best-effort panel. Only a transient-local reader gets a latched
# value published before the driver started; each reader alone misses one kind of e-stop.
E_STOP_QOS = (qos_profile_latched,
              QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE))


def subscribe_e_stop(node, callback) -> None:
    """``e_stop`` (std_msgs/Bool) from any publisher a user is likely to use, latched ones included.

    A latched sample arrives on both readers: ``callback`` must take a repeated value as it takes one.
    """
    for qos in E_STOP_QOS:
        node.create_subscription(Bool, "e_stop", callback, qos)


class GuardedDriver:
    held = "the robot"

    def hold_stamp(self):
        """The stamp of a stop the driver sends of its own accord (CommandGuard.hold_stamp_ns)."""
        return Time(nanoseconds=self.guard.hold_stamp_ns()).to_msg()

    def on_e_stop(self, msg) -> None:
        """std_msgs/Bool on ``e_stop``: true stops and latches, false releases."""
        if self.guard.e_stop(msg.data):
            self.guard.call(lambda: self.backend.stop(self.hold_stamp()))

    def hold_if_tripped(self, now_ns: int) -> None:
        """Run the watchdog; while the robot must be held (tripped, nothing yet, e-stop), send a stop."""
        if self.guard.tick(now_ns):
            self.guard.call(lambda: self.backend.stop(self.hold_stamp()))

    def destroy_node(self) -> None:
        # the backend is absent when the node failed before it had one
        stop_on_exit(getattr(self, "backend", None), self.get_clock().now().to_msg(), self.get_logger(), self.held)
        super().destroy_node()
