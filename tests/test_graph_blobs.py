"""The first graph end to end: sim and blob detector as processes under `vs launch`."""
from __future__ import annotations

import os
import re
import signal
import subprocess

import pytest

from graph_helpers import LAUNCH_FILES, OutputWatcher, end_launch, private_env, vs_command

pytestmark = pytest.mark.graph


def test_features_match_ground_truth(tmp_path, monkeypatch):
    """Every detected blob centre within 0.5 px of the projected disc centre, order never changing."""
    from vs_common.stamps import stamp_ns
    from vs_tools.bag_analysis import compare_features, read_topic
    from vs_tools.demo import graph_run, wait_sim_time

    for key, value in private_env().items():
        monkeypatch.setenv(key, value)
    bag = tmp_path / "bag"
    # 4 s of the graph's own time (100 frames), however long the start takes on a loaded machine
    with graph_run("blobs_sim", bag, tmp_path / "launch.log", max_duration=120) as (launcher, node):
        wait_sim_time(node, 4.0, timeout=90)
    assert launcher.exit_code == 0 and not launcher.failed, launcher.log_text[-3000:]
    features = read_topic(bag, "/marco/features")
    assert features, launcher.log_text[-3000:]
    # the recorder subscribes to each topic as discovery finds it (Fast DDS: up to ~3 s after the others, seen
    # on CI): the frames before it heard the detector are not the detector's to answer in this recording
    first = min(stamp_ns(m.header.stamp) for _, m in features)
    truth = [(t, m) for t, m in read_topic(bag, "/marco/ground_truth/features") if stamp_ns(m.header.stamp) >= first]
    result = compare_features(features, truth)
    assert result.frames >= 20, result.summary()
    assert result.answered >= result.frames - 2, result.summary()  # the last frames may be cut by the stop
    assert result.complete == result.answered, result.summary()
    assert result.max_error < 0.5, result.summary()
    assert result.order_changes == 0, result.summary()


def test_killing_the_detector_stops_the_graph_and_reports_it():
    env = private_env()
    proc = subprocess.Popen(vs_command("launch", str(LAUNCH_FILES / "blobs_sim.launch.yaml")), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, env=env)
    watch = OutputWatcher(proc)
    try:
        started = watch.wait_for(lambda l: "started marco/blob_detector" in l, 30)
        assert started, watch.text()
        pid = int(re.search(r"pid (\d+)", started).group(1))
        assert watch.wait_for(lambda l: "[marco/sim]" in l and "scene blobs" in l, 30), watch.text()
        # the nodes are announced on ros_discovery_info as rmw does, so ros2 node list would show them too.
        # Each call is a snapshot after --spin-time of discovery; a process that has started may not have made
        # its node yet (imports take seconds on a loaded machine), so it is asked again, never more than needed
        seen = []
        for _ in range(6):
            nodes = subprocess.run(vs_command("node", "list", "--spin-time", "5"), capture_output=True, text=True,
                                   env=env, timeout=60)
            seen.append(nodes.stdout + nodes.stderr)
            if nodes.stdout.split() == ["/marco/blob_detector", "/marco/sim"]:
                break
        assert nodes.stdout.split() == ["/marco/blob_detector", "/marco/sim"], "\n---\n".join(seen)
        os.kill(pid, signal.SIGKILL)
        code = proc.wait(timeout=20)
    finally:
        end_launch(proc, watch)
    text = watch.text()
    assert code != 0, text
    assert "marco/blob_detector was killed by SIGKILL" in text, text
    assert "stopping the graph" in text, text
    assert "failed: marco/blob_detector" in text, text


def test_bad_launch_file_is_refused_with_its_problem(tmp_path):
    graph = tmp_path / "bad.launch.yaml"
    graph.write_text("launch:\n  - node: {pkg: vs_sim, exec: no_such_node}\n")
    out = subprocess.run(vs_command("launch", str(graph)), capture_output=True, text=True, env=private_env(),
                         timeout=60)
    assert out.returncode == 2
    assert "no executable 'no_such_node'" in out.stderr
