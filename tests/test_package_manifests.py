"""Each ament package's package.xml declares what its modules import (colcon and rosdep go by it)."""
from __future__ import annotations

import ast
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parent.parent / "src"
PACKAGES = sorted(p.name for p in SRC.iterdir() if (p / "package.xml").exists())
# import name -> rosdep key, for the third-party modules our code imports
ROSDEP = {"numpy": "python3-numpy", "scipy": "python3-scipy", "cv2": "python3-opencv", "yaml": "python3-yaml",
          "pybullet": "python3-pybullet", "matplotlib": "python3-matplotlib", "serial": "python3-serial"}


def _imports(package: str) -> set[str]:
    names = set()
    for path in (SRC / package / package).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names.update(alias.name.split(".")[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("package", PACKAGES)
def test_package_xml_declares_every_imported_package(package):
    root = ET.parse(SRC / package / "package.xml").getroot()
    declared = {e.text.strip() for tag in ("depend", "exec_depend") for e in root.iter(tag)}
    imported = _imports(package)
    needed = {name for name in imported if name in PACKAGES and name != package}
    needed |= {ROSDEP[name] for name in imported if name in ROSDEP}
    assert needed <= declared, f"{package}/package.xml lacks {sorted(needed - declared)}"


# What each layer may import of the project's own packages: the runtime stands alone, the helpers
# build on it, node packages on both (and on each other's algorithms), and only the tools see all.
LAYERS = {"vs_runtime": set(), "vs_common": {"vs_runtime"}}
NODE_PACKAGES = ("vs_perception", "vs_control", "vs_drivers", "vs_sim")


@pytest.mark.parametrize("package", PACKAGES)
def test_layers(package):
    own = {name for name in _imports(package) if name in PACKAGES and name != package}
    if package in LAYERS:
        allowed = LAYERS[package]
    elif package in NODE_PACKAGES:
        allowed = {"vs_runtime", "vs_common", *NODE_PACKAGES}
    else:
        allowed = set(PACKAGES)
    assert own <= allowed, f"{package} imports {sorted(own - allowed)}, above its layer"
