"""Every key of a parameter file is declared by a node that the key's node pattern can reach.

A file reaches the nodes of the launch files that list it (config/launch/*.launch.yaml, by
``set_parameters_from_file`` in the node's scope or ``param: [{from: ...}]``; a substitution in a file name
stands for any value), every node whether or not its ``if``/``unless`` holds; a pattern (``/**``, ``/**/sim``) the
nodes whose fully qualified name it matches. What a node declares is its module's ``PARAMETERS``
(vs_common.params_util), imported, not run. A key no node declares is dead: rclpy ignores it in silence,
and whoever edits it changes nothing. The inline parameters of the graphs are checked the same way.
"""
from __future__ import annotations

import fnmatch
import importlib
import re
import sys
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import pytest
import yaml

from vs_common.entry_points import node_module
from vs_runtime.rosargs import _node_pattern_matches, flatten_params

CONFIG = Path(__file__).resolve().parent.parent / "config"
GRAPHS = sorted((CONFIG / "launch").glob("*.launch.yaml"))
RUNTIME_PARAMETERS = {"use_sim_time"}  # every node's, declared by the runtime

# Files no launch file lists, and the programs that read them instead of a node.
WITHOUT_GRAPH: dict[str, str] = {}
# Keys of a node's section that a program other than the node reads: (file, pattern) -> (module, keys).
READ_BESIDE_THE_NODE = {
    ("stereo_ibvs_sim.yaml", "/**/sim"): ("vs_sim.kinematic_servo",
                                          {"camera.rate", "camera.noise_px", "camera.quantise"}),
}


def _union(*dicts: dict) -> dict:
    return {k: v for d in dicts for k, v in d.items()}


def _pioneer_parameters(m) -> dict:
    from vs_control.marco_kinematics import MarcoParams
    from vs_drivers.guarded_driver import E_STOP_DEFAULTS

    return _union(m.DEFAULTS, MarcoParams.parameter_defaults(), E_STOP_DEFAULTS)


def _arm_parameters(m) -> dict:
    from vs_drivers.guarded_driver import E_STOP_DEFAULTS

    return _union(m.DEFAULTS, E_STOP_DEFAULTS)


# Node modules that do not list PARAMETERS yet: what they declare, from the dicts they declare from.
NOT_YET_LISTED = {"vs_drivers.pioneer_driver_node": _pioneer_parameters,
                  "vs_drivers.arm_driver_node": _arm_parameters}


@cache
def declared(package: str, executable: str) -> frozenset[str]:
    name = node_module(package, executable)
    module = importlib.import_module(name)
    if name in NOT_YET_LISTED:
        return frozenset(NOT_YET_LISTED[name](module)) | RUNTIME_PARAMETERS
    assert hasattr(module, "PARAMETERS"), f"{name} lists no PARAMETERS (every parameter its node may declare)"
    return frozenset(module.PARAMETERS) | RUNTIME_PARAMETERS


@dataclass(frozen=True)
class GraphNode:
    graph: str
    fq_name: str
    package: str
    executable: str
    files: tuple[str, ...]  # patterns of the config file names it is given
    inline: tuple[tuple[str, object], ...]


def _any_argument(name: str) -> str:
    return re.sub(r"\$\([^)]*\)", "*", name)


def _walk(graph: str, entities: list, scope: dict, nodes: list) -> None:
    """The nodes of a launch file's entities, conditions ignored; a group is a scope of its own."""
    for entity in entities:
        (kind, attrs), = entity.items()
        if kind == "group":
            children = attrs if isinstance(attrs, list) else attrs["children"]
            _walk(graph, children, {"ns": scope["ns"], "files": list(scope["files"])}, nodes)
        elif kind in ("push-ros-namespace", "push_ros_namespace"):
            ns = attrs["namespace"]
            scope["ns"] = ns if ns.startswith("/") else f"{scope['ns'].rstrip('/')}/{ns}"
        elif kind == "set_parameters_from_file":
            scope["files"].append(_any_argument(attrs["filename"]))
        elif kind == "node":
            own = attrs.get("param") or []
            files = scope["files"] + [_any_argument(p["from"]) for p in own if "from" in p]
            inline = [(p["name"], p["value"]) for p in own if "name" in p]
            ns = attrs.get("namespace", scope["ns"])
            nodes.append(GraphNode(graph, f"{ns.rstrip('/')}/{attrs.get('name', attrs['exec'])}", attrs["pkg"],
                                   attrs["exec"], tuple(Path(f).name for f in files), tuple(inline)))


def graph_nodes() -> list[GraphNode]:
    nodes: list[GraphNode] = []
    for path in GRAPHS:
        _walk(path.name, yaml.safe_load(path.read_text())["launch"], {"ns": "/", "files": []}, nodes)
    return nodes


def config_sections(path: Path) -> dict[str, set[str]]:
    """Node pattern -> the flat parameter names a ROS 2 parameter file gives it."""
    doc = yaml.safe_load(path.read_text()) or {}
    return {pattern: set(flatten_params(body.get("ros__parameters") or {})) for pattern, body in doc.items()}


def dead_keys() -> list[str]:
    """Each key of config/*.yaml that no node it reaches declares, as ``file pattern: key``."""
    nodes = graph_nodes()
    problems = []
    for path in sorted(CONFIG.glob("*.yaml")):
        readers = [n for n in nodes if any(fnmatch.fnmatch(path.name, f) for f in n.files)]
        if not readers:
            assert path.name in WITHOUT_GRAPH, f"{path.name}: no launch file lists it, and it is not in WITHOUT_GRAPH"
            continue
        for pattern, keys in config_sections(path).items():
            reached = [n for n in readers if _node_pattern_matches(pattern, n.fq_name)]
            known = set().union(*(declared(n.package, n.executable) for n in reached))
            beside = READ_BESIDE_THE_NODE.get((path.name, pattern), ("", set()))[1]
            problems += [f"{path.name} {pattern}: {key} (reaches {sorted({n.fq_name for n in reached})})"
                         for key in sorted(keys - known - beside)]
    return problems


def test_every_key_of_a_parameter_file_is_declared_by_a_node_it_reaches():
    assert dead_keys() == []


def test_every_inline_parameter_of_a_graph_is_declared_by_its_node():
    assert [f"{n.graph} {n.fq_name}: {key}" for n in graph_nodes() for key, _ in n.inline
            if key not in declared(n.package, n.executable)] == []


@pytest.mark.parametrize("file, pattern", sorted(READ_BESIDE_THE_NODE))
def test_keys_read_beside_the_node_are_still_read_there(file, pattern):
    # an exemption outlives neither its key nor its reader
    module, keys = READ_BESIDE_THE_NODE[(file, pattern)]
    source = Path(importlib.import_module(module).__file__).read_text()
    assert keys <= config_sections(CONFIG / file)[pattern] and all(f'"{key}"' in source for key in keys)


def test_a_key_no_node_declares_is_found(tmp_path, monkeypatch):
    (tmp_path / "launch").mkdir()
    (tmp_path / "launch" / "g.launch.yaml").write_text(
        "launch:\n  - push-ros-namespace: {namespace: g}\n  - set_parameters_from_file: {filename: $(dirname)/../a.yaml}\n"
        "  - node: {pkg: vs_control, exec: ibvs, name: servo}\n")
    (tmp_path / "a.yaml").write_text("/**:\n  ros__parameters:\n    control.gain: 0.5\n    control.sample_time: 0.06\n"
                                     "/**/other:\n  ros__parameters:\n    control.gain: 0.5\n")
    monkeypatch.setattr(sys.modules[__name__], "CONFIG", tmp_path)
    monkeypatch.setattr(sys.modules[__name__], "GRAPHS", [tmp_path / "launch" / "g.launch.yaml"])
    assert dead_keys() == ["a.yaml /**: control.sample_time (reaches ['/g/servo'])",
                           "a.yaml /**/other: control.gain (reaches [])"]
