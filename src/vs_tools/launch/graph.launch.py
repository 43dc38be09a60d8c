"""Start a graph file (config/graphs/*.yaml) under real ROS 2: the same nodes, parameters and remaps as `vs launch`.

    ros2 launch vs_tools graph.launch.py graph:=/path/to/config/graphs/blobs_sim.yaml args:="driver:=sim"
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from vs_tools.launcher import load_graph, parse_launch_arguments


def _nodes(context):
    graph = LaunchConfiguration("graph").perform(context)
    arguments = parse_launch_arguments(LaunchConfiguration("args").perform(context).split())
    actions = []
    for spec in load_graph(graph, arguments):
        actions.append(Node(
            package=spec.package, executable=spec.executable, name=spec.name, namespace=spec.namespace,
            parameters=[*spec.param_files, *([spec.params] if spec.params else [])],
            remappings=list(spec.remappings.items()), arguments=spec.extra_args, output="screen",
            # a servo graph with a dead member is not left running, as under `vs launch`
            on_exit=Shutdown(reason=f"{spec.name} exited") if spec.required else None))
    return actions


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("graph", description="path of a config/graphs/*.yaml file"),
        DeclareLaunchArgument("args", default_value="", description="graph arguments, 'name:=value ...'"),
        OpaqueFunction(function=_nodes),
    ])
