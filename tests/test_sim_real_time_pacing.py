"""The simulator's real-time pacing in lockstep (vs_sim.sim_node.SimNode._tick), on a wall clock the test
drives: simulated time keeps up with wall time when the graph answers each frame within its period,
and falls behind, frame by frame, when it answers later. The wait for an answer once counted on top of
the frame period: the MARCO and stereo graphs ran at 0.74-0.80x real time while answering in 11-30 ms
of 60 and 33 ms frames (python bench/bench_sim_rtf.py). A frame answered in full also goes on at once,
not at the node's next timer tick."""
from __future__ import annotations

import time
from types import SimpleNamespace

import pytest

from graph_helpers import join_domain, leave_domain, private_env
from vs_sim.node_scenes import SCENES
from vs_sim.node_scenes.base import SimScene

PERIOD_S = 0.03  # a frame every third 10 ms step
TICK_S = 0.01  # the node's timer at real_time_factor 1 (time_step / real_time_factor)
ANSWER = "answer:geometry_msgs/msg/PolygonStamped"  # a lockstep.topics entry


class FrameScene(SimScene):
    PARAMETERS = {"camera.period": PERIOD_S, "time_step": 0.01}

    def __init__(self, node, p: dict) -> None:
        super().__init__(node, p)
        self.frames: list = []  # the stamp of each frame published

    def publish_frame(self, stamp, await_answers) -> None:
        await_answers(stamp)
        self.frames.append(stamp)


@pytest.fixture
def paced_node(monkeypatch):
    from vs_runtime.ros import init, try_shutdown
    from vs_sim import sim_node

    wall = [1000.0]
    monkeypatch.setitem(SCENES, "frames", FrameScene)
    monkeypatch.setattr(sim_node, "time", SimpleNamespace(monotonic=lambda: wall[0], perf_counter=time.perf_counter))
    saved = join_domain(private_env())
    init(args=["prog", "--ros-args", "-p", "scene:=frames", "-p", "real_time_factor:=1.0",
               "-p", f"lockstep.topics:=['{ANSWER}']"])
    node = sim_node.SimNode()
    node.graph_present = True  # the test is the graph: no discovery to wait for
    try:
        yield node, wall
    finally:
        node.destroy_node()
        try_shutdown()
        leave_domain(saved)


def run(node, wall: list[float], answer_after_s: float, seconds: float, warm_up_s: float = 0.5) -> float:
    """Simulated seconds per wall second over ``seconds`` of wall time after ``warm_up_s`` (time starts),
    with each frame answered ``answer_after_s`` after it went out; the node's timer fires every TICK_S."""
    frames = node.scene.frames
    due: list[tuple[float, object]] = []
    answered, sim0 = 0, None
    start = wall[0]
    next_tick = start
    while wall[0] < start + warm_up_s + seconds:
        if sim0 is None and wall[0] >= start + warm_up_s:
            sim0 = node.world.time
        if wall[0] >= next_tick - 1e-9:
            node._tick()
            next_tick += TICK_S
        due += [(wall[0] + answer_after_s, stamp) for stamp in frames[answered:]]
        answered = len(frames)
        while due and due[0][0] <= wall[0] + 1e-9:
            node.answered(ANSWER, due.pop(0)[1])
        wall[0] += 0.001
    return (node.world.time - sim0) / seconds


def test_a_graph_that_answers_within_the_frame_period_runs_at_real_time(paced_node):
    node, wall = paced_node
    rate = run(node, wall, answer_after_s=0.02, seconds=3.0)
    assert rate == pytest.approx(1.0, abs=0.02), f"{rate:.3f} x real time with answers in 20 ms of 30 ms frames"


def test_a_graph_slower_than_the_frame_period_holds_simulated_time_back_frame_by_frame(paced_node):
    node, wall = paced_node
    rate = run(node, wall, answer_after_s=0.06, seconds=3.0)
    # each 30 ms frame waits 60 ms for its answer, and the next goes out at once (not at the next timer
    # tick, which made it 0.43): half of real time
    assert rate == pytest.approx(0.5, abs=0.03), f"{rate:.3f} x real time with answers in 60 ms of 30 ms frames"
    assert node.gate.timeouts == 0
