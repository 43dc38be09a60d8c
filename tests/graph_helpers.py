"""Helpers for tests that start node processes: private DDS domains, the vs CLI, waiting on output."""
from __future__ import annotations

import fcntl
import itertools
import os
import random
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LAUNCH_FILES = ROOT / "config" / "launch"


# Domains in turn from a random start: no two tests of one run share a domain (a graph of an earlier
# test still shutting down must not talk to the next one). Test runs side by side on one machine (two
# checkouts, CI beside a developer) would still meet on a domain now and then, and a second /clock or
# a second MARCO graph there derails a servo run: each domain handed out is also locked (flock on a
# file in the temp directory) for the rest of this process, and a domain another run holds is skipped.
# Every id but 0 (the default, a developer's own graph) up to 232, the last whose ports fit below 65536: with
# pytest-xdist each worker holds its own share, and 131 ids (100-230) left each of two workers 65, fewer than
# a run takes, so late tests met an earlier test's graph again (a /clock at 30 s before their own sim started)
_IDS = [d for d in range(1, 233) if str(d) != os.environ.get("ROS_DOMAIN_ID")]
_START = random.randrange(len(_IDS))
_DOMAINS = itertools.cycle([_IDS[(_START + i) % len(_IDS)] for i in range(len(_IDS))])
_LOCKS: dict[int, object] = {}
_LOCK_DIR = Path(tempfile.gettempdir()) / "vs_test_domains"


def _claim(domain: int) -> bool:
    if domain in _LOCKS:
        return True
    _LOCK_DIR.mkdir(exist_ok=True)
    handle = open(_LOCK_DIR / f"{domain}.lock", "w")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.close()
        return False
    _LOCKS[domain] = handle  # held, open, until this process ends
    return True


def fresh_domain() -> int:
    """A ROS domain id no other test of this run has had (until all of them have been handed out) and no
    other test run on this machine, nor another worker of this one, holds."""
    for _ in range(len(_IDS)):
        domain = next(_DOMAINS)
        if _claim(domain):
            return domain
    raise RuntimeError("every ROS domain 1-232 is held by other test runs on this machine")


def private_env(**extra: str) -> dict[str, str]:
    """Environment for a graph that sees nothing but itself: its own domain, loopback only."""
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(fresh_domain()), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1")
    env.update(extra)
    return env


DOMAIN_KEYS = ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")


def join_domain(env: dict[str, str]) -> dict[str, str | None]:
    """This process into ``env``'s domain (before its init); what to give :func:`leave_domain` after."""
    saved = {k: os.environ.get(k) for k in DOMAIN_KEYS}
    os.environ.update({k: env[k] for k in DOMAIN_KEYS})
    return saved


def leave_domain(saved: dict[str, str | None]) -> None:
    """The domain settings this process had before :func:`join_domain`."""
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


def vs_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "vs_tools.cli", *args]


class OutputWatcher:
    """Collects a process's output lines in a thread so tests can wait for a line without sleeping blindly."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.proc = proc
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        for raw in self.proc.stdout:
            with self._cond:
                self.lines.append(raw.decode(errors="replace").rstrip("\n"))
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    def wait_for(self, predicate, timeout: float) -> str | None:
        end = time.monotonic() + timeout
        seen = 0
        with self._cond:
            while True:
                for line in self.lines[seen:]:
                    if predicate(line):
                        return line
                seen = len(self.lines)
                left = end - time.monotonic()
                if left <= 0 or (self.proc.poll() is not None and not self._thread.is_alive()):
                    return None
                self._cond.wait(min(left, 0.2))

    def text(self) -> str:
        with self._cond:
            return "\n".join(self.lines)


def spin_until(node, predicate, timeout: float, what: str, invariant=None, every=None, context=None,
               period: float = 0.02) -> float:
    """Spin ``node`` until ``predicate()`` holds; returns the seconds it took.

    ``invariant()`` must hold all along; ``every()`` runs each cycle (a stream of commands, say);
    ``context()`` adds to the AssertionError that names ``what`` after ``timeout`` s.
    """
    from vs_runtime.ros import spin_once

    start = time.monotonic()
    while True:
        if every is not None:
            every()
        if invariant is not None:
            assert invariant(), f"broken while waiting for: {what}"
        if predicate():
            return time.monotonic() - start
        if time.monotonic() - start > timeout:
            raise AssertionError(f"not within {timeout} s: {what}" + (f"; {context()}" if context else ""))
        spin_once(node, timeout_sec=period)


def spin_for(node, seconds: float, what: str, invariant=None, every=None, period: float = 0.02) -> None:
    """Spin ``node`` for ``seconds``, with ``invariant`` and ``every`` as in :func:`spin_until`."""
    end = time.monotonic() + seconds
    spin_until(node, lambda: time.monotonic() >= end, seconds + 1.0, what, invariant, every, period=period)


class NodeStarter:
    """Starts `vs ...` processes in a private domain that the test process joins too; kills leftovers at close()."""

    def __init__(self, monkeypatch) -> None:
        self.env = private_env()
        for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE"):
            monkeypatch.setenv(key, self.env[key])
        self.procs: list[subprocess.Popen] = []

    def __call__(self, vs_args: list[str], ready: str, timeout: float = 30.0):
        """(process, its output watcher), once it has printed a line containing ``ready``."""
        proc = subprocess.Popen(vs_command(*vs_args), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=self.env)
        self.procs.append(proc)
        watch = OutputWatcher(proc)
        assert watch.wait_for(lambda line: ready in line, timeout), watch.text()
        return proc, watch

    def close(self) -> None:
        for proc in self.procs:
            end_process(proc)


def stop_node_process(proc: subprocess.Popen, watch: OutputWatcher) -> str:
    """SIGINT to a node still running; it must exit 0 without a traceback. Returns its whole output."""
    assert proc.poll() is None, watch.text()  # nothing crashed
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=10) == 0, watch.text()
    log = watch.text()
    assert "Traceback" not in log, log
    return log


def end_process(proc: subprocess.Popen) -> None:
    """A node process that still runs is killed, and what killed Fast DDS participants left in shared
    memory (16 MiB each, vs_runtime.fastdds_shm) is removed once it is old enough to be sure of."""
    from vs_runtime.fastdds_shm import SHM_DIR, remove_zombies

    if proc.poll() is None:
        proc.kill()
        proc.wait()
    if SHM_DIR.is_dir():
        remove_zombies()


def end_launch(proc: subprocess.Popen, watch: "OutputWatcher", timeout: float = 30.0) -> None:
    """Stop a ``vs launch`` process as Ctrl-C does, and make sure that none of its nodes outlives it. Each node
    runs in a session of its own, so killing the launcher alone leaves them running: a blobs graph so left ran
    for 100 minutes, loading every later run, and a later test given its domain heard its /clock at 6000 s."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    for pid in re.findall(r"\] started .*, pid (\d+)", watch.text()):
        try:
            os.killpg(int(pid), signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass  # gone, as it should be


def close_hand_and_process(hand, proc: subprocess.Popen) -> None:
    """End of a node test: the test's own node (``hand.node``) gone, the node process killed if it still runs."""
    if hand is not None:
        hand.node.destroy_node()
    end_process(proc)


def wait_until(predicate, timeout: float, what: str) -> float:
    """Poll ``predicate`` (no node to spin: a thread or a device answers) until true; the s it took.
    AssertionError naming ``what`` after ``timeout`` s."""
    start = time.monotonic()
    while not predicate():
        if time.monotonic() - start > timeout:
            raise AssertionError(f"not within {timeout} s: {what}")
        time.sleep(0.002)  # polling a condition with a deadline
    return time.monotonic() - start
