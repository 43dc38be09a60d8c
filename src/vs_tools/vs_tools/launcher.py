"""The launcher: the nodes of a launch file (vs_tools.launch_file) as processes, their output prefixed,
stopped together.

Beyond ros2 launch: recorders are stopped, and waited for, before the others; the launch ends with
a failure if any node failed.
"""
from __future__ import annotations

import os
import selectors
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from vs_common.entry_points import node_module


@dataclass
class NodeSpec:
    """One node to start, as a launch file's ``node`` entity says (required: ``on_exit: shutdown``)."""

    package: str
    executable: str
    name: str
    namespace: str
    param_files: list[str] = field(default_factory=list)
    params: dict[str, Any] = field(default_factory=dict)
    remappings: dict[str, str] = field(default_factory=dict)
    required: bool = True
    extra_args: list[str] = field(default_factory=list)
    # stopped, and waited for, before the others: a recorder closes its bag while every publisher is
    # still there (cyclonedds-python has crashed in take() as writers went, losing the bag's metadata)
    stop_first: bool = False
    # added to the node's environment (ROS 2 launch's ``env``): VS_RUNTIME=dds runs one node on the
    # embedded runtime in a graph of rclpy nodes, as a machine without ROS 2 would
    env: dict[str, str] = field(default_factory=dict)

    def ros_args(self, inline_params_file: str | None) -> list[str]:
        args = ["--ros-args", "-r", f"__node:={self.name}", "-r", f"__ns:={self.namespace}"]
        for f in self.param_files:
            args += ["--params-file", f]
        if inline_params_file:
            args += ["--params-file", inline_params_file]
        for src, dst in self.remappings.items():
            args += ["-r", f"{src}:={dst}"]
        return args + self.extra_args


def write_inline_params(spec: NodeSpec, directory: Path) -> str | None:
    """The node's own parameters (its ``{name, value}`` entries) as a parameter file in ``directory``
    (None if it has none), to follow its parameter files on its command line, as launch_ros does.

    Under the node's fully qualified name, as launch_ros writes them for a node of known name and
    namespace, not /**: rcl puts every -p and --params-file into one table
    of node patterns, each where it first appeared, and rclpy applies the matching ones in that order
    (vs_runtime.rosargs.node_param_overrides), so a /** here would join the /** of an earlier file and
    lose to that file's /**/sim. The node's own name is new to the table unless a parameter file used it.
    """
    if not spec.params:
        return None
    fqn = f"{spec.namespace.rstrip('/')}/{spec.name}"
    # named by the whole name: two nodes called sim in two namespaces must not share (and race for) a file
    path = directory / f"{fqn.strip('/').replace('/', '.')}.yaml"
    path.write_text(yaml.safe_dump({fqn: {"ros__parameters": spec.params}}))
    return str(path)


def node_command(spec: NodeSpec, inline_params_file: str | None) -> list[str]:
    return [sys.executable, "-u", "-m", node_module(spec.package, spec.executable), *spec.ros_args(inline_params_file)]


class Launcher:
    """Runs NodeSpecs as child processes, prefixes their output, stops them all together."""

    def __init__(self, specs: list[NodeSpec], out=None) -> None:
        self.specs = specs
        self.out = out or sys.stdout
        self.procs: dict[str, subprocess.Popen] = {}
        self._tmp = tempfile.TemporaryDirectory(prefix="vs_launch_")
        self.failed: list[str] = []
        self._stopping = False
        self._stop_requested = threading.Event()

    def _say(self, text: str) -> None:
        self.out.write(f"[launch] {text}\n")
        self.out.flush()

    def start(self) -> None:
        for spec in self.specs:
            inline = write_inline_params(spec, Path(self._tmp.name))
            label = f"{spec.namespace.rstrip('/')}/{spec.name}".lstrip("/")
            proc = subprocess.Popen(node_command(spec, inline), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, start_new_session=True,
                                    env={**os.environ, **spec.env} if spec.env else None)
            self.procs[label] = proc
            self._say(f"started {label} ({spec.package} {spec.executable}), pid {proc.pid}")
        self._sel = selectors.DefaultSelector()
        for label, proc in self.procs.items():
            os.set_blocking(proc.stdout.fileno(), False)
            self._sel.register(proc.stdout, selectors.EVENT_READ, label)
        self._partial: dict[str, bytes] = {label: b"" for label in self.procs}

    def _pump(self, timeout: float) -> None:
        for key, _ in self._sel.select(timeout):
            label = key.data
            try:
                chunk = key.fileobj.read()
            except (OSError, ValueError):
                chunk = b""
            if not chunk:
                self._sel.unregister(key.fileobj)
                self._flush_partial(label)
                continue
            data = self._partial[label] + chunk
            *lines, self._partial[label] = data.split(b"\n")
            for line in lines:
                self.out.write(f"[{label}] {line.decode(errors='replace')}\n")
            self.out.flush()

    def _flush_partial(self, label: str) -> None:
        if self._partial.get(label):
            self.out.write(f"[{label}] {self._partial[label].decode(errors='replace')}\n")
            self._partial[label] = b""

    def _check_exits(self) -> bool:
        """True when the graph must stop: a required node ended (a failure unless we asked it to)."""
        stop = False
        for spec, (label, proc) in zip(self.specs, self.procs.items()):
            code = proc.poll()
            if code is None or getattr(proc, "_reported", False):
                continue
            proc._reported = True
            if code < 0:
                how = f"was killed by {signal.Signals(-code).name}"
            else:
                how = f"exited with code {code}"
            if code != 0:
                self.failed.append(label)
                self._say(f"{label} {how}")
            else:
                self._say(f"{label} exited cleanly")
            if spec.required:
                if not self._stopping:
                    self._say(f"{label} is required: stopping the graph")
                stop = True
        return stop

    def request_stop(self) -> None:
        """Ask a running ``run()`` (in another thread) to stop the graph as Ctrl-C would."""
        self._stop_requested.set()

    def stop(self, grace: float = 5.0) -> None:
        if self._stopping:
            return  # each node gets one SIGINT: a second would interrupt its own clean-up
        self._stopping = True
        first = [proc for spec, proc in zip(self.specs, self.procs.values()) if spec.stop_first]
        for group in (first, list(self.procs.values())):
            for proc in group:
                if proc.poll() is None:
                    try:
                        os.killpg(proc.pid, signal.SIGINT)
                    except ProcessLookupError:
                        pass
            if group is first:
                deadline = time.monotonic() + grace
                while first and time.monotonic() < deadline and any(p.poll() is None for p in first):
                    self._pump(0.05)
        deadline = time.monotonic() + grace
        for sig, wait in ((None, grace), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
            if sig is not None:
                for proc in self.procs.values():
                    if proc.poll() is None:
                        try:
                            os.killpg(proc.pid, sig)
                        except ProcessLookupError:
                            pass
                deadline = time.monotonic() + wait
            while time.monotonic() < deadline and any(p.poll() is None for p in self.procs.values()):
                self._pump(0.05)
            if all(p.poll() is not None for p in self.procs.values()):
                break
        for _ in range(20):  # drain what the children printed on their way out
            if not self._sel.get_map():
                break
            self._pump(0.05)
        for label in self.procs:
            self._flush_partial(label)
        for spec, (label, proc) in zip(self.specs, self.procs.items()):
            code = proc.poll()
            # a node we stopped may end by our signal; only other endings count as failures
            if code not in (0, None, -signal.SIGINT, -signal.SIGTERM) and label not in self.failed \
                    and not getattr(proc, "_reported", False):
                self.failed.append(label)
                self._say(f"{label} exited with code {code} while stopping")

    def run(self, duration: float | None = None) -> int:
        """Run until Ctrl-C, a required node's end, or ``duration`` seconds. Exit code 0 only if none failed."""
        self.start()
        end = None if duration is None else time.monotonic() + duration
        try:
            while True:
                self._pump(0.1)
                if self._check_exits():
                    break
                if end is not None and time.monotonic() >= end:
                    self._say(f"{duration} s elapsed: stopping the graph")
                    break
                if self._stop_requested.is_set():
                    self._say("stop requested: stopping the graph")
                    break
        except KeyboardInterrupt:
            self._say("interrupted: stopping the graph")
        finally:
            self.stop()
            self._tmp.cleanup()
        if self.failed:
            self._say(f"failed: {', '.join(self.failed)}")
            return 1
        return 0
