"""``vs``: the ros2 command line where it can be mirrored, plus the project's own verbs.

    vs run PKG EXE [--ros-args ...]          vs launch [PKG] FILE.launch.yaml [name:=value ...] [--duration S]
    vs topic list [-t] | echo T [--once] [-n N] | hz T [--duration S]
    vs node list                             vs record -o DIR (-a | TOPIC ...) [--duration S]
    vs bag info DIR | play DIR [--rate R] | reindex DIR
    vs demo [NAME]   vs report BAG -o DIR   vs bench
    vs param list [NODE] | get NODE NAME | set NODE NAME VALUE | dump NODE   (rclpy nodes)
    vs calibrate stereo|camera-to-base|icaro [...]
    vs view [-n NS] [--port P] [--host H] [TOPIC_REGEX ...]   (live view in Foxglove)
    vs top [--once] [--every S] [--bag DIR]                    (what each node costs)
"""
from __future__ import annotations

import argparse
import dataclasses
import importlib
import os
import sys
import time

from vs_common.entry_points import node_module


def _node(name: str):
    from vs_runtime.ros import Node, init

    init(args=[])
    return Node(name, enable_rosout=False) if _embedded() else Node(name)


def _embedded() -> bool:
    from vs_runtime.backend import use_rclpy

    return not use_rclpy()


def cmd_run(ns) -> int:
    module = node_module(ns.package, ns.executable)
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError:
        print(f"vs run: package {ns.package!r} has no executable {ns.executable!r}", file=sys.stderr)
        return 2
    return int(mod.main([ns.executable, *ns.args]) or 0)


def cmd_launch(ns) -> int:
    from vs_tools.launch_file import LaunchFileError, find_launch_file, load_launch_file, parse_launch_arguments
    from vs_tools.launcher import Launcher

    try:
        # `vs launch PKG FILE` as `ros2 launch PKG FILE`: a second word that is no name:=value names the file
        if ns.arguments and ":=" not in ns.arguments[0]:
            path, rest = find_launch_file(ns.file, ns.arguments[0]), ns.arguments[1:]
        else:
            path, rest = ns.file, ns.arguments
        specs = load_launch_file(path, parse_launch_arguments(rest))
    except LaunchFileError as exc:
        print(f"vs launch: {exc}", file=sys.stderr)
        return 2
    import signal

    def _stop(signum, frame):
        raise KeyboardInterrupt

    # a launcher that is terminated (by a process manager, `timeout`, a closed terminal) stops its graph
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, _stop)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    return Launcher(specs).run(ns.duration)


def _discover(node, topic: str | None, wait: float) -> list[tuple[str, list[str]]]:
    end = time.monotonic() + wait
    while True:
        found = node.get_topic_names_and_types()
        if topic is not None:
            found = [t for t in found if t[0] == topic]
            if found or time.monotonic() >= end:
                return found
        elif time.monotonic() >= end:
            return found
        time.sleep(0.05)


def cmd_topic(ns) -> int:
    from vs_runtime.interfaces import get_message
    from vs_runtime.ros import QoSProfile, ReliabilityPolicy, try_shutdown

    node = _node("vs_topic")
    try:
        if ns.verb == "list":
            for name, types in _discover(node, None, ns.spin_time):
                print(f"{name} [{', '.join(types)}]" if ns.show_types else name)
            return 0
        found = _discover(node, ns.topic, ns.spin_time)
        if not found:
            print(f"vs topic {ns.verb}: topic {ns.topic} is not published or subscribed (yet)", file=sys.stderr)
            return 1
        msg_type = get_message(found[0][1][0])
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
        got: list = []
        if ns.verb == "echo":
            limit_length = None if ns.full_length else ns.truncate_length

            def on_msg(msg):
                got.append(1)
                print(_to_yaml(message_to_dict(msg, limit_length), ns.flow_style), end="---\n", flush=True)
            node.create_subscription(msg_type, ns.topic, on_msg, qos)
            limit = 1 if ns.once else ns.count
            end = None if ns.duration is None else time.monotonic() + ns.duration
            from vs_runtime.ros import spin_once
            while (limit is None or len(got) < limit) and (end is None or time.monotonic() < end):
                spin_once(node, timeout_sec=0.05)
            return 0
        stamps: list[float] = []
        node.create_subscription(msg_type, ns.topic, lambda m: stamps.append(time.monotonic()), qos)
        start = time.monotonic()
        next_report = start + 1.0
        from vs_runtime.ros import spin_once
        while ns.duration is None or time.monotonic() - start < ns.duration:
            spin_once(node, timeout_sec=0.05)
            if time.monotonic() >= next_report:
                next_report += 1.0
                print(_rate_report(stamps[-ns.window:]), flush=True)
        return 0 if len(stamps) > 1 else 1
    except KeyboardInterrupt:
        return 0
    finally:
        node.destroy_node()
        try_shutdown()


def _rate_report(stamps: list[float]) -> str:
    import numpy as np

    if len(stamps) < 2:
        return "no new messages"
    dt = np.diff(stamps)
    return (f"average rate: {1.0 / dt.mean():.3f}\n\tmin: {dt.min():.3f}s max: {dt.max():.3f}s "
            f"std dev: {dt.std():.5f}s window: {len(stamps)}")


def message_to_dict(msg, truncate_length: int | None = 128) -> dict:
    """A message as ``ros2 topic echo`` shows it (rosidl_runtime_py's message_to_ordereddict): its fields in
    order; strings and sequences longer than ``truncate_length`` are cut there and end in '...'."""
    if dataclasses.is_dataclass(msg):
        # the embedded runtime holds uint8[] as bytes: shown as rclpy's array('B') is, a sequence of numbers
        return {f.name: _echo_value(list(v) if isinstance(v := getattr(msg, f.name), bytes) else v, truncate_length)
                for f in dataclasses.fields(msg)}
    return {name: _echo_value(getattr(msg, name), truncate_length) for name in msg.get_fields_and_field_types()}


def _echo_value(value, limit: int | None):
    import array

    import numpy as np

    if isinstance(value, bytes):  # rclpy's ``byte``: its characters, as ros2 prints it
        cut = limit is not None and len(value) > limit
        return "".join(map(chr, value[:limit] if cut else value)) + ("..." if cut else "")
    if isinstance(value, str):
        return value[:limit] + "..." if limit is not None and len(value) > limit else value
    if isinstance(value, (list, tuple, array.array, np.ndarray)):
        cut = limit is not None and len(value) > limit
        return [_echo_value(v, limit) for v in (value[:limit] if cut else value)] + (["..."] if cut else [])
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (bool, int, float)):
        return value
    return message_to_dict(value, limit)


def _to_yaml(data, flow_style: bool = False) -> str:
    import yaml

    # as ros2 topic echo dumps: block style unless asked, never wrapped
    return yaml.safe_dump(data, sort_keys=False, allow_unicode=True, width=sys.maxsize, default_flow_style=flow_style)


def cmd_node(ns) -> int:
    from vs_runtime.ros import try_shutdown

    node = _node("vs_node")
    try:
        names = _node_names(node, ns.spin_time, ns.settle)
        for n in names:
            print(n)
        return 0
    finally:
        node.destroy_node()
        try_shutdown()


def _node_names(node, wait: float, settle: float) -> list[str]:
    """Every node the graph announces (rmw's ros_discovery_info), ROS 2's own included, but ours.

    Peers are heard at their own pace: a Fast DDS participant that missed our first announcements is
    heard at its next periodic one, up to 3 s later. So the graph is read until no new node has come
    for ``settle`` s (ours counts: it marks our own discovery running), ``wait`` s at most.
    """
    start = last_new = time.monotonic()
    seen: set[str] = set()
    while True:
        names = {(ns.rstrip("/") + "/" + name) for name, ns in node.get_node_names_and_namespaces()}
        now = time.monotonic()
        if not names <= seen:
            seen |= names
            last_new = now
        if now - last_new >= settle or now - start >= wait:
            return sorted(names - {node.get_fully_qualified_name()})
        time.sleep(0.05)  # discovery runs in the middleware's threads: nothing to spin for


def cmd_param(ns) -> int:
    from vs_runtime.transport import apply_profiles

    # the transport profile of the project's other rclpy processes, set before rclpy starts as vs_runtime.ros does
    apply_profiles()
    try:
        from vs_tools import param
    except ImportError as exc:
        # parameter services are rclpy's: the embedded runtime has none to offer this tool
        print(f"vs param: needs rclpy (ROS 2 Jazzy), which does not import here ({exc})", file=sys.stderr)
        return 2
    import rclpy

    rclpy.init(args=[])
    # hidden (leading _) and unique, as ros2cli's own nodes: two of us at once must not clash
    node = rclpy.create_node(f"_vs_param_{os.getpid()}", start_parameter_services=False)
    try:
        if ns.verb == "list" and ns.node_name is None:
            return _param_list_all(param, node, ns)
        return PARAM_VERBS[ns.verb](param, node, param.absolute_node_name(ns.node_name), ns)
    except param.ParamError as exc:
        print(f"vs param {ns.verb}: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def _deadline(seconds: float):
    """Time left of one budget shared by a verb's waits, so ``--timeout`` bounds the whole command."""
    end = time.monotonic() + seconds
    return lambda: max(0.1, end - time.monotonic())


def _parameter_lines(param, node, name: str, ns, left) -> list[str]:
    names = param.list_parameters(node, name, ns.param_prefixes, left())
    if not ns.param_type:
        return [f"  {n}" for n in names]
    types = param.parameter_types(node, name, names, left())
    return [f"  {n} (type: {types.get(n, 'unknown')})" for n in names]


def _param_list(param, node, name: str, ns) -> int:
    left = _deadline(ns.timeout)
    param.wait_for_node(node, name, left())
    for line in _parameter_lines(param, node, name, ns, left):
        print(line)
    return 0


def _param_list_all(param, node, ns) -> int:
    time.sleep(min(ns.spin_time, ns.timeout))  # discovery: nodes and services announce themselves meanwhile
    for name in param.node_names(node):
        # as ros2: only the nodes whose service is seen now are asked, so a graph of embedded-runtime
        # nodes costs no wait each; those are named on stderr with the reason
        if not node.count_services(f"{name}/list_parameters"):
            print(f"vs param list: {param.no_parameter_services_reason(node, name)}", file=sys.stderr)
            continue
        try:
            lines = _parameter_lines(param, node, name, ns, _deadline(ns.timeout))
        except param.ParamError as exc:
            print(f"vs param list: {exc}", file=sys.stderr)
            continue
        print("\n".join([f"{name}:", *lines]))
    return 0


def _param_get(param, node, name: str, ns) -> int:
    left = _deadline(ns.timeout)
    param.wait_for_node(node, name, left())
    values = param.get_parameters(node, name, [ns.parameter_name], left())
    if not values:
        print("Parameter not set", file=sys.stderr)
        return 1
    print(param.value_line(values[0], ns.hide_type))
    return 0


def _param_set(param, node, name: str, ns) -> int:
    left = _deadline(ns.timeout)
    param.wait_for_node(node, name, left())
    result = param.set_parameter(node, name, ns.parameter_name, ns.value, left())
    print(param.set_result_line(result), file=sys.stdout if result.successful else sys.stderr)
    return 0 if result.successful else 1


def _param_dump(param, node, name: str, ns) -> int:
    left = _deadline(ns.timeout)
    param.wait_for_node(node, name, left())
    print(param.dump_parameters(node, name, left()))
    return 0


PARAM_VERBS = {"list": _param_list, "get": _param_get, "set": _param_set, "dump": _param_dump}


def cmd_record(ns) -> int:
    from vs_tools import recorder_node

    args = ["recorder", "--ros-args", "-p", f"output:={ns.output}", "-p", f"all:={'true' if ns.all else 'false'}"]
    if ns.topics:
        args += ["-p", f"topics:=[{', '.join(ns.topics)}]"]
    if ns.use_sim_time:
        args += ["-p", "use_sim_time:=true"]
    args += ["-p", f"storage_preset_profile:={ns.storage_preset_profile}"]
    if ns.duration is not None:
        import signal
        import threading

        threading.Timer(ns.duration, lambda: signal.raise_signal(signal.SIGINT)).start()
    return recorder_node.main(args)


def cmd_top(ns) -> int:
    from vs_tools import top

    return top.main(ns.argv)


def cmd_view(ns) -> int:
    from vs_tools import foxglove_view_node

    args = ["foxglove_view", "--ros-args", "-p", f"host:={ns.host}", "-p", f"port:={ns.port}"]
    if ns.topics:
        quoted = ("'" + t.replace("'", "''") + "'" for t in ns.topics)  # YAML: a regex's backslashes kept
        args += ["-p", f"topics:=[{', '.join(quoted)}]"]
    if ns.namespace:
        args += ["-r", f"__ns:={ns.namespace}"]
    if ns.use_sim_time:
        args += ["-p", "use_sim_time:=true"]
    return foxglove_view_node.main(args)

def _bag_refused(verb: str, exc: Exception) -> int:
    print(f"vs bag {verb}: {(str(exc).splitlines() or [type(exc).__name__])[0]}", file=sys.stderr)
    return 1


def cmd_bag(ns) -> int:
    from rosbags.rosbag2 import ReaderError

    from vs_tools.bag import bag_summary, play

    # a bag that is not there, not closed (no metadata.yaml), unreadable metadata, not MCAP, damaged, still
    # open, or a bad option: one line naming the problem, not a traceback
    bad_bag = (OSError, ValueError, ReaderError)
    if ns.verb == "info":
        try:
            print(bag_summary(ns.bag))
        except bad_bag as exc:
            return _bag_refused("info", exc)
        return 0
    if ns.verb == "reindex":
        from vs_tools.mcap_recovery import reindex

        try:
            print(reindex(ns.bag))
        except bad_bag as exc:
            return _bag_refused("reindex", exc)
        return 0
    from vs_runtime.ros import try_shutdown

    node = _node("vs_bag_player")
    try:
        sent = play(node, ns.bag, rate=ns.rate, topics=ns.topics or None,
                    wait_for_subscribers=ns.wait_for_subscribers)
        print(f"played {sent} messages from {ns.bag}")
        return 0
    except bad_bag as exc:
        return _bag_refused("play", exc)
    except KeyboardInterrupt:
        return 0
    finally:
        node.destroy_node()
        try_shutdown()


def cmd_demo(ns) -> int:
    from vs_tools import demo

    return demo.run(ns.name, ns.output, ns.duration)


def cmd_report(ns) -> int:
    from vs_tools import report

    return report.main(ns.bag, ns.output)


CALIBRATIONS = {"stereo": "vs_perception.calibrate_stereo", "camera-to-base": "vs_control.calibrate_camera_to_base",
                "icaro": "vs_tools.calibrate_icaro"}


def cmd_calibrate(ns) -> int:
    return int(importlib.import_module(CALIBRATIONS[ns.what]).main(ns.args) or 0)


def cmd_bench(ns) -> int:
    import subprocess
    from pathlib import Path

    bench_dir = Path(__file__).resolve().parents[3] / "bench"
    scripts = sorted(bench_dir.glob("bench_*.py"))
    if ns.names:
        scripts = [s for s in scripts if any(n in s.stem for n in ns.names)]
    if not scripts:
        print(f"vs bench: no benchmark scripts found in {bench_dir}", file=sys.stderr)
        return 2
    failed = []
    for script in scripts:
        print(f"== {script.stem}", flush=True)
        # a process each: a script's sys.exit, imports or sys.path must not end or bend the ones after it
        if subprocess.run([sys.executable, str(script)]).returncode != 0:
            failed.append(script.stem)
    if failed:
        print(f"vs bench: failed: {' '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vs", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="run one node (like ros2 run)")
    r.add_argument("package")
    r.add_argument("executable")
    r.add_argument("args", nargs=argparse.REMAINDER)
    r.set_defaults(func=cmd_run)

    la = sub.add_parser("launch", help="run a ROS 2 YAML launch file's nodes as processes (like ros2 launch)")
    la.add_argument("file", help="a .launch.yaml file, or a package whose share holds the next word's file")
    la.add_argument("arguments", nargs="*", help="launch arguments name:=value")
    la.add_argument("--duration", type=float, default=None, help="stop the graph cleanly after this many seconds")
    la.set_defaults(func=cmd_launch)

    t = sub.add_parser("topic", help="list, echo or measure topics")
    tsub = t.add_subparsers(dest="verb", required=True)
    tl = tsub.add_parser("list")
    tl.add_argument("-t", "--show-types", action="store_true")
    for q in (tl,):
        q.add_argument("--spin-time", type=float, default=1.5)
    te = tsub.add_parser("echo")
    te.add_argument("topic")
    te.add_argument("--once", action="store_true")
    te.add_argument("-n", "--count", type=int, default=None)
    te.add_argument("-f", "--full-length", "--full", action="store_true",
                    help="print strings and sequences in full, not cut after --truncate-length")
    te.add_argument("-l", "--truncate-length", type=int, default=128,
                    help="cut strings and sequences longer than this, ending them with '...' (ros2's default: 128)")
    te.add_argument("--flow-style", action="store_true", help="each message on one line (YAML flow style)")
    th = tsub.add_parser("hz")
    th.add_argument("topic")
    th.add_argument("--window", type=int, default=1000)
    for q in (te, th):
        q.add_argument("--spin-time", type=float, default=5.0, help="how long to wait for the topic to appear")
        q.add_argument("--duration", type=float, default=None)
    t.set_defaults(func=cmd_topic)

    n = sub.add_parser("node", help="list nodes")
    nsub = n.add_subparsers(dest="verb", required=True)
    nl = nsub.add_parser("list")
    nl.add_argument("--spin-time", type=float, default=10.0,
                    help="the longest to wait for the graph to settle, s")
    nl.add_argument("--settle", type=float, default=3.0, metavar="S",
                    help="the list is taken when no new node has come for S s (Fast DDS announces every 3 s)")
    n.set_defaults(func=cmd_node)

    pa = sub.add_parser("param", help="list, get, set or dump the parameters of rclpy nodes (like ros2 param)")
    psub = pa.add_subparsers(dest="verb", required=True)
    pl = psub.add_parser("list")
    pl.add_argument("node_name", nargs="?", help="a node; all nodes when not given")
    pl.add_argument("--param-prefixes", nargs="+", default=[], help="only parameters with these prefixes")
    pl.add_argument("--param-type", action="store_true", help="print each parameter's type")
    pl.add_argument("--spin-time", type=float, default=1.5, help="how long to discover nodes when none is given")
    pg = psub.add_parser("get")
    pg.add_argument("node_name")
    pg.add_argument("parameter_name")
    pg.add_argument("--hide-type", action="store_true", help="print the value only")
    ps = psub.add_parser("set")
    ps.add_argument("node_name")
    ps.add_argument("parameter_name")
    ps.add_argument("value", help="read as YAML: true, 3, 0.5, [1, 2], text")
    pd = psub.add_parser("dump")
    pd.add_argument("node_name")
    for q in (pl, pg, ps, pd):
        q.add_argument("--timeout", type=float, default=5.0,
                       help="seconds to wait for the node, its parameter services and their answers")
    pa.set_defaults(func=cmd_param)

    rec = sub.add_parser("record", help="record topics to a rosbag2 directory (MCAP)")
    rec.add_argument("-o", "--output", required=True)
    rec.add_argument("-a", "--all", action="store_true")
    rec.add_argument("topics", nargs="*")
    rec.add_argument("--use-sim-time", action="store_true")
    rec.add_argument("--duration", type=float, default=None)
    rec.add_argument("--storage-preset-profile", choices=["none", "zstd_fast"], default="none",
                     help="zstd_fast: zstd-compressed MCAP chunks (as ros2 bag record's preset; about 3x smaller "
                          "with camera images, for some recorder CPU)")
    rec.set_defaults(func=cmd_record)

    b = sub.add_parser("bag", help="inspect or play a rosbag2 directory")
    bsub = b.add_subparsers(dest="verb", required=True)
    bi = bsub.add_parser("info")
    bi.add_argument("bag")
    bp = bsub.add_parser("play")
    bp.add_argument("bag")
    bp.add_argument("-r", "--rate", type=float, default=1.0)
    bp.add_argument("--topics", nargs="*")
    bp.add_argument("--wait-for-subscribers", type=float, default=2.0, metavar="S",
                    help="wait up to S s for every topic to have a subscriber before the first message")
    br = bsub.add_parser("reindex", help="rebuild metadata.yaml from the MCAP files, repairing those of a "
                                          "recording that was killed (as ros2 bag reindex)")
    br.add_argument("bag")
    b.set_defaults(func=cmd_bag)

    d = sub.add_parser("demo", help="run a simulated servoing demo, record it and print the result")
    d.add_argument("name", nargs="?", default="marco", help="marco (default), blobs, nxc100, stereo_ibvs or icaro")
    d.add_argument("-o", "--output", default="out")
    d.add_argument("--duration", type=float, default=None)
    d.set_defaults(func=cmd_demo)

    rp = sub.add_parser("report", help="plots and an HTML page from a recording")
    rp.add_argument("bag")
    rp.add_argument("-o", "--output", required=True)
    rp.set_defaults(func=cmd_report)

    ca = sub.add_parser("calibrate", help="stereo cameras, or camera-to-base (NXC-100), or icaro (R_e^c and gravity load); --help after the kind")
    ca.add_argument("what", choices=sorted(CALIBRATIONS))
    ca.add_argument("args", nargs=argparse.REMAINDER)
    ca.set_defaults(func=cmd_calibrate)

    v = sub.add_parser("view", help="serve the running graph to Foxglove (WebSocket, as foxglove_bridge): "
                                    "camera, features drawn over it, error plots, /tf, robot_description")
    v.add_argument("topics", nargs="*", help="regular expressions of the topics to serve (whole names; default all)")
    v.add_argument("-n", "--namespace", default="",
                   help="the robot's namespace (/marco): where features, desired_features are read")
    v.add_argument("--host", default="127.0.0.1", help="address to listen on (0.0.0.0: every interface)")
    v.add_argument("--port", type=int, default=8765, help="TCP port (Foxglove's default 8765; 0: a free one)")
    v.add_argument("--use-sim-time", action="store_true")
    v.set_defaults(func=cmd_view)

    # its options are vs_tools.top's own: the rest of the line goes to it (main's passes_through)
    tp = sub.add_parser("top", help="what each node costs: CPU, costliest callback, drops (live, or --bag DIR)",
                        add_help=False)
    tp.set_defaults(func=cmd_top, passes_through=True)

    be = sub.add_parser("bench", help="run the benchmarks of bench/")
    be.add_argument("names", nargs="*")
    be.set_defaults(func=cmd_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    ns, rest = parser.parse_known_args(sys.argv[1:] if argv is None else argv)
    if rest and not getattr(ns, "passes_through", False):
        parser.error(f"unrecognized arguments: {' '.join(rest)}")
    ns.argv = rest
    return ns.func(ns)


if __name__ == "__main__":
    raise SystemExit(main())
