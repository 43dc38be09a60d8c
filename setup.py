"""Installs the ament_python packages of src/ into one venv for the no-ROS world.

Each package's own setup.py (used by colcon) and this file derive the console scripts
from one convention, so there is no list to keep in sync: every module
``src/PKG/PKG/NAME_node.py`` with a ``main()`` is the executable ``NAME``.
"""
import sys
from pathlib import Path

from setuptools import setup

ROOT = Path(__file__).resolve().parent
sys.path.insert(0, str(ROOT / "src" / "vs_common"))
from vs_common.entry_points import PACKAGES, console_scripts  # noqa: E402

package_dir = {}
packages = []
for pkg in PACKAGES:
    base = ROOT / "src" / pkg
    for init in sorted((base / pkg).rglob("__init__.py")):
        mod = ".".join(init.parent.relative_to(base).parts)
        packages.append(mod)
        package_dir[mod] = str(init.parent.relative_to(ROOT))

scripts = ["vs = vs_tools.cli:main"]
for pkg in PACKAGES:
    scripts += console_scripts(ROOT / "src" / pkg, pkg)

setup(
    packages=packages,
    package_dir=package_dir,
    package_data={"vs_runtime": ["config/*.xml"]},
    entry_points={"console_scripts": scripts},
)
