"""``vs demo``: run a simulated graph, record it, and print what was measured in the recording."""
from __future__ import annotations

import shutil
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

from vs_common.config_files import launch_file
from vs_tools.launch_file import load_launch_file
from vs_tools.launcher import Launcher, NodeSpec


def recorder_spec(output: Path, topics: list[str] | None = None) -> NodeSpec:
    """A recorder of every topic, or of ``topics``."""
    params = {"output": str(output), "all": True} if topics is None else {"output": str(output), "topics": topics}
    return NodeSpec("vs_tools", "recorder", "recorder", "/", params=params, stop_first=True)


def run_recorded(scenario: str, output: Path, duration: float, arguments: dict | None = None) -> tuple[int, Path]:
    """Launch config/launch/SCENARIO.launch.yaml with a recorder for ``duration`` s; returns (launcher exit
    code, bag path)."""
    bag = output / f"{scenario}_{time.strftime('%Y%m%d_%H%M%S')}"
    if bag.exists():
        shutil.rmtree(bag)
    specs = load_launch_file(launch_file(scenario), arguments) + [recorder_spec(bag)]
    return Launcher(specs).run(duration), bag


@contextmanager
def graph_run(scenario: str, bag: Path | None, log_path: Path, arguments: dict | None = None,
              max_duration: float = 600.0, topics: list[str] | None = None,
              node_env: dict[str, dict[str, str]] | None = None):
    """Run config/launch/SCENARIO.launch.yaml with a recorder (on sim time; none if ``bag`` is None; of
    ``topics`` only if given) in a background thread, with a node of our own beside it.

    Yields (launcher, node): ``node`` follows /clock in ``node.sim_time`` and can publish into the
    graph. Leaving the block stops the graph and waits for it; ``launcher.exit_code`` and
    ``launcher.log_text`` are set then. ``node_env`` adds to the environment of the nodes it names
    (``{"sim": {"VS_RUNTIME": "dds"}}`` runs the simulator on the embedded runtime).
    """
    from vs_common.diagnostics import DIAGNOSTICS_TOPIC
    from vs_runtime.interfaces import Clock, DiagnosticArray
    from vs_runtime.ros import Node, QoSProfile, ReliabilityPolicy, init, try_shutdown

    specs = load_launch_file(launch_file(scenario), arguments)
    for spec in specs:
        spec.env.update((node_env or {}).get(spec.name, {}))
    if bag is not None:
        specs.append(recorder_spec(bag, topics))
        specs[-1].params["use_sim_time"] = True
    log = open(log_path, "w")
    launcher = Launcher(specs, out=log)
    result: dict = {}
    thread = threading.Thread(target=lambda: result.setdefault("code", launcher.run(max_duration)), daemon=True)
    init(args=[])
    node = Node("vs_demo_hand")
    node.sim_time = 0.0

    def on_clock(msg):
        node.sim_time = msg.clock.sec + msg.clock.nanosec * 1e-9

    node.create_subscription(Clock, "/clock", on_clock, QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    node.sim_status = {}  # the simulator's last /diagnostics values, for its real-time factor

    def on_diagnostics(msg):
        for status in msg.status:
            if status.name.endswith(": simulator"):
                node.sim_status = {kv.key: kv.value for kv in status.values}

    node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, on_diagnostics, 10)
    thread.start()
    try:
        yield launcher, node
    finally:
        if node.sim_status:
            print(simulator_summary(node.sim_status), flush=True)
        launcher.request_stop()
        thread.join(120)
        node.destroy_node()
        try_shutdown()
        log.close()
        launcher.exit_code = result.get("code")
        launcher.log_text = log_path.read_text()


def simulator_summary(status: dict[str, str]) -> str:
    """One line of the simulator's achieved real-time factor and frame cost, from its /diagnostics values."""
    asked = status.get("real_time_factor_asked", "?")
    asked = "as fast as lockstep allows" if asked == "0" else f"asked {asked}"
    return (f"simulator: {status.get('sim_time', '?')} s simulated at a real-time factor of "
            f"{status.get('real_time_factor_run', '?')} ({asked}; {status.get('real_time_factor', '?')} over the last "
            f"second), {status.get('frame_ms', '?')} ms of rendering and publishing per frame, "
            f"renderer {status.get('renderer', '?')}")


def wait_sim_time(node, t: float, timeout: float = 120.0, until=None) -> None:
    """Spin ``node`` until the graph's clock reaches ``t`` s (or ``until()`` holds); TimeoutError past ``timeout``."""
    from vs_runtime.ros import spin_once

    end = time.monotonic() + timeout
    while node.sim_time < t and not (until and until()):
        if time.monotonic() > end:
            raise TimeoutError(f"simulated time stayed at {node.sim_time:.2f} s, waiting for {t} s")
        spin_once(node, timeout_sec=0.05)


def held_within(errors: list[tuple[float, float]], now: float, window: float, limit: float,
                not_before: float) -> bool:
    """Whether the (time, error) samples of the last ``window`` s (more than 20 of them, the newest
    after ``not_before``) all stay below ``limit``: a demo's test of convergence."""
    recent = [e for t, e in errors if t > now - window]
    return bool(errors) and errors[-1][0] > not_before and len(recent) > 20 and max(recent) < limit


def demo_blobs(output: Path, duration: float) -> int:
    from vs_tools.bag import bag_summary
    from vs_tools.bag_analysis import compare_features, read_topic

    code, bag = run_recorded("blobs_sim", output, duration)
    if code != 0:
        print("demo: the graph failed; see the log above", file=sys.stderr)
        return code
    print(bag_summary(bag))
    statuses = [{kv.key: kv.value for kv in status.values} for _, msg in read_topic(bag, "/diagnostics")
                for status in msg.status if status.name.endswith(": simulator")]
    if statuses:
        print(simulator_summary(statuses[-1]))
    result = compare_features(read_topic(bag, "/marco/features"), read_topic(bag, "/marco/ground_truth/features"))
    print(f"\nblob features against ground truth: {result.summary()}")
    ok = result.complete > 0 and result.max_error < 0.5 and result.order_changes == 0
    print("PASS: every feature within 0.5 px, order stable" if ok else "FAIL")
    return 0 if ok else 1


def demo_marco(output: Path, duration: float) -> int:
    """MARCO closed loop from a start offset from the goal, until it converges; recorded, then reported."""
    import numpy as np

    from vs_tools import report
    from vs_tools.bag_analysis import load_servo_log
    from vs_runtime.interfaces import PolygonStamped

    bag = output / f"marco_{time.strftime('%Y%m%d_%H%M%S')}"
    errors: list[tuple[float, float]] = []
    desired: list = []
    with graph_run("marco_sim", bag, output / "marco_launch.log", {"real_time_factor": "0.0"}) as (launcher, node):
        from vs_runtime.ros import qos_profile_latched

        node.create_subscription(PolygonStamped, "/marco/desired_features",
                                 lambda m: desired.append(np.array([[p.x, p.y] for p in m.polygon.points])),
                                 qos_profile_latched)

        def on_features(msg):
            pts = np.array([[p.x, p.y] for p in msg.polygon.points])
            if desired and pts.shape == desired[-1].shape:
                errors.append((node.sim_time, float(np.linalg.norm(pts - desired[-1], axis=1).max())))

        node.create_subscription(PolygonStamped, "/marco/features", on_features, 10)

        def converged() -> bool:
            return held_within(errors, node.sim_time, window=2.0, limit=0.5, not_before=3.0)

        print(f"MARCO closed loop in simulation: running until every point stays within 0.5 px for 2 s "
              f"(at most {duration:.0f} s of simulated time) ...", flush=True)
        try:
            wait_sim_time(node, duration, timeout=20 * duration, until=converged)
        except TimeoutError as exc:
            print(f"demo: {exc}", file=sys.stderr)
    if launcher.exit_code not in (0, None) or launcher.failed:
        print(launcher.log_text[-4000:], file=sys.stderr)
        print("demo: the graph failed; the log is above", file=sys.stderr)
        return 1
    log = load_servo_log(bag, "/marco")
    rows = report.marco_summary(log)
    page = report.marco_report(bag, output / "marco_report")
    width = max(len(k) for k, _ in rows)
    print("\n".join(f"  {k:<{width}}  {v}" for k, v in rows))
    print(f"recording: {bag}\nreport:    {page}")
    ok = len(log.t) > 0 and log.error[-1].max() < 1.0
    print("PASS: converged below 1 px" if ok else "FAIL: did not converge below 1 px")
    return 0 if ok else 1


NXC100_TOPICS = ["/nxc100/target/point", "/nxc100/goal", "/nxc100/ground_truth/ball", "/nxc100/ground_truth/tool",
                 "/nxc100/move_status", "/nxc100/joint_states"]


def _calibrate(kind: str, args: list[str], log_path: Path) -> int:
    """Run `vs calibrate KIND ARGS` as its own process (it is its own ROS participant), output to the terminal."""
    import subprocess

    with open(log_path, "w") as log:
        proc = subprocess.run([sys.executable, "-m", "vs_tools.cli", "calibrate", kind, *args],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        log.write(proc.stdout)
    print(proc.stdout[-2500:], flush=True)
    return proc.returncode


def calibrate_nxc100(calibration: Path, log_dir: Path, board_period: float = 2.0) -> int:
    """Stereo calibration from the simulated chessboard (a pose every ``board_period`` s of simulated time),
    then camera-to-base with the ball on the tool."""
    calibration.mkdir(parents=True, exist_ok=True)
    args = {"calibration": str(calibration), "real_time_factor": "0.0"}
    print("1/2 stereo calibration: chessboard views ...", flush=True)
    with graph_run("nxc100_sim", None, log_dir / "nxc100_stereo_calibration.log",
                   {**args, "phase": "stereo_calibration", "board_period": str(board_period)}):
        code = _calibrate("stereo", ["--topics", "--ns", "/nxc100", "--pairs", "20", "--min-interval",
                                     str(board_period), "--timeout", "300", "--output", str(calibration)],
                          log_dir / "nxc100_calibrate_stereo.log")
    if code:
        return code
    print("2/2 camera-to-base calibration: the arm through the 20 poses of Table 3.2 ...", flush=True)
    with graph_run("nxc100_sim", None, log_dir / "nxc100_camera_to_base.log", {**args, "phase": "camera_to_base"}):
        return _calibrate("camera-to-base", ["--use-sim-time", "--timeout", "20",
                                             "-o", str(calibration / "camera_to_base.yaml")],
                          log_dir / "nxc100_calibrate_camera_to_base.log")


def demo_nxc100(output: Path, duration: float) -> int:
    """NXC-100: calibrate in simulation, then track the moving ball with the calibrated transforms."""
    from vs_tools import report

    calibration = output / "nxc100_calibration"
    code = calibrate_nxc100(calibration, output)
    if code:
        print("demo: calibration failed; its output is above", file=sys.stderr)
        return code
    bag = output / f"nxc100_{time.strftime('%Y%m%d_%H%M%S')}"
    print(f"tracking the ball for {duration:.0f} s ...", flush=True)
    with graph_run("nxc100_sim", bag, output / "nxc100_track.log", {"calibration": str(calibration)},
                   topics=NXC100_TOPICS) as (launcher, node):
        wait_sim_time(node, duration, timeout=10 * duration)
    if launcher.failed:
        print(launcher.log_text[-4000:], file=sys.stderr)
        return 1
    page, rows = report.nxc100_report(bag, output / "nxc100_report")
    width = max(len(k) for k, _ in rows)
    print("\n".join(f"  {k:<{width}}  {v}" for k, v in rows))
    print(f"recording: {bag}\nreport:    {page}")
    return 0


def demo_stereo_ibvs(output: Path, duration: float) -> int:
    """Stereo IBVS with each of the seed's three feature vectors from the same start, recorded and reported."""
    import numpy as np

    from vs_tools import report
    from vs_runtime.interfaces import PolygonStamped

    results = []
    for feature in ("stereo_2d", "points_3d", "disparity"):
        bag = output / f"stereo_ibvs_{feature}_{time.strftime('%Y%m%d_%H%M%S')}"
        worst: list[tuple[float, float]] = []
        print(f"stereo IBVS with {feature} features: until the images are within 1 px of the goal for 1 s "
              f"(at most {duration:.0f} s of simulated time) ...", flush=True)
        with graph_run("stereo_ibvs_sim", bag, output / f"stereo_ibvs_{feature}.log",
                       {"real_time_factor": "0.0", "feature": feature}) as (launcher, node):
            from vs_runtime.interfaces import Float64MultiArray
            from vs_runtime.ros import qos_profile_latched

            desired: list[np.ndarray] = []
            node.create_subscription(Float64MultiArray, "/stereo_ibvs/desired_measurements",
                                     lambda m: desired.append(np.array(m.data).reshape(-1, 4)[:, :2]),
                                     qos_profile_latched)

            def on_left(msg: PolygonStamped) -> None:
                pts = np.array([[p.x, p.y] for p in msg.polygon.points])
                if desired and pts.shape == desired[-1].shape:
                    worst.append((node.sim_time, float(np.abs(pts - desired[-1]).max())))

            node.create_subscription(PolygonStamped, "/stereo_ibvs/left/features", on_left, 10)

            def converged() -> bool:
                return held_within(worst, node.sim_time, window=1.0, limit=1.0, not_before=2.0)

            try:
                wait_sim_time(node, duration, timeout=20 * duration, until=converged)
            except TimeoutError as exc:
                print(f"demo: {exc}", file=sys.stderr)
        if launcher.failed:
            print(launcher.log_text[-4000:], file=sys.stderr)
            return 1
        page, rows = report.stereo_ibvs_report(bag, output / f"stereo_ibvs_report_{feature}")
        results.append((feature, dict(rows), page))
    keys = ("time to 1 px", "end-effector path off the straight line", "smallest joint-limit margin")
    print("\n| features | " + " | ".join(keys) + " |\n| --- |" + " --- |" * len(keys))
    for feature, rows, _ in results:
        print(f"| {feature} | " + " | ".join(rows[k] for k in keys) + " |")
    print("\nreports:\n" + "\n".join(f"  {page}" for _, _, page in results))
    return 0


def demo_icaro(output: Path, duration: float) -> int:
    """I.Ca.Ro. pick and place with PBVS, then IBVS: each until the task ends (at most ``duration`` s of
    simulated time), recorded, reported, and judged on the simulator's truth of where the part ended."""
    from vs_tools.report_icaro import TOPICS, icaro_report
    from vs_runtime.interfaces import String
    from vs_runtime.ros import qos_profile_latched

    results = []
    for law in ("pbvs", "ibvs"):
        bag = output / f"icaro_{law}_{time.strftime('%Y%m%d_%H%M%S')}"
        print(f"I.Ca.Ro. pick and place with {law.upper()}: until the task is done or failed (at most "
              f"{duration:.0f} s of simulated time) ...", flush=True)
        with graph_run("icaro_sim", bag, output / f"icaro_{law}.log",
                       {"controller": law, "task": "true", "real_time_factor": "0.0"}, topics=TOPICS) as (launcher, node):
            phase = [""]
            node.create_subscription(String, "/icaro/task/phase", lambda m: phase.__setitem__(0, m.data),
                                     qos_profile_latched)
            try:
                wait_sim_time(node, duration, timeout=20 * duration,
                              until=lambda: phase[0] == "done" or phase[0].startswith("failed"))
                wait_sim_time(node, node.sim_time + 0.5, timeout=60)  # the part's truth after the set-down
            except TimeoutError as exc:
                print(f"demo: {exc}", file=sys.stderr)
        if launcher.failed:
            print(launcher.log_text[-4000:], file=sys.stderr)
            return 1
        page, rows, ok = icaro_report(bag, output / f"icaro_report_{law}")
        results.append((law, dict(rows), page, ok))
    keys = ("last phase", "platform off the true grasp when the gripper closed",
            "part off the place spot, norm (tolerance)", "real-time factor of the run", "result")
    print("\n| law | " + " | ".join(keys) + " |\n| --- |" + " --- |" * len(keys))
    for law, rows, _, _ in results:
        print(f"| {law} | " + " | ".join(rows[k] for k in keys) + " |")
    print("\nreports:\n" + "\n".join(f"  {page}" for _, _, page, _ in results))
    ok = all(r[3] for r in results)
    print("PASS: both laws placed the part within tolerance" if ok else "FAIL")
    return 0 if ok else 1


DEMOS = {"marco": (demo_marco, 40.0), "blobs": (demo_blobs, 8.0), "nxc100": (demo_nxc100, 60.0),
         "stereo_ibvs": (demo_stereo_ibvs, 25.0), "icaro": (demo_icaro, 30.0)}


def run(name: str, output: str, duration: float | None) -> int:
    """Run demo ``name`` (``marco`` by default), writing recordings and reports under ``output``."""
    if name not in DEMOS:
        print(f"vs demo: unknown demo {name!r}; available: {', '.join(DEMOS)}", file=sys.stderr)
        return 2
    func, default_duration = DEMOS[name]
    out = Path(output)
    out.mkdir(parents=True, exist_ok=True)
    return func(out, duration or default_duration)
