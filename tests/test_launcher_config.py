"""Launch files (ROS 2's YAML format): what load_launch_file starts, and refusals that name the file and the
problem."""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from vs_common.config_files import package_share
from vs_tools.launch_file import LaunchFileError, load_launch_file, parse_launch_arguments
from vs_tools.launcher import NodeSpec, write_inline_params
from vs_runtime.rosargs import load_params_file, node_param_overrides, parse_ros_args

ROOT = Path(__file__).resolve().parent.parent
LAUNCH_FILES = ROOT / "config" / "launch"


def graph(tmp_path: Path, text: str, name: str = "test.launch.yaml") -> Path:
    path = tmp_path / "launch" / name
    path.parent.mkdir(exist_ok=True)
    path.write_text(textwrap.dedent(text))
    return path


def refused(path: Path, arguments=None) -> str:
    with pytest.raises(LaunchFileError) as info:
        load_launch_file(path, arguments)
    text = str(info.value)
    assert str(path) in text, f"the error does not name the file: {text}"
    return text.replace(str(path), "<file>")  # what is left is the problem


@pytest.fixture
def params(tmp_path):
    (tmp_path / "common.yaml").write_text("/**: {ros__parameters: {seed: 1}}\n")
    (tmp_path / "sim.yaml").write_text("/**/sim: {ros__parameters: {time_step: 0.01}}\n")
    return tmp_path


# -- the real file ----------------------------------------------------------------------------------

def test_the_blobs_sim_launch_file_loads():
    specs = load_launch_file(LAUNCH_FILES / "blobs_sim.launch.yaml")
    assert [(s.package, s.executable, s.name, s.namespace) for s in specs] == [
        ("vs_sim", "sim", "sim", "/marco"), ("vs_perception", "blob_detector", "blob_detector", "/marco")]
    for spec in specs:
        assert spec.required
        assert all(Path(f).is_absolute() and Path(f).is_file() for f in spec.param_files)
        # every node gets parameters of its own from the shared file
        for f in spec.param_files:
            assert load_params_file(f, f"{spec.namespace}/{spec.name}")
    sim, det = (set(load_params_file(specs[0].param_files[0], f"/marco/{n}")) for n in ("sim", "blob_detector"))
    assert sim != det


# -- a good file ------------------------------------------------------------------------------------

GOOD = """\
launch:
  - arg: {name: driver, default: sim, choice: [{value: sim}, {value: hardware}]}
  - arg: {name: rate, default: "30", description: camera rate}
  - let: {name: cam, value: camera/$(var driver)}
  - group:
      children:
        - push-ros-namespace: {namespace: robot}
        - set_parameters_from_file: {filename: $(dirname)/../common.yaml}
        - node:
            pkg: vs_sim
            exec: sim
            name: sim
            if: $(equals $(var driver) sim)
            on_exit: shutdown
            output: screen
            param:
              - {from: $(dirname)/../sim.yaml}
              - {name: camera.rate, value: $(var rate)}
              - {name: lockstep.topic, value: features}
              - {name: label, value: "true"}
              - {name: robot, param: [{name: x, value: 0.5}, {name: pose, value: [1.0, 2.0]}]}
            remap: [{from: image, to: $(var cam)/image}]
            env: [{name: VS_RUNTIME, value: dds}]
        - node: {pkg: vs_perception, exec: blob_detector, name: det, namespace: /$(var driver)_ns,
                 ros_args: --log-level $(var driver)}
        - node: {pkg: vs_perception, exec: blob_detector, unless: $(not-equals $(var driver) hardware),
                 on_exit: shutdown}
"""


def test_a_launch_file_gives_its_nodes_with_defaults_substituted(params):
    path = graph(params, GOOD)
    sim, det = load_launch_file(path)
    assert sim == NodeSpec("vs_sim", "sim", "sim", "/robot",
                           [str(params / "common.yaml"), str(params / "sim.yaml")],
                           # a string value is typed by YAML once substituted, as launch_ros does
                           {"camera.rate": 30, "lockstep.topic": "features", "label": True, "robot.x": 0.5,
                            "robot.pose": [1.0, 2.0]},
                           {"image": "camera/sim/image"}, True, [], env={"VS_RUNTIME": "dds"})
    # a node without on_exit: shutdown may end alone, as under ros2 launch; an absolute namespace stays
    assert (det.name, det.namespace, det.required) == ("det", "/sim_ns", False)
    assert det.param_files == [str(params / "common.yaml")]
    assert det.extra_args == ["--log-level", "sim"]


def test_launch_arguments_override_defaults_and_select_nodes_with_if_and_unless(params):
    path = graph(params, GOOD)
    specs = load_launch_file(path, parse_launch_arguments(["driver:=hardware", "rate:=60"]))
    # the sim node is left out; the unnamed detector is named after its executable
    assert [(s.name, s.namespace) for s in specs] == [("det", "/hardware_ns"), ("blob_detector", "/robot")]


def test_the_command_line_of_a_node_is_ros_2s(params):
    path = graph(params, GOOD)
    sim = load_launch_file(path)[0]
    inline = write_inline_params(sim, params)
    parsed = parse_ros_args(["prog", *sim.ros_args(inline)])
    assert parsed.node_name == "sim" and parsed.namespace == "/robot"
    # the inline values come after the files, under the node's own name
    assert parsed.params_files == [str(params / "common.yaml"), str(params / "sim.yaml"), inline]
    assert load_params_file(inline, "/robot/sim") == sim.params and load_params_file(inline, "/other/sim") == {}
    assert [(r.match, r.replacement, r.node) for r in parsed.remaps] == [("image", "camera/sim/image", None)]
    assert parsed.params == []


def test_launch_arguments_need_name_colon_equals_value():
    assert parse_launch_arguments(["a:=1", "b:=x:=y"]) == {"a": "1", "b": "x:=y"}
    with pytest.raises(LaunchFileError, match="'driver=sim'.*name:=value"):
        parse_launch_arguments(["driver=sim"])


def test_substitutions_and_conditions_as_ros_2_launch_reads_them(tmp_path, monkeypatch):
    monkeypatch.setenv("VS_TEST_ROBOT", "r2")
    path = graph(tmp_path, """\
        launch:
          - arg: {name: a, default: "1.0"}
          - let: {name: b, value: "$(eval '$(var a) * 2')"}
          - node: {pkg: vs_sim, exec: sim, namespace: $(env VS_TEST_ROBOT)/$(env VS_TEST_NONE x),
                   if: "$(all $(equals $(var a) 1) $(or false $(equals $(var b) 2.0)) $(not false))",
                   param: [{name: where, value: $(find-pkg-share vs_common)}, {name: b, value: $(var b)}]}
          - node: {pkg: vs_sim, exec: sim, name: never, if: $(and true $(equals $(var a) 2))}
          - group: {scoped: false, children: [{push-ros-namespace: {namespace: /outer}}]}
          - group: {if: "false", children: [{node: {pkg: vs_sim, exec: sim, name: skipped}}]}
          - node: {pkg: vs_sim, exec: sim, name: after, param: [{name: quoted, value: 'x \\$(var a) y'}]}
        """)
    first, after = load_launch_file(path)
    assert first.namespace == "/r2/x" and first.params == {"where": str(package_share("vs_common")), "b": 2.0}
    # an unscoped group's namespace lasts after it; an escaped $ is text
    assert (after.namespace, after.params) == ("/outer", {"quoted": "x $(var a) y"})


def test_an_included_file_gets_its_arguments_and_the_namespace_around_it(tmp_path):
    graph(tmp_path, """\
        launch:
          - arg: {name: who, default: nobody}
          - node: {pkg: vs_sim, exec: sim, name: $(var who)}
        """, "inner.launch.yaml")
    path = graph(tmp_path, """\
        launch:
          - group:
              - push_ros_namespace: {namespace: ns}
              - include: {file: $(dirname)/inner.launch.yaml, arg: [{name: who, value: alice}]}
          - include: {file: $(dirname)/inner.launch.yaml}
        """)
    assert [(s.namespace, s.name) for s in load_launch_file(path)] == [("/ns", "alice"), ("/", "nobody")]


def test_nodes_of_the_same_name_in_different_namespaces_are_fine(tmp_path):
    path = graph(tmp_path, """\
        launch:
          - node: {pkg: vs_sim, exec: sim, namespace: /a}
          - node: {pkg: vs_sim, exec: sim, namespace: /b}
        """)
    assert [s.namespace for s in load_launch_file(path)] == ["/a", "/b"]


def test_nodes_of_the_same_name_in_different_namespaces_get_a_parameter_file_each(tmp_path):
    path = graph(tmp_path, """\
        launch:
          - node: {pkg: vs_sim, exec: sim, namespace: /a, param: [{name: seed, value: 1}]}
          - node: {pkg: vs_sim, exec: sim, namespace: /b, param: [{name: seed, value: 2}]}
        """)
    a, b = (write_inline_params(spec, tmp_path) for spec in load_launch_file(path))
    assert a != b  # one file would be the last node's, read by the first one if it starts late
    assert (load_params_file(a, "/a/sim"), load_params_file(b, "/b/sim")) == ({"seed": 1}, {"seed": 2})


# -- which value a launched node gets ---------------------------------------------------------------

MARCO_ARGS = ["lockstep_timeout:=2.0", "real_time_factor:=0.5"]
MARCO_SIM_EXPECTED = {"lockstep.timeout": 2.0, "real_time_factor": 0.5, "use_sim_time": False, "scene": "marco"}


def _marco_sim_command_line(tmp_path) -> list[str]:
    specs = load_launch_file(LAUNCH_FILES / "marco_sim.launch.yaml", parse_launch_arguments(MARCO_ARGS))
    sim = next(spec for spec in specs if spec.name == "sim")
    return sim.ros_args(write_inline_params(sim, tmp_path))


def test_launch_arguments_reach_the_node_over_its_parameter_files(tmp_path):
    """marco_sim.yaml's lockstep_timeout:=2.0 beats config/marco_sim.yaml's /**/sim lockstep.timeout 5.0, as rcl
    resolves the launcher's command line (the files, then the node's own under its name)."""
    got = node_param_overrides([parse_ros_args(["prog", *_marco_sim_command_line(tmp_path)])], "/marco/sim")
    assert {k: got.get(k) for k in MARCO_SIM_EXPECTED} == MARCO_SIM_EXPECTED


def test_rclpy_reads_the_launchers_command_line_the_same_way(tmp_path):
    pytest.importorskip("rclpy")
    from graph_helpers import private_env
    from test_rosargs import RCLPY_PROBE

    args = _marco_sim_command_line(tmp_path)[1:]  # rclpy's probe adds its own --ros-args
    out = subprocess.run([sys.executable, "-c", RCLPY_PROBE, json.dumps([(args, "/marco/sim")])],
                         capture_output=True, text=True, timeout=120, env=private_env())
    assert out.returncode == 0, out.stderr[-2000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])[0]
    assert {k: got.get(k) for k in MARCO_SIM_EXPECTED} == MARCO_SIM_EXPECTED


# -- refusals ---------------------------------------------------------------------------------------

def test_a_missing_launch_file(tmp_path):
    assert "No such file" in refused(tmp_path / "nope.launch.yaml")


NODE = "launch:\n  - node: {pkg: vs_sim, exec: sim"


@pytest.mark.parametrize("text, problem", [
    ("launch: [\n", "not valid YAML"),
    ("- just\n- a list\n", "a mapping with one key, 'launch'"),
    ("nodes: []\n", "a mapping with one key, 'launch'"),
    ("launch: []\n", "'launch' must be a non-empty list of entities"),
    ("launch: {node: 1}\n", "'launch' must be a non-empty list of entities"),
    ("launch: [sim]\n", "launch[0]: an entity is a mapping with one key"),
    ("launch:\n  - nodes: {pkg: vs_sim, exec: sim}\n", "launch[0]: entity 'nodes' is not one vs launch reads"),
    (NODE + ", remaps: [{from: a, to: b}]}\n", "launch[0] node: unexpected key(s) ['remaps']"),
    (NODE + ", respawn: true}\n", "unexpected key(s) ['respawn']"),
    ("launch:\n  - node: {exec: sim}\n", "launch[0] node: has no 'pkg'"),
    ("launch:\n  - node: {pkg: vs_sim}\n", "launch[0] node: has no 'exec'"),
    ("launch:\n  - node: {pkg: vs_simulator, exec: sim}\n", "unknown package 'vs_simulator'"),
    ("launch:\n  - node: {pkg: vs_sim, exec: blob_detector}\n", "package vs_sim has no executable 'blob_detector'"),
    (NODE + ", remap: [{from: a, to: $(var cam)}]}\n", "uses $(var cam), which no arg or let before it sets"),
    (NODE + ", namespace: /$(arg robot)}\n", "substitution $(arg) is not one vs launch reads"),
    (NODE + ", name: $(var x}\n", "unclosed $(var"),
    (NODE + ", if: $(equals sim)}\n", "$(equals) takes 2 argument(s)"),
    (NODE + ", if: maybe}\n", "its 'if' is 'maybe', not one of true, false, 1, 0"),
    (NODE + ", if: true}\n", "'if' must be str (ros2 launch refuses anything else: quote it), got True"),
    (NODE + ", if: 'true', unless: 'true'}\n", "has both 'if' and 'unless'"),
    (NODE + ", namespace: $(env VS_TEST_UNSET_VARIABLE)}\n", "$(env VS_TEST_UNSET_VARIABLE), which is not set"),
    (NODE + ", name: $(eval 1/0)}\n", "$(eval 1/0): division by zero"),
    (NODE + "}\n  - node: {pkg: vs_sim, exec: sim}\n", "launch[1] node (sim): two nodes named /sim"),
    ("launch:\n  - push-ros-namespace: {namespace: m}\n  - node: {pkg: vs_sim, exec: sim, name: a}\n"
     "  - node: {pkg: vs_perception, exec: blob_detector, name: a}\n", "launch[2] node (a): two nodes named /m/a"),
    (NODE + ", remap: {a: b}}\n", "'remap' must be a list of mappings"),
    (NODE + ", remap: [{from: a}]}\n", "has no 'to'"),
    (NODE + ", param: [3]}\n", "'param' must be a list of mappings"),
    (NODE + ", param: [{name: a}]}\n", "param 'a': give a value or nested params"),
    (NODE + ", param: [{name: a, value: {b: 1}}]}\n", "a value is a scalar or a list"),
    (NODE + ", param: [{name: a, value: 1}, {from: $(dirname)/x.yaml}]}\n", "a parameter file after a parameter value"),
    (NODE + ", on_exit: restart}\n", "ros2 launch knows only 'shutdown'"),
    (NODE + ", output: tty}\n", "output is 'tty'"),
    (NODE + ", name: 7}\n", "'name' must be str"),
    ("launch:\n  - arg: {name: rate, default: 30}\n", "'default' must be str (ros2 launch refuses anything else: "
                                                        "quote it)"),
    ("launch:\n  - arg: {name: rate}\n", "argument 'rate' has no default and was not given"),
    ("launch:\n  - arg: {name: d, default: x, choice: [{value: a}]}\n", "argument 'd' is 'x', not one of ['a']"),
    ("launch:\n  - group: {children: 3}\n", "'children' must be a list of entities"),
    ("launch:\n  - set_parameters_from_file: {filename: $(dirname)/absent.yaml}\n",
     "launch[0] set_parameters_from_file: parameter file"),
    (NODE + ", param: [{from: missing.yaml}]}\n", "launch[0] node (sim): parameter file missing.yaml not found"),
    ("launch:\n  - include: {file: $(dirname)/test.launch.yaml}\n", "includes itself"),
])
def test_bad_launch_files_are_refused_naming_the_file_and_the_problem(tmp_path, text, problem):
    assert problem in refused(graph(tmp_path, text))


def test_an_undeclared_launch_argument_is_refused(tmp_path):
    path = graph(tmp_path, "launch:\n  - arg: {name: driver, default: sim}\n  - node: {pkg: vs_sim, exec: sim}\n")
    assert "no launch argument(s) ['drvier']; this file takes ['driver']" in refused(path, {"drvier": "hw"})


def test_a_node_left_out_by_its_condition_is_not_checked_further(tmp_path):
    path = graph(tmp_path, """\
        launch:
          - arg: {name: driver, default: sim}
          - node: {pkg: vs_sim, exec: sim}
          - node: {pkg: vs_drivers, exec: no_such_driver, if: $(equals $(var driver) hardware)}
        """)
    assert [s.name for s in load_launch_file(path)] == ["sim"]
    assert "no executable 'no_such_driver'" in refused(path, {"driver": "hardware"})


def test_an_error_in_an_included_file_names_that_file(tmp_path):
    inner = graph(tmp_path, "launch:\n  - node: {pkg: vs_sim, exec: nothing}\n", "inner.launch.yaml")
    outer = graph(tmp_path, "launch:\n  - include: {file: $(dirname)/inner.launch.yaml}\n")
    with pytest.raises(LaunchFileError, match=f"{inner}: launch\\[0\\] node: package vs_sim has no executable"):
        load_launch_file(outer)


@pytest.mark.parametrize("text", [
    NODE + ", name: my-sim}\n",
    NODE + ", namespace: /my-robot}\n",
])
def test_an_invalid_node_name_or_namespace_names_the_file(tmp_path, text):
    assert "invalid" in refused(graph(tmp_path, text))


@pytest.mark.graph
def test_a_nodes_own_parameters_in_the_launch_file_win_over_its_parameter_files_on_the_running_node(tmp_path):
    """What the node really holds (asked over its parameter service), not what the command line says."""
    import subprocess
    import time

    from graph_helpers import OutputWatcher, end_launch, private_env, vs_command

    (tmp_path / "common.yaml").write_text("/**:\n  ros__parameters:\n    blobs.min_area: 11.0\n"
                                          "/**/blob_detector:\n  ros__parameters:\n    blobs.threshold: 100\n")
    graph = tmp_path / "over.launch.yaml"
    graph.write_text("launch:\n  - push-ros-namespace: {namespace: over}\n"
                     "  - set_parameters_from_file: {filename: $(dirname)/common.yaml}\n"
                     "  - node: {pkg: vs_perception, exec: blob_detector, name: blob_detector, on_exit: shutdown,\n"
                     "           param: [{name: blobs.threshold, value: 77}]}\n")
    env = private_env()
    proc = subprocess.Popen(vs_command("launch", str(graph)), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env)
    watch = OutputWatcher(proc)
    try:
        values = {}
        deadline = time.monotonic() + 60
        while set(values) != {"blobs.threshold", "blobs.min_area"} and time.monotonic() < deadline:
            for name in ("blobs.threshold", "blobs.min_area"):
                out = subprocess.run(vs_command("param", "get", "/over/blob_detector", name, "--hide-type"),
                                     capture_output=True, text=True, env=env, timeout=60)
                if out.returncode == 0:
                    values[name] = out.stdout.strip()
        assert values == {"blobs.threshold": "77", "blobs.min_area": "11.0"}, watch.text()
    finally:
        end_launch(proc, watch)
