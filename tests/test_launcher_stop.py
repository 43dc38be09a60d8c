"""The launcher's stop order: recorders (stop_first) are stopped and waited for before any other node."""
from __future__ import annotations

import io
import sys
import time

from vs_tools import launcher as launcher_module
from vs_tools.launch_file import load_launch_file
from vs_tools.launcher import Launcher, NodeSpec

# a stand-in node: says when it is ready, and on SIGINT when it got it and when it leaves
NODE = """
import signal, sys, time
name, linger = sys.argv[1], float(sys.argv[2])
def stop(*_):
    print(f"sigint {name} {time.monotonic()}", flush=True)
    time.sleep(linger)
    print(f"exit {name} {time.monotonic()}", flush=True)
    sys.exit(0)
signal.signal(signal.SIGINT, stop)
print("ready", flush=True)
while True:
    time.sleep(0.02)
"""


def test_a_stop_first_node_is_gone_before_the_others_get_their_sigint(monkeypatch):
    monkeypatch.setattr(launcher_module, "node_command",
                        lambda spec, inline: [sys.executable, "-c", NODE, spec.name,
                                              "0.4" if spec.stop_first else "0.0"])
    out = io.StringIO()
    specs = [NodeSpec("vs_x", "a", "sim", "/"), NodeSpec("vs_tools", "recorder", "recorder", "/", stop_first=True),
             NodeSpec("vs_x", "b", "driver", "/")]
    launcher = Launcher(specs, out=out)
    launcher.start()
    try:
        end = time.monotonic() + 20.0
        while out.getvalue().count("] ready") < 3:
            assert time.monotonic() < end, out.getvalue()
            launcher._pump(0.05)
        launcher.stop()
    finally:
        for proc in launcher.procs.values():
            if proc.poll() is None:
                proc.kill()
    events = {}
    for line in out.getvalue().splitlines():
        words = line.split()
        if len(words) == 4 and words[1] in ("sigint", "exit"):
            events[(words[1], words[2])] = float(words[3])
    assert set(events) == {(e, n) for e in ("sigint", "exit") for n in ("sim", "recorder", "driver")}, out.getvalue()
    assert events[("exit", "recorder")] <= min(events[("sigint", "sim")], events[("sigint", "driver")])
    assert not launcher.failed


def test_launch_files_make_recorders_stop_first(tmp_path):
    graph = tmp_path / "g.launch.yaml"
    graph.write_text("launch:\n  - node: {pkg: vs_tools, exec: recorder, name: rec}\n"
                     "  - node: {pkg: vs_perception, exec: blob_detector, name: det}\n")
    specs = {s.name: s for s in load_launch_file(graph, {})}
    assert specs["rec"].stop_first and not specs["det"].stop_first
