"""A recording of the demo graph replays with the same messages and timing, and rosbags reads it."""
from __future__ import annotations

import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Reader

from graph_helpers import LAUNCH_FILES, OutputWatcher, private_env, vs_command

pytestmark = pytest.mark.graph

TOPICS = ["/marco/features", "/marco/ground_truth/features", "/marco/camera/camera_info", "/marco/camera/image_raw"]
# about 3 s of the 25 Hz camera on every topic: enough spacings and span to compare the replay against
PER_TOPIC = 75


def _messages(bag) -> dict[str, list[tuple[int, bytes]]]:
    out: dict[str, list] = {}
    with Reader(bag) as reader:
        for conn, stamp, data in reader.messages():
            out.setdefault(conn.topic, []).append((stamp, bytes(data)))
    return out


def _flushed(bag: Path) -> dict[str, int]:
    """Messages per topic a running recorder has flushed to its MCAP file (read as a killed one's would be)."""
    from vs_tools.mcap_recovery import BagDamaged, scan_mcap

    counts: dict[str, int] = {}
    for mcap in bag.glob("*.mcap"):
        try:
            scan = scan_mcap(mcap)
        except BagDamaged:  # the file exists, its header not yet flushed
            continue
        for cid, n in scan.counts.items():
            topic = scan.channels[cid][1]
            counts[topic] = counts.get(topic, 0) + n
    return counts


def _wait_until(predicate, timeout: float, what: str, alive=lambda: True, context=lambda: "") -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert alive(), f"ended before {what}: {context()}"
        assert time.monotonic() < deadline, f"not within {timeout} s: {what}; {context()}"
        time.sleep(0.5)  # each look reads the whole growing file


def test_record_then_play_gives_the_same_messages_and_timing(tmp_path, monkeypatch):
    from vs_tools.demo import recorder_spec
    from vs_tools.launch_file import load_launch_file
    from vs_tools.launcher import Launcher

    env = private_env()
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    first, log_path = tmp_path / "first", tmp_path / "launch.log"
    spec = recorder_spec(first)
    spec.params = {"output": str(first), "topics": TOPICS}
    with open(log_path, "w") as log:
        launcher = Launcher(load_launch_file(LAUNCH_FILES / "blobs_sim.launch.yaml") + [spec], out=log)
        result: dict = {}
        thread = threading.Thread(target=lambda: result.setdefault("code", launcher.run()), daemon=True)
        thread.start()
        try:
            # a loaded machine takes many seconds to start the simulator: record until every topic has data
            _wait_until(lambda: all(_flushed(first).get(t, 0) >= PER_TOPIC for t in TOPICS), 180.0,
                        f"{PER_TOPIC} messages recorded on every topic", alive=thread.is_alive,
                        context=lambda: f"flushed {_flushed(first)}\n{log_path.read_text()[-3000:]}")
        finally:
            launcher.request_stop()
            thread.join(60)
    assert result.get("code") == 0, log_path.read_text()[-3000:]
    a = _messages(first)
    assert set(a) == set(TOPICS), sorted(a)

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
        # the play's last messages may still be on their way: stop the recorder once it has flushed them all
        expected = {topic: len(msgs) for topic, msgs in a.items()}
        _wait_until(lambda: _flushed(second) == expected, 30.0, f"the replay recorded whole, {expected}",
                    alive=lambda: rec.poll() is None, context=lambda: f"flushed {_flushed(second)}\n{watch.text()}")
        rec.send_signal(subprocess.signal.SIGINT)
        assert rec.wait(timeout=20) == 0, watch.text()
    finally:
        if rec.poll() is None:
            rec.kill()
    b = _messages(second)
    assert set(b) == set(a), sorted(b)
    for topic in TOPICS:
        assert [m for _, m in b[topic]] == [m for _, m in a[topic]], f"{topic}: replayed messages differ"
        ta = np.diff([t for t, _ in a[topic]]) / 1e6
        tb = np.diff([t for t, _ in b[topic]]) / 1e6
        # replay reproduces the recorded spacing (a few ms off on a loaded 2-core machine); a player that sent
        # as fast as it could, or at another rate, would be off by the whole 40 ms of the camera's period
        assert np.median(np.abs(ta - tb)) < 0.3 * np.median(ta), f"{topic}: spacing differs (ms) {np.abs(ta - tb)}"
        span_a, span_b = a[topic][-1][0] - a[topic][0][0], b[topic][-1][0] - b[topic][0][0]
        assert abs(span_b - span_a) / span_a < 0.05, f"{topic}: duration {span_b / 1e9:.3f} s vs {span_a / 1e9:.3f} s"
    info = subprocess.run(vs_command("bag", "info", str(second)), capture_output=True, text=True, env=env)
    assert info.returncode == 0 and "/marco/features" in info.stdout
