"""How long the Pioneer driver takes to stop the simulated robot after MARCO's controller is killed.

The graph of config/launch/marco_sim.launch.yaml (sim, blob_detector, marco_kinematics with the composite
law, pioneer_driver; separate processes, no recorder) runs at real_time_factor 1.0 from its default
start (x = -0.35 m) in a private domain, with a node of ours beside it that follows /clock and
/marco/sim/cmd_vel (what the driver sends the simulated base). At 1.8 s of simulated time, with the
robot driving at about 0.1 m/s, the controller (marco_kinematics) gets SIGKILL (a run in which the
robot was not driving then is run again, up to 3 times); the figure is the time from the kill to the first
all-zero twist on sim/cmd_vel (the driver's watchdog stop: no command for 0.5 s of simulated time),
in wall seconds and in simulated seconds.

Cases, each a fresh graph in a process of its own:

* ``off`` (the baseline): no lockstep (the simulator's lockstep.topics empty), so simulated time runs
  at the real-time factor throughout, as a real robot's does: the watchdog's 0.5 s of simulated time
  take 0.5 s / (the real-time factor the machine reaches) of wall time;
* ``2s``, ``5s``: lockstep with lockstep_timeout 2 s and 5 s (the graph's default). The simulator
  waits for the answer to the frame published before the kill until the time-out, then runs free at
  the real-time factor (vs_sim.lockstep.LockstepGate), so the watchdog fires about one time-out
  after the kill, plus the baseline's figure.

Printed per case: wall and simulated time from the kill to the stop, the wall time from the kill
until simulated time was two frames (0.12 s) on (in lockstep: the time it stood still, plus those
two frames), the rate of simulated time from then to the stop, and, for the lockstep cases,
wall time minus the time-out over the baseline's wall time (the gate costs its time-out and no more
if that ratio is about 1). Each run checks in the sim's log that the time-out it asked for is the one
that fired. ``--rounds 2`` runs the cases in ABBA order and prints each round.

    python bench/bench_watchdog_after_kill.py [--cases off,2s,5s] [--rounds 1] [--kill-at 1.8]
"""
from __future__ import annotations

import argparse
import json
import os
import random
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
for package in ("vs_runtime", "vs_common", "vs_perception", "vs_control", "vs_drivers", "vs_sim", "vs_tools"):
    sys.path.insert(0, str(ROOT / "src" / package))

NS = "/marco"
# simulated s: from the graph's start (x = -0.35 m) the robot drives at about 0.1 m/s then; from about
# 2.2 to 2.5 s the pattern is briefly lost and the controller sends null commands (no figure to take then)
KILL_AT = 1.8
START_X = "-0.35"
FRAME = 0.06  # config/marco_sim.yaml's camera.period
CASES = {"off": None, "2s": 2.0, "5s": 5.0}  # lockstep time-out, wall s; None: no lockstep
STOP_WITHIN = 60.0  # wall s after the kill before a run is given up
NOT_DRIVING, ATTEMPTS = 3, 3  # exit code of a run whose robot stood at the kill; runs of a case before giving up


class NotDriving(RuntimeError):
    """The controller was not driving the robot at the kill (the pattern lost, say): no figure to take."""


def run_case(timeout: float | None, workdir: Path, kill_at: float = KILL_AT) -> dict:
    """One graph run: kill the controller at ``kill_at`` s of sim time and time the driver's stop; the
    figures as a dict."""
    os.environ.update(ROS_DOMAIN_ID=str(random.SystemRandom().randint(100, 230)),
                      ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    from vs_runtime.interfaces import Clock, TwistStamped
    from vs_runtime.ros import Node, QoSProfile, ReliabilityPolicy, init, spin_once, try_shutdown
    from vs_common.config_files import launch_file
    from vs_tools.launch_file import load_launch_file
    from vs_tools.launcher import Launcher

    arguments = {"real_time_factor": "1.0", "x": START_X}
    if timeout is not None:
        arguments["lockstep_timeout"] = str(timeout)
    specs = load_launch_file(launch_file("marco_sim"), arguments)
    for spec in specs:
        if spec.name == "sim" and timeout is None:
            spec.params["lockstep.topics"] = [""]  # the simulator's own default: no lockstep
        if spec.name == "marco_kinematics":
            spec.required = False  # its death is the experiment, not a reason to stop the graph
    log_path = workdir / "launch.log"
    log = open(log_path, "w")
    launcher = Launcher(specs, out=log)
    runner = threading.Thread(target=launcher.run, args=(STOP_WITHIN + 300,), daemon=True)
    init(args=[])
    node = Node("bench_watchdog_after_kill")
    clock: list[float] = [0.0]
    trace: list[tuple[float, float]] = []  # (wall, sim) at each /clock
    cmds: list[tuple[float, float, float, float]] = []  # (wall, sim, linear.x, angular.z) on sim/cmd_vel

    def on_clock(msg) -> None:
        clock[0] = msg.clock.sec + msg.clock.nanosec * 1e-9
        trace.append((time.monotonic(), clock[0]))

    node.create_subscription(Clock, "/clock", on_clock, QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    node.create_subscription(TwistStamped, f"{NS}/sim/cmd_vel",
                             lambda m: cmds.append((time.monotonic(), clock[0], m.twist.linear.x, m.twist.angular.z)),
                             50)
    runner.start()
    try:
        deadline = time.monotonic() + 300
        while clock[0] < kill_at:
            if time.monotonic() > deadline or not runner.is_alive():
                raise RuntimeError(f"simulated time stayed at {clock[0]:.2f} s before the kill")
            spin_once(node, timeout_sec=0.05)
        moving = [c for c in cmds if c[2] != 0.0]
        if not moving or clock[0] - moving[-1][1] > 0.2:
            raise NotDriving(f"the robot was not driving at {clock[0]:.2f} s, when the controller was to be killed "
                             f"(commands, sim s and m/s: {[(round(c[1], 2), round(c[2], 3)) for c in cmds[-40:]]})")
        before = len(cmds)
        kill_wall, kill_sim = time.monotonic(), clock[0]
        os.kill(launcher.procs[f"{NS.strip('/')}/marco_kinematics"].pid, signal.SIGKILL)
        stop = None
        while stop is None:
            if time.monotonic() - kill_wall > STOP_WITHIN:
                raise RuntimeError(f"no stop on sim/cmd_vel within {STOP_WITHIN:g} s of the kill")
            spin_once(node, timeout_sec=0.02)
            stop = next((c for c in cmds[before:] if c[2] == 0.0 and c[3] == 0.0), None)
    finally:
        launcher.request_stop()
        runner.join(120)
        node.destroy_node()
        try_shutdown()
        log.close()
    text = log_path.read_text()
    fired = re.findall(r"no answer on .* for ([0-9.]+) s: going on", text)
    if timeout is None and fired:
        raise RuntimeError("the baseline without lockstep timed out a lockstep frame")
    if timeout is not None and [float(t) for t in fired[:1]] != [timeout]:
        raise RuntimeError(f"asked for a lockstep time-out of {timeout} s, the sim's log says {fired}")
    stop_wall, stop_sim = stop[0], stop[1]
    # free running (or, without lockstep, simply running): from two frames past the kill to the stop
    free = next(((w, t) for w, t in trace if w >= kill_wall and t > kill_sim + 2 * FRAME), (stop_wall, stop_sim))
    rate = (stop_sim - free[1]) / (stop_wall - free[0]) if stop_wall > free[0] else float("nan")
    pre = [(w, t) for w, t in trace if kill_wall - 2.0 <= w <= kill_wall]
    rate_before = (pre[-1][1] - pre[0][1]) / (pre[-1][0] - pre[0][0]) if len(pre) > 1 else float("nan")
    return {"wall": stop_wall - kill_wall, "sim": stop_sim - kill_sim, "still": free[0] - kill_wall,
            "rate": rate, "rate_before": rate_before, "v_at_kill": moving[-1][2],
            "watchdog_logged": "watchdog: no command" in text}


def run_in_subprocess(name: str, kill_at: float) -> dict:
    """A case in a fresh process (its own runtime context and domain); a run in which the robot was not
    driving at the kill is run again, up to ATTEMPTS times."""
    for attempt in range(1, ATTEMPTS + 1):
        with tempfile.TemporaryDirectory(prefix="bench_watchdog_") as tmp:
            out = subprocess.run([sys.executable, __file__, "--one", name, "--workdir", tmp, "--kill-at", str(kill_at)],
                                 capture_output=True, text=True, timeout=STOP_WITHIN + 600)
        if out.returncode != NOT_DRIVING:
            break
        print(f"  {name}: {out.stdout.strip().splitlines()[-1]}; attempt {attempt} of {ATTEMPTS}", flush=True)
    lines = [line for line in out.stdout.splitlines() if line.startswith("{")]
    if out.returncode != 0 or not lines:
        sys.stderr.write(out.stdout[-3000:] + out.stderr[-3000:])
        raise SystemExit(f"case {name} failed (exit {out.returncode})")
    return json.loads(lines[-1])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", default="off,2s,5s", help=f"comma-separated subset of {','.join(CASES)}")
    parser.add_argument("--rounds", type=int, default=1, help="rounds of every case, in ABBA order")
    parser.add_argument("--kill-at", type=float, default=KILL_AT, help="simulated s at which to kill the controller")
    parser.add_argument("--one", choices=list(CASES), help=argparse.SUPPRESS)
    parser.add_argument("--workdir", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.one:
        try:
            print(json.dumps(run_case(CASES[args.one], args.workdir, args.kill_at)))
        except NotDriving as exc:
            print(exc)
            raise SystemExit(NOT_DRIVING) from None
        return
    names = [n for n in args.cases.split(",") if n]
    unknown = set(names) - set(CASES)
    if unknown or not names:
        parser.error(f"--cases: unknown {sorted(unknown)}; expected a subset of {','.join(CASES)}")
    if args.rounds < 1:
        parser.error("--rounds must be at least 1")
    runtime = os.environ.get("VS_RUNTIME", "") or "default (rclpy where it imports)"
    print(f"MARCO graph at real_time_factor 1.0, controller SIGKILLed at {args.kill_at:g} s of sim time; runtime "
          f"{runtime}; cases {names}, {args.rounds} round(s), ABBA; load average {os.getloadavg()[0]:.1f}")
    results: dict[str, list[dict]] = {n: [] for n in names}
    for r in range(args.rounds):
        for name in (names if r % 2 == 0 else names[::-1]):
            res = run_in_subprocess(name, args.kill_at)
            results[name].append(res)
            print(f"  round {r + 1} {name:>3}: stop {res['wall']:6.2f} s wall, {res['sim']:.2f} s sim after the kill; "
                  f"+2 frames after {res['still']:.2f} s, then {res['rate']:.2f} x real time "
                  f"(before the kill {res['rate_before']:.2f}); v at the kill {res['v_at_kill']:.3f} m/s", flush=True)
    med = {n: {k: statistics.median(r[k] for r in rs) for k in ("wall", "sim", "still", "rate")}
           for n, rs in results.items()}
    print(f"\n{'case':<6}{'lockstep time-out':>18}{'stop, wall':>12}{'stop, sim':>11}{'+2 frames':>12}"
          f"{'then x RT':>11}{'(wall - time-out) / off':>25}")
    for n in names:
        m, timeout = med[n], CASES[n]
        ratio = ""
        if timeout is not None and "off" in med:
            ratio = f"{(m['wall'] - timeout) / med['off']['wall']:.2f}"
        print(f"{n:<6}{'none' if timeout is None else f'{timeout:g} s':>18}{m['wall']:>10.2f} s{m['sim']:>9.2f} s"
              f"{m['still']:>10.2f} s{m['rate']:>11.2f}{ratio:>25}")
    load = os.getloadavg()[0]
    print(f"medians over {args.rounds} round(s); load average at the end {load:.1f}")


if __name__ == "__main__":
    main()
