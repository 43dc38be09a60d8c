"""Which runtime is in force: real rclpy where it imports, our Cyclone DDS runtime otherwise.

``VS_RUNTIME=dds`` forces the embedded runtime even where ROS 2 is installed (to compare the two
on one machine); ``VS_RUNTIME=rclpy`` insists on ROS 2 and fails loudly where it is missing.
"""
from __future__ import annotations

import importlib.util
import os
from functools import lru_cache

ENV_VAR = "VS_RUNTIME"


@lru_cache(maxsize=1)
def use_rclpy() -> bool:
    choice = os.environ.get(ENV_VAR, "auto").strip().lower()
    if choice not in ("auto", "rclpy", "dds"):
        raise ValueError(f"{ENV_VAR}={choice!r}: expected auto, rclpy or dds")
    if choice == "dds":
        return False
    found = importlib.util.find_spec("rclpy") is not None
    if choice == "rclpy" and not found:
        raise ImportError(f"{ENV_VAR}=rclpy but rclpy does not import: source /opt/ros/jazzy/setup.bash")
    return found
