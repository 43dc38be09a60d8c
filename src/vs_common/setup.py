"""colcon (ament_python) build of vs_common; executables come from the NAME_node.py convention."""
import os
import sys

# vs_common's helper is importable from the source tree before anything is installed
sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.realpath(__file__))), "vs_common"))
from vs_common.entry_points import ament_setup  # noqa: E402

ament_setup("vs_common", "Helpers shared by the nodes: image and numpy, SE(3), pinhole camera, diagnostics, parameters")
