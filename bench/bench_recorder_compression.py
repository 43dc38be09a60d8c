"""What zstd chunk compression saves a MARCO recording, and what it costs the recorder.

Two `vs record -a --use-sim-time` processes record the same run of config/launch/marco_sim.launch.yaml (sim,
blob detector, composite law, Pioneer driver; real_time_factor 1.0) side by side in a private domain:

* **plain** (the baseline): uncompressed MCAP chunks, the recorder's default;
* **zstd_fast** (`--storage-preset-profile zstd_fast`): chunks compressed with zstd at
  vs_tools.bag.STORAGE_PRESETS' level.

Both see the same messages (their counts are printed), on the same loaded machine at the same time, so
the ratios compare like with like. For each: the bag's size (every file of its directory, as `ros2 bag
info` counts it), its messages, and the recorder's CPU time (user + system, all threads) from the moment
the graph starts to the end of its close (the CPU before, imports and discovery, is left out), per second
of recording. Then each bag is read back whole with rosbags (every message), timed: what the
decompression costs a reader.

    python bench/bench_recorder_compression.py [--seconds 14] [--keep DIR]
"""
from __future__ import annotations

import argparse
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
for package in ("vs_runtime", "vs_common", "vs_perception", "vs_control", "vs_drivers", "vs_sim", "vs_tools"):
    sys.path.insert(0, str(ROOT / "src" / package))

CASES = ("none", "zstd_fast")  # the first is the baseline
TICK = os.sysconf("SC_CLK_TCK")


@dataclass
class Recording:
    preset: str
    bag: Path
    cpu_s: float = 0.0
    wall_s: float = 0.0
    size: int = 0
    messages: int = 0
    read_s: float = 0.0


def process_cpu(pid: int) -> float:
    """User + system CPU seconds of a running process, every thread (/proc/PID/stat utime, stime)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


class Recorder:
    def __init__(self, preset: str, bag: Path, env: dict[str, str]) -> None:
        self.result = Recording(preset, bag)
        cmd = [sys.executable, "-m", "vs_tools.cli", "record", "-a", "--use-sim-time", "-o", str(bag),
               "--storage-preset-profile", preset]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env)
        self.lines: list[str] = []
        self.ready = threading.Event()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for raw in self.proc.stdout:
            line = raw.decode(errors="replace").rstrip()
            self.lines.append(line)
            if "recording" in line:
                self.ready.set()

    def start_counting(self) -> None:
        self._cpu0, self._t0 = process_cpu(self.proc.pid), time.monotonic()

    def stop(self) -> None:
        self.proc.send_signal(signal.SIGINT)

    def wait(self) -> Recording:
        _, status, usage = os.wait4(self.proc.pid, 0)
        self.proc.returncode = os.waitstatus_to_exitcode(status)
        if self.proc.returncode != 0:
            raise RuntimeError(f"recorder {self.result.preset} ended with {self.proc.returncode}:\n"
                               + "\n".join(self.lines[-30:]))
        r = self.result
        r.cpu_s = usage.ru_utime + usage.ru_stime - self._cpu0
        r.wall_s = time.monotonic() - self._t0
        r.size = sum(p.stat().st_size for p in r.bag.iterdir() if p.is_file())
        r.messages = yaml.safe_load((r.bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"][
            "message_count"]
        return r


def read_back(r: Recording) -> None:
    from rosbags.rosbag2 import Reader

    start, n = time.perf_counter(), 0
    with Reader(r.bag) as reader:
        for _ in reader.messages():
            n += 1
    r.read_s = time.perf_counter() - start
    if n != r.messages:
        raise RuntimeError(f"{r.bag}: read back {n} of {r.messages} messages")


def run(seconds: float, workdir: Path) -> list[Recording]:
    os.environ.update(ROS_DOMAIN_ID=str(random.SystemRandom().randint(100, 230)),
                      ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    from vs_tools.demo import graph_run, wait_sim_time

    recorders = [Recorder(preset, workdir / preset, dict(os.environ)) for preset in CASES]
    try:
        for rec in recorders:
            if not rec.ready.wait(60):
                raise RuntimeError(f"recorder {rec.result.preset} did not start:\n" + "\n".join(rec.lines))
            rec.start_counting()
        with graph_run("marco_sim", None, workdir / "launch.log", {"real_time_factor": "1.0"},
                       max_duration=6 * seconds + 120) as (launcher, node):
            wait_sim_time(node, seconds, timeout=6 * seconds + 90)
        # the graph has stopped: what was sent has arrived once the recorders have nothing more to take
        for rec in recorders:
            rec.stop()
        results = [rec.wait() for rec in recorders]
    finally:
        for rec in recorders:
            if rec.proc.poll() is None:
                rec.proc.kill()
    if launcher.failed or launcher.exit_code not in (0, None):
        print(launcher.log_text[-4000:], file=sys.stderr)
        raise RuntimeError(f"the MARCO graph failed (exit code {launcher.exit_code}); its log is above")
    for r in results:
        read_back(r)
    return results


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=14.0, help="sim seconds of the MARCO run")
    parser.add_argument("--keep", type=Path, default=None, help="keep the two bags in this directory")
    args = parser.parse_args()
    workdir = Path(tempfile.mkdtemp(prefix="bench_compression_", dir=args.keep))
    try:
        results = run(args.seconds, workdir)
    finally:
        if args.keep is None:
            shutil.rmtree(workdir, ignore_errors=True)
    base = results[0]
    print(f"MARCO run, {args.seconds:g} s of sim time, both recorders side by side "
          f"(load {os.getloadavg()[0]:.1f}, {os.cpu_count()} cores)")
    print(f"{'preset':<10} {'messages':>8} {'size MB':>9} {'CPU s':>7} {'CPU/s':>6} {'read s':>7}   "
          f"ratios to {base.preset}: size, CPU, read")
    for r in results:
        print(f"{r.preset:<10} {r.messages:>8} {r.size / 1e6:>9.1f} {r.cpu_s:>7.2f} {r.cpu_s / r.wall_s:>6.2f} "
              f"{r.read_s:>7.2f}   x{r.size / base.size:.3f}, x{r.cpu_s / base.cpu_s:.2f}, "
              f"x{r.read_s / base.read_s:.2f}")
    if args.keep is not None:
        print(f"bags kept in {workdir}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
