"""Process faults in the MARCO and the stereo IBVS graphs: the driver stops the robot, and moves it again on fresh data only.

Each graph runs once (config/launch/marco_sim.launch.yaml, config/launch/stereo_ibvs_sim.launch.yaml with the
PA-10, as `vs launch` runs them, as fast as lockstep allows) and takes, in turn, SIGSTOP of its
controller, of a detector and of the simulator (each then SIGCONT), and last a SIGKILL. After each
fault every command the driver sends the simulated robot must be zero within the bound the graph's
parameters give (vs_tools.graph_faults.Bounds: for a stopped controller or detector, the lockstep
time-out the simulator waits for its answer plus the driver's watchdog once it runs free; for a
stopped or dead simulator, which stops /clock, the driver's ``backend_timeout`` of wall time, with
slack: a deadline on a loaded machine), the first in simulated time (a loaded machine simulates slower
than real time once the simulator runs free: the wall time it takes is the bench's); nothing may move while
the fault lasts, and after SIGCONT the loop must move the robot again, never on a frame from before
the stop. The times are printed (``-s``); bench/bench_graph_faults.py measures them.
"""
from __future__ import annotations

import pytest

from graph_helpers import private_env
from vs_tools.demo import graph_run
from vs_tools.graph_faults import GRAPHS, FaultRun

pytestmark = pytest.mark.graph

SLACK_S = 3.0  # wall time a stop may take beyond its bound on a loaded 2-core machine: a deadline, not a measure
# the simulator's SIGKILL ends MARCO's run: the case the drivers did not stop in before (no /clock, no watchdog);
# the stereo run ends with its controller's
SEQUENCES = {
    "marco": [("controller", "SIGSTOP"), ("detector", "SIGSTOP"), ("sim", "SIGSTOP"), ("sim", "SIGKILL")],
    "stereo_ibvs": [("controller", "SIGSTOP"), ("detector", "SIGSTOP"), ("sim", "SIGSTOP"), ("controller", "SIGKILL")],
}


@pytest.mark.parametrize("name", list(SEQUENCES))
def test_stopped_and_killed_nodes_stop_the_robot_within_the_bound_and_stale_frames_never_move_it(
        tmp_path, monkeypatch, name):
    for key, value in private_env().items():
        monkeypatch.setenv(key, value)
    case = GRAPHS[name]
    with graph_run(case.scenario, None, tmp_path / "launch.log", {"real_time_factor": "0.0"},
                   max_duration=240.0) as (launcher, node):
        run = FaultRun(name, launcher, node)
        for victim, sig in SEQUENCES[name]:
            result = run.fault(victim, sig, SLACK_S)
            print(f"{name} {sig} {victim}: zero after {result.wall_s:.3f} s wall, {result.sim_s:.3f} s sim "
                  f"(bound {result.bound_wall_s:.3f} s wall); moving again {result.recovered_s} s after SIGCONT")
            assert result.sim_s <= run.bounds.seen_sim_s(victim) + 1e-6, f"{sig} of the {victim}: {result}"
        launcher.request_stop()
    ns = case.namespace.strip("/")
    killed = {f"{ns}/{case.parts[victim]}" for victim, sig in SEQUENCES[name] if sig == "SIGKILL"}
    assert set(launcher.failed) <= killed, launcher.log_text[-3000:]
    assert f"no state from {'the arm' if case.driver == 'arm_driver' else 'the robot'}" in launcher.log_text
