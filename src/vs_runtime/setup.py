"""colcon (ament_python) build of vs_runtime; executables come from the NAME_node.py convention."""
import os
import sys

# vs_common's helper is importable from the source tree before anything is installed
sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.realpath(__file__))), "vs_common"))
from vs_common.entry_points import ament_setup  # noqa: E402

ament_setup("vs_runtime", "Runtime: rclpy, or the ROS-2-compatible Cyclone DDS runtime; message classes; ROS 2 command-line arguments")
