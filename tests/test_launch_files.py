"""config/launch/*.launch.yaml against ROS 2 Jazzy's YAML launch schema, and what each starts under `vs launch`.

launch and launch_ros have no wheels on PyPI, so the check is a reader of its own, written from what
their Jazzy sources accept (launch_yaml's Entity and Parser, each action's ``parse``; launch_ros's
Node, PushROSNamespace, SetParametersFromFile): one root key ``launch``; entities as one-key
mappings; per entity the attributes its ``parse`` reads (anything else is an error there, by
``assert_entity_completely_parsed``), each of the type ``get_attr`` checks (no type coercion in YAML:
a number where a string is read is a TypeError); the substitutions launch and launch_ros expose.
"""
from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

from vs_tools.launch_file import load_launch_file

LAUNCH = Path(__file__).resolve().parent.parent / "config" / "launch"
FILES = sorted(LAUNCH.glob("*.launch.yaml"))

STR, BOOL, FLOAT, INT = (str,), (bool, str), (float, int, str), (int, str)
# entity -> {attribute: types, or a (sub-entity attributes) dict for a list of sub-entities}; "if"/"unless"
# (launch.Action.parse) go with every one
PAIR = {"name": STR, "value": STR}
SCHEMA: dict[str, dict] = {
    "arg": {"name": STR, "default": STR, "description": STR, "choice": {"value": STR}},
    "let": PAIR,
    "include": {"file": STR, "arg": PAIR},
    "group": {"scoped": BOOL, "forwarding": BOOL, "keep": PAIR, "children": None},
    "push-ros-namespace": {"namespace": STR},
    "push_ros_namespace": {"namespace": STR},
    "set_parameters_from_file": {"filename": STR},
    "set_env": PAIR,
    "node": {"pkg": STR, "exec": STR, "name": STR, "namespace": STR, "exec_name": STR, "node-name": STR,
             "args": STR, "ros_args": STR, "cwd": STR, "launch-prefix": STR, "output": STR, "on_exit": STR,
             "respawn": STR, "respawn_max_retries": INT, "respawn_delay": FLOAT, "sigterm_timeout": FLOAT,
             "sigkill_timeout": FLOAT, "shell": BOOL, "emulate_tty": BOOL, "env": PAIR,
             "remap": {"from": STR, "to": STR}, "param": "param"},
}
REQUIRED = {"arg": {"name"}, "let": {"name", "value"}, "include": {"file"}, "push-ros-namespace": {"namespace"},
            "push_ros_namespace": {"namespace"}, "set_parameters_from_file": {"filename"}, "node": {"exec"},
            "set_env": {"name", "value"}}
SUBSTITUTIONS = {"all", "and", "anon", "any", "command", "dirname", "env", "equals", "eval", "file-content",
                 "filename", "find-exec", "if", "launch_log_dir", "log_dir", "not", "not-equals", "or", "var",
                 "exec-in-pkg", "find-pkg-prefix", "find-pkg-share", "param"}
SCALARS = (bool, int, float, str)


def _scalar_or_uniform_list(value) -> bool:
    # launch.utilities.type_utils.is_instance_of_valid_type
    if isinstance(value, list):
        kinds = {type(x) for x in value if type(x) is not str} or {str}
        return len(kinds) == 1 and kinds <= set(SCALARS) and all(isinstance(x, (*kinds, str)) for x in value)
    return isinstance(value, SCALARS)


def _strings(value):
    if isinstance(value, str):
        yield value
    elif isinstance(value, list):
        for v in value:
            yield from _strings(v)
    elif isinstance(value, dict):
        for v in value.values():
            yield from _strings(v)


def schema_problems(doc) -> list[str]:
    """What ros2 launch (Jazzy) would refuse in a parsed *.launch.yaml, each as 'where: problem'."""
    problems: list[str] = []
    if not isinstance(doc, dict) or list(doc) != ["launch"]:
        return ["root: one key, 'launch'"]

    def check_params(params, where):
        if not isinstance(params, list) or not params or not isinstance(params[0], dict):
            problems.append(f"{where}: a list of dictionaries")
            return
        for i, p in enumerate(params):
            at = f"{where}[{i}]"
            if "from" in p:
                if set(p) - {"from", "allow_substs"} or not isinstance(p["from"], str):
                    problems.append(f"{at}: 'from' (a string) goes with nothing but allow_substs")
            elif "name" in p:
                if set(p) - {"name", "value", "type", "param"} or ("value" in p) == ("param" in p):
                    problems.append(f"{at}: name with a value or nested params")
                elif "value" in p and not _scalar_or_uniform_list(p["value"]):
                    problems.append(f"{at}: value {p['value']!r} is no scalar or uniform list")
                elif "param" in p:
                    check_params(p["param"], f"{at}.param")
            else:
                problems.append(f"{at}: name or from")

    def check(entities, where):
        if not isinstance(entities, list):
            problems.append(f"{where}: a list of entities")
            return
        for i, entity in enumerate(entities):
            at = f"{where}[{i}]"
            if not isinstance(entity, dict) or len(entity) != 1:
                problems.append(f"{at}: one key, the entity type")
                continue
            (kind, attrs), = entity.items()
            if kind not in SCHEMA:
                problems.append(f"{at}: no entity {kind!r}")
                continue
            if kind == "group" and isinstance(attrs, list):
                check(attrs, f"{at}.group")
                continue
            schema = {**SCHEMA[kind], "if": STR, "unless": STR}
            if not isinstance(attrs, dict):
                problems.append(f"{at}: {kind} attributes")
                continue
            problems.extend(f"{at}: {kind} has no attribute {k!r}" for k in sorted(set(attrs) - set(schema)))
            problems.extend(f"{at}: {kind} needs {k!r}" for k in sorted(REQUIRED.get(kind, set()) - set(attrs)))
            if "if" in attrs and "unless" in attrs:
                problems.append(f"{at}: if and unless together")
            if kind == "node" and attrs.get("on_exit", "shutdown") != "shutdown":
                problems.append(f"{at}: on_exit other than shutdown")
            for key, value in attrs.items():
                kinds = schema.get(key)
                if key == "children":
                    check(value, f"{at}.children")
                elif kinds == "param":
                    check_params(value, f"{at}.param")
                elif isinstance(kinds, dict):
                    if not isinstance(value, list) or not value or not all(isinstance(v, dict) for v in value):
                        problems.append(f"{at}.{key}: a list of dictionaries")
                        continue
                    for v in value:
                        problems.extend(f"{at}.{key}: {k!r} of {v}" for k in set(v) ^ set(kinds)
                                        if k in v or k != "description")
                        problems.extend(f"{at}.{key}: {k} must be a string" for k in v if not isinstance(v[k], str))
                elif kinds is not None and (not isinstance(value, kinds) or (bool not in kinds and value is True)
                                            or (bool not in kinds and value is False)):
                    problems.append(f"{at}: {kind} {key} {value!r} is not of {[t.__name__ for t in kinds]}")
    check(doc["launch"], "launch")
    for text in _strings(doc):
        if text.count("$(") and text.count("(") != text.count(")"):
            problems.append(f"unbalanced substitution in {text!r}")
        problems.extend(f"no substitution $({name}) in {text!r}" for name in re.findall(r"\$\(([\w-]+)", text)
                        if name not in SUBSTITUTIONS)
    return problems


def test_the_four_scenarios_have_launch_files():
    assert [f.name for f in FILES] == ["blobs_sim.launch.yaml", "icaro_calibrate_sim.launch.yaml", "icaro_sim.launch.yaml", "marco_sim.launch.yaml",
                                       "nxc100_sim.launch.yaml", "stereo_ibvs_sim.launch.yaml"]


def test_the_schema_check_finds_what_ros2_launch_refuses():
    bad = {"launch": [{"arg": {"name": "rate", "default": 30}}, {"nodes": {}},
                      {"node": {"pkg": "p", "exec": "e", "parameters": [], "param": [{"name": "a"}]}},
                      {"node": {"exec": "e", "name": "$(arg x)", "remap": [{"from": "a"}]}}]}
    assert schema_problems(bad) == [
        "launch[0]: arg default 30 is not of ['str']", "launch[1]: no entity 'nodes'",
        "launch[2]: node has no attribute 'parameters'", "launch[2].param[0]: name with a value or nested params",
        "launch[3].remap: 'to' of {'from': 'a'}", "no substitution $(arg) in '$(arg x)'"]


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name)
def test_a_launch_file_follows_ros_2s_schema_and_vs_launch_starts_required_nodes_from_it(path):
    doc = yaml.safe_load(path.read_text())
    assert schema_problems(doc) == []
    # every node, whatever its condition, ends the launch when it ends, under ros2 launch as under vs launch
    assert all(node.get("on_exit") == "shutdown" for node in _nodes(doc["launch"]))
    nodes = load_launch_file(path)
    assert nodes and all(s.required for s in nodes)


def _nodes(entities: list):
    for entity in entities:
        (kind, attrs), = entity.items()
        if kind == "node":
            yield attrs
        elif kind == "group":
            yield from _nodes(attrs if isinstance(attrs, list) else attrs["children"])


@pytest.mark.parametrize("arguments, names", [
    ({}, ["sim", "stereo_detector", "nxc100_controller", "nxc100_driver", "robot_state"]),
    ({"phase": "stereo_calibration"}, ["sim"]),
    ({"phase": "camera_to_base"}, ["sim", "stereo_detector", "nxc100_driver", "robot_state"]),
    ({"phase": "camera_to_base", "driver": "hardware"}, ["stereo_detector", "nxc100_driver", "robot_state"]),
])
def test_the_nxc100_phases_start_their_nodes(arguments, names):
    specs = load_launch_file(LAUNCH / "nxc100_sim.launch.yaml", arguments)
    assert [s.name for s in specs] == names and {s.namespace for s in specs} == {"/nxc100"}
