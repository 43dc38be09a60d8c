"""A recording of the demo graph replays with the same messages and timing, and rosbags reads it."""
from __future__ import annotations

import subprocess

import numpy as np
import pytest
from rosbags.rosbag2 import Reader

from graph_helpers import GRAPHS, OutputWatcher, private_env, vs_command

pytestmark = pytest.mark.graph

TOPICS = ["/marco/features", "/marco/ground_truth/features", "/marco/camera/camera_info", "/marco/camera/image_raw"]


def _messages(bag) -> dict[str, list[tuple[int, bytes]]]:
    out: dict[str, list] = {}
    with Reader(bag) as reader:
        for conn, stamp, data in reader.messages():
            out.setdefault(conn.topic, []).append((stamp, bytes(data)))
    return out


def test_record_then_play_gives_the_same_messages_and_timing(tmp_path, monkeypatch):
    from vs_tools.demo import recorder_spec
    from vs_tools.launcher import Launcher, load_graph

    env = private_env()
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    first = tmp_path / "first"
    spec = recorder_spec(first)
    spec.params = {"output": str(first), "topics": TOPICS}
    with open(tmp_path / "launch.log", "w") as log:
        assert Launcher(load_graph(GRAPHS / "blobs_sim.yaml") + [spec], out=log).run(duration=6.0) == 0

    second = tmp_path / "second"
    rec = subprocess.Popen(vs_command("record", "-o", str(second), *TOPICS), stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, env=env)
    watch = OutputWatcher(rec)
    try:
        assert watch.wait_for(lambda l: "recording" in l, 30), watch.text()
        # the recorder subscribes to every topic: the play starts as soon as discovery has matched them all
        play = subprocess.run(vs_command("bag", "play", str(first), "--wait-for-subscribers", "30"),
                              capture_output=True, text=True, env=env,
                              timeout=120)
        assert play.returncode == 0, play.stdout + play.stderr
        # the recorder has every message once it has logged the last one; give it the play's tail
        rec.send_signal(subprocess.signal.SIGINT)
        assert rec.wait(timeout=20) == 0, watch.text()
    finally:
        if rec.poll() is None:
            rec.kill()
    a, b = _messages(first), _messages(second)
    assert set(a) == set(TOPICS), sorted(a)
    assert set(b) == set(a), sorted(b)
    for topic in TOPICS:
        assert [m for _, m in b[topic]] == [m for _, m in a[topic]], f"{topic}: replayed messages differ"
        ta = np.diff([t for t, _ in a[topic]]) / 1e6
        tb = np.diff([t for t, _ in b[topic]]) / 1e6
        # replay reproduces the recorded spacing: typical deviation a few ms on a loaded 2-core machine
        assert np.median(np.abs(ta - tb)) < 5.0, f"{topic}: spacing differs (ms) {np.abs(ta - tb)}"
        span_a, span_b = a[topic][-1][0] - a[topic][0][0], b[topic][-1][0] - b[topic][0][0]
        assert abs(span_b - span_a) / span_a < 0.05, f"{topic}: duration {span_b / 1e9:.3f} s vs {span_a / 1e9:.3f} s"
    info = subprocess.run(vs_command("bag", "info", str(second)), capture_output=True, text=True, env=env)
    assert info.returncode == 0 and "/marco/features" in info.stdout
