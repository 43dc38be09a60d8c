"""colcon (ament_python) build of vs_common; executables come from the NAME_node.py convention."""
import os
import sys

# vs_common's helper is importable from the source tree before anything is installed
sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.realpath(__file__))), "vs_common"))
from vs_common.entry_points import ament_setup  # noqa: E402

# config/ (a link to the repository's config/, which the venv and the tests read) into share/vs_common/config,
# where `ros2 launch vs_common NAME.launch.yaml` finds config/launch/NAME.launch.yaml
ament_setup("vs_common", "Helpers shared by the nodes: image and numpy, SE(3), pinhole camera, diagnostics, "
            "parameters; the parameter and launch files",
            share_globs=("config/*.yaml", "config/launch/*.launch.yaml"))
