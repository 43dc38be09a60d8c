"""Running the MARCO graph from a test: a private domain, a recorder, and a hand on the graph while it runs."""
from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path

from graph_helpers import private_env
from vs_tools.bag_analysis import servo_log_topics
from vs_tools.demo import graph_run, wait_sim_time  # noqa: F401  (tests use both)

NS = "/marco"


@contextmanager
def marco_graph(tmp_path: Path, monkeypatch, duration: float, node_env: dict | None = None, **arguments):
    """config/launch/marco_sim.launch.yaml as fast as lockstep allows, recorded to tmp_path/bag (all but the images:
    the recorder's copy of each was much of the graph's cost), in its own domain."""
    for key, value in private_env().items():
        monkeypatch.setenv(key, value)
    args = {"real_time_factor": "0.0", **{k: str(v) for k, v in arguments.items()}}
    bag = tmp_path / "bag"
    with graph_run("marco_sim", bag, tmp_path / "launch.log", args, max_duration=duration,
                   topics=servo_log_topics(NS), node_env=node_env) as (launcher, node):
        yield launcher, node, bag


def latched_bool_publisher(node, topic: str, initial: bool = False):
    """A latched std_msgs/Bool writer that publishes ``initial`` at once, as a supervisor would: a driver that
    matches a latched e_stop writer waits for its value before it moves."""
    from vs_runtime.interfaces import Bool
    from vs_runtime.ros import qos_profile_latched

    pub = node.create_publisher(Bool, topic, qos_profile_latched)
    pub.publish(Bool(data=initial))

    def publish(value: bool) -> None:
        pub.publish(Bool(data=value))

    return publish


def run_summary(log, log_text: str) -> str:
    """What a failed convergence check needs to say: the error over time and the graph's complaints."""
    import numpy as np

    marks = [np.searchsorted(log.t, t) for t in np.arange(0.0, log.t[-1] + 1e-9, 2.0)]
    trace = ", ".join(f"{log.t[i]:.1f} s: {log.error_norm[i]:.2f}" for i in marks if i < len(log.t))
    complaints = [line for line in log_text.splitlines()
                  if any(word in line for word in ("[WARN]", "[ERROR]", "[FATAL]", "going on", "refused", "watchdog"))]
    return f"error norm (px) at {trace}; {len(complaints)} warnings/errors:\n" + "\n".join(complaints[:20])
