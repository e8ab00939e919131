"""Start the weedseg_ros nodes (``weedseg_ros.graph.NODES``) with config/weedseg.yaml (``ros2 launch``).

    ros2 launch weedseg_ros weedseg.launch.py [params_file:=/path/to/my_robot.yaml] [namespace:=robot1]

One Node per entry of the graph description; the same graph runs in one process with ``ros2 run weedseg_ros weedseg_all`` (both
ways are tested end to end, as processes started from the installed executables).  Topics are relative
(docs/ARCHITECTURE.md), so ``namespace`` moves the whole graph, inputs included (``/robot1/odom``,
``/robot1/weedseg/classified``); the parameter file's ``/**/<node>`` sections apply in any namespace.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from weedseg_ros.graph import NODES


def generate_launch_description():
    default_params = os.path.join(get_package_share_directory("weedseg_ros"), "config", "weedseg.yaml")
    params = [LaunchConfiguration("params_file")]
    namespace = LaunchConfiguration("namespace")
    arguments = [
        DeclareLaunchArgument("params_file", default_value=default_params, description="weedseg parameter file"),
        DeclareLaunchArgument("namespace", default_value="", description="namespace of the nodes and their topics"),
    ]
    nodes = [Node(package="weedseg_ros", executable=spec.executable, name=spec.name, namespace=namespace, parameters=params,
                  output="screen") for spec in NODES]
    return LaunchDescription(arguments + nodes)
