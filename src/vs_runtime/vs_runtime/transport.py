"""The DDS transport settings the project ships, applied to rclpy processes before their first participant.

Large images need them between processes (config/fastdds.xml says why for each setting), and a user
must not have to set them by hand: ``vs_runtime.ros`` calls :func:`apply_profiles` before rclpy starts.
A profile the user names wins: their variable is left as it is.
"""
from __future__ import annotations

import os
from importlib import resources

# Fast DDS 2.x (Jazzy's 2.14) reads the first, 3.x the second: both are set, so either finds our file
FASTDDS_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


def profile_path(name: str) -> str:
    """Path of a shipped configuration file (``fastdds.xml``, ``cyclonedds.xml``)."""
    return str(resources.files("vs_runtime").joinpath("config", name))


def apply_profiles(environ: os._Environ | dict = os.environ) -> dict[str, str]:
    """Point Fast DDS (and rmw_cyclonedds_cpp, where chosen) at our files unless the user named their own.

    Returns what it set, for logs and tests.
    """
    applied = {}
    if not any(environ.get(var) for var in FASTDDS_VARS):
        applied.update(dict.fromkeys(FASTDDS_VARS, profile_path("fastdds.xml")))
    if environ.get("RMW_IMPLEMENTATION") == "rmw_cyclonedds_cpp" and not environ.get("CYCLONEDDS_URI"):
        applied["CYCLONEDDS_URI"] = "file://" + profile_path("cyclonedds.xml")
    environ.update(applied)
    return applied
