"""colcon (ament_python) build of vs_tools; executables come from the NAME_node.py convention."""
import os
import sys

# vs_common's helper is importable from the source tree before anything is installed
sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.realpath(__file__))), "vs_common"))
from vs_common.entry_points import ament_setup  # noqa: E402

# `vs` in bin/ (on PATH after `source install/setup.bash`); the node executables stay in lib/vs_tools
ament_setup("vs_tools", "Tools: vs command line, launcher, recorder, bags, reports, demos",
            bin_scripts=("scripts/vs",))
