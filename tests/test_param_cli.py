"""`vs param list|get|set|dump` against a real blob_detector: ros2 param's output, and plain errors where
the node has no parameter services (the embedded runtime), is missing, or rclpy is."""
from __future__ import annotations

import subprocess
import sys
import time

import pytest
import yaml

from graph_helpers import OutputWatcher, vs_command

pytest.importorskip("rclpy")

NODE = "/marco/blob_detector"
EMBEDDED = "has no parameter services: it runs on the embedded runtime (VS_RUNTIME=dds)"


def _env(start_node, runtime: str | None = None) -> dict[str, str]:
    # the test's private domain; the runtime chosen here, never one inherited from the shell
    env = dict(start_node.env)
    env.pop("VS_RUNTIME", None)
    if runtime is not None:
        env["VS_RUNTIME"] = runtime
    return env


def start_detector(start_node, *params: str, runtime: str | None = None) -> OutputWatcher:
    """blob_detector in /marco, killed by the fixture at the end. It prints nothing once up, so
    start_node's ready line cannot be used: the caller waits for it in the graph instead."""
    args = ["run", "vs_perception", "blob_detector", "--ros-args", "-r", "__ns:=/marco"]
    for p in params:
        args += ["-p", p]
    proc = subprocess.Popen(vs_command(*args), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            env=_env(start_node, runtime))
    start_node.procs.append(proc)
    return OutputWatcher(proc)


def vs_param(start_node, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(vs_command("param", *args), env=_env(start_node), capture_output=True, text=True,
                          timeout=60)


def vs_command_output(start_node, *args: str) -> str:
    return subprocess.run(vs_command(*args), env=_env(start_node), capture_output=True, text=True,
                          timeout=60).stdout


def start_rclpy_detector(start_node, *params: str) -> list[str]:
    """Start it and wait (bounded) until `vs param list` answers; returns that listing."""
    node = start_detector(start_node, *params)
    listing = vs_param(start_node, "list", NODE, "--timeout", "30")
    assert listing.returncode == 0, f"{listing.stderr}\nnode output:\n{node.text()}"
    return listing.stdout.splitlines()


def get(start_node, name: str, *options: str) -> str:
    result = vs_param(start_node, "get", NODE, name, *options)
    assert result.returncode == 0, result.stderr
    return result.stdout.strip()


def test_list_and_get_print_what_ros2_param_prints(start_node):
    lines = start_rclpy_detector(start_node, "expected_blobs:=5", "max_jump:=42.5", "anchor:=largest")
    assert "  use_sim_time" in lines and "  expected_blobs" in lines and "  blobs.threshold" in lines, lines
    assert lines == sorted(lines) and all(line.startswith("  ") for line in lines), lines

    typed = vs_param(start_node, "list", NODE, "--param-type", "--param-prefixes", "blobs")
    assert "  blobs.threshold (type: integer)" in typed.stdout.splitlines(), typed.stdout
    assert all(line.startswith("  blobs.") for line in typed.stdout.splitlines()), typed.stdout

    assert get(start_node, "expected_blobs") == "Integer value is: 5"
    assert get(start_node, "max_jump") == "Double value is: 42.5"
    assert get(start_node, "anchor") == "String value is: largest"
    assert get(start_node, "use_sim_time") == "Boolean value is: False"
    assert get(start_node, "expected_blobs", "--hide-type") == "5"

    undeclared = vs_param(start_node, "get", NODE, "no_such_parameter")
    assert undeclared.returncode == 1 and undeclared.stderr.strip() == "Parameter not set", undeclared


def test_set_changes_the_value_and_a_wrong_type_is_refused_with_the_reason(start_node):
    start_rclpy_detector(start_node)
    done = vs_param(start_node, "set", NODE, "expected_blobs", "6")
    assert (done.returncode, done.stdout.strip()) == (0, "Set parameter successful"), done
    assert get(start_node, "expected_blobs") == "Integer value is: 6"

    flag = vs_param(start_node, "set", NODE, "blobs.reject_border", "false")  # YAML: a bool, not a string
    assert flag.returncode == 0, flag
    assert get(start_node, "blobs.reject_border") == "Boolean value is: False"

    refused = vs_param(start_node, "set", NODE, "expected_blobs", "0.5")
    assert refused.returncode == 1, refused
    assert refused.stderr.strip().startswith("Setting parameter failed: Wrong parameter type"), refused.stderr
    assert get(start_node, "expected_blobs") == "Integer value is: 6"


def test_dump_is_parameter_yaml_that_reads_back_to_the_values(start_node):
    lines = start_rclpy_detector(start_node, "expected_blobs:=5", "anchor:=largest", "blobs.min_area:=12.5")
    dump = vs_param(start_node, "dump", NODE)
    assert dump.returncode == 0, dump.stderr
    loaded = yaml.safe_load(dump.stdout)
    assert list(loaded) == [NODE] and list(loaded[NODE]) == ["ros__parameters"], loaded
    params = loaded[NODE]["ros__parameters"]

    def flat(tree: dict, prefix: str = "") -> dict:
        out = {}
        for key, value in tree.items():
            out.update(flat(value, f"{prefix}{key}.") if isinstance(value, dict) else {f"{prefix}{key}": value})
        return out

    assert sorted(flat(params)) == [line.strip() for line in lines]
    assert params["expected_blobs"] == 5 and params["anchor"] == "largest" and params["use_sim_time"] is False
    assert params["blobs"]["min_area"] == 12.5 and params["blobs"]["threshold"] == 100
    assert params["blobs"]["reject_border"] is True and params["max_jump"] == 60.0


def test_a_node_of_the_embedded_runtime_is_named_so_within_the_timeout(start_node):
    node = start_detector(start_node, runtime="dds")
    end = time.monotonic() + 30
    while NODE not in vs_command_output(start_node, "node", "list"):
        assert time.monotonic() < end, f"the embedded-runtime blob_detector never appeared:\n{node.text()}"

    for verb in (["list", NODE], ["get", NODE, "expected_blobs"], ["set", NODE, "expected_blobs", "3"]):
        start = time.monotonic()
        # 4 s: discovery alone takes up to ~3 s here (Fast DDS), and a node not yet seen is "not found"
        result = vs_param(start_node, *verb, "--timeout", "4")
        took = time.monotonic() - start
        assert result.returncode != 0 and result.stdout == "", result
        assert len(result.stderr.strip().splitlines()) == 1 and EMBEDDED in result.stderr, result.stderr
        assert f"{NODE} {EMBEDDED}" in result.stderr and "--params-file" in result.stderr
        assert took < 4 + 8, f"{verb} took {took:.1f} s with --timeout 4"  # 8 s: interpreter and rclpy start

    everything = vs_param(start_node, "list", "--spin-time", "4", "--timeout", "4")
    assert everything.returncode == 0 and EMBEDDED in everything.stderr, everything


def test_a_missing_node_is_a_one_line_error_after_the_timeout(start_node):
    start = time.monotonic()
    result = vs_param(start_node, "get", "/nowhere/nobody", "x", "--timeout", "1")
    assert time.monotonic() - start < 1 + 8
    assert result.returncode == 1 and result.stdout == "", result
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Node not found: /nowhere/nobody" in lines[0], result.stderr


def test_without_rclpy_it_says_so_in_one_line_and_exits_2():
    # rclpy blocked in the interpreter: what a machine without ROS 2 Jazzy sees
    code = "import sys; sys.modules['rclpy'] = None; from vs_tools.cli import main; sys.exit(main(['param', 'list']))"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result
    assert len(result.stderr.strip().splitlines()) == 1 and "needs rclpy" in result.stderr, result.stderr
