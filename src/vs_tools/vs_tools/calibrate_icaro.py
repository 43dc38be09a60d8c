"""``vs calibrate icaro``: I.Ca.Ro.'s R_e^c and gravity load, measured by running the calibration graph.

The graph (config/launch/icaro_calibrate_sim.launch.yaml: the simulator, cvs, p4p_pose, icaro_driver and
vs_control's icaro_calibrator) holds the platform at rest in five poses and writes one parameter file,
which config/launch/icaro_sim.launch.yaml loads (its ``calibration`` argument). On the robot, the same
nodes run against the hardware backends.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from vs_common.config_files import launch_file
from vs_tools.launch_file import load_launch_file
from vs_tools.launcher import Launcher


def calibrate(output: Path, log_path: Path, max_duration: float = 900.0) -> int:
    """Run the calibration graph until its calibrator ends; 0 once ``output`` is written."""
    output = output.resolve()
    with open(log_path, "w") as log:
        code = Launcher(load_launch_file(launch_file("icaro_calibrate_sim"), {"output": str(output)}),
                        out=log).run(max_duration)
    if code or not output.exists():
        print(log_path.read_text()[-4000:], file=sys.stderr)
        return code or 1
    print(output.read_text())
    return 0


def main(args: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="vs calibrate icaro", description=__doc__.splitlines()[0].split(": ", 1)[1])
    ap.add_argument("-o", "--output", type=Path, default=Path("icaro_calibration.yaml"),
                    help="the parameter file to write (config/icaro_calibration.yaml is the one the graph loads)")
    ap.add_argument("--log", type=Path, default=Path("icaro_calibrate.log"), help="the graph's output")
    ap.add_argument("--max-duration", type=float, default=900.0, help="wall s before the graph is stopped")
    a = ap.parse_args(args)
    return calibrate(a.output, a.log, a.max_duration)
