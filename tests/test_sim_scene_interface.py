"""The simulator node's scene interface (vs_sim.node_scenes.base.SimScene): a scene the node has never heard
of plugs in by one entry in SCENES, declares its parameters through the node, and is called in the order
the interface states, every physics step and every camera frame."""
from __future__ import annotations

import time
from types import SimpleNamespace

import pytest

from graph_helpers import join_domain, leave_domain, private_env
from vs_sim.node_scenes import SCENES
from vs_sim.node_scenes.base import SimScene


class ProbeScene(SimScene):
    """Records the node's calls: (what, physics steps done, ...)."""

    # a frame every third step; a parameter of its own, given on the command line below
    PARAMETERS = {"camera.period": 0.03, "time_step": 0.01, "probe.label": "default"}

    def __init__(self, node, p: dict) -> None:
        super().__init__(node, p)
        self.calls: list[tuple] = []
        self.label = p["probe.label"]

    def before_physics(self, dt: float) -> None:
        self.calls.append(("before", self.node.step_count, dt))

    def after_physics(self, dt: float) -> None:
        self.calls.append(("after", self.node.step_count, round(self.world.time / dt)))

    def publish_state(self, stamp, frame_due: bool) -> None:
        self.calls.append(("state", self.node.step_count, frame_due, stamp.sec * 10**9 + stamp.nanosec))

    def publish_frame(self, stamp, await_answers) -> None:
        await_answers(stamp)
        self.calls.append(("frame", self.node.step_count))

    def diagnostics(self, now: float) -> dict:
        return {"probe_label": self.label}

    def close(self) -> None:
        self.calls.append(("close",))


@pytest.fixture
def probe_node(monkeypatch):
    from vs_runtime.ros import init, try_shutdown
    from vs_sim.sim_node import SimNode

    monkeypatch.setitem(SCENES, "probe", ProbeScene)
    saved = join_domain(private_env())
    init(args=["prog", "--ros-args", "-p", "scene:=probe", "-p", "real_time_factor:=0.0",
               "-p", "probe.label:=given"])
    node = SimNode()
    node.destroyed = False
    try:
        yield node
    finally:
        if not node.destroyed:
            node.destroy_node()
        try_shutdown()
        leave_domain(saved)


def test_a_scene_the_node_does_not_know_is_stepped_framed_and_reported_in_the_stated_order(probe_node):
    from vs_runtime.ros import spin_once

    scene = probe_node.scene
    assert isinstance(scene, ProbeScene) and scene.label == "given"  # its parameters, declared by the node
    assert probe_node.get_parameter("time_step").value == 0.01  # its defaults replace the node's
    end = time.monotonic() + 30.0
    while probe_node.step_count < 12 and time.monotonic() < end:
        spin_once(probe_node, timeout_sec=0.05)
    steps = probe_node.step_count
    assert steps >= 12, f"{steps} physics steps in 30 s"

    expected = []
    for k in range(1, steps + 1):  # k: the step just done
        expected += [("before", k - 1, 0.01), ("after", k, k), ("state", k, k % 3 == 0, k * 10_000_000)]
        if k % 3 == 0:
            expected.append(("frame", k))
    assert scene.calls[:len(expected)] == expected
    assert probe_node.frames == steps // 3

    reports: list = []  # the scene's values join the simulator's /diagnostics
    probe_node.diag_pub = SimpleNamespace(publish=reports.append)
    probe_node._report()
    values = {kv.key: kv.value for kv in reports[0].status[0].values}
    assert values["probe_label"] == "given" and values["frames"] == str(probe_node.frames), values

    probe_node.destroy_node()
    probe_node.destroyed = True
    assert scene.calls[-1] == ("close",)


def test_an_unknown_scene_is_refused_with_the_known_ones(monkeypatch):
    from vs_runtime.ros import init, try_shutdown
    from vs_sim.sim_node import SimNode

    saved = join_domain(private_env())
    init(args=["prog", "--ros-args", "-p", "scene:=nowhere"])
    try:
        with pytest.raises(ValueError, match=r"unknown scene 'nowhere': expected one of \['blobs', 'icaro', "):
            SimNode()
    finally:
        try_shutdown()
        leave_domain(saved)
