"""Start the six weedseg_ros nodes with config/weedseg.yaml (for robots with ``ros2 launch``).

    ros2 launch weedseg_ros weedseg.launch.py [params_file:=/path/to/my_robot.yaml] [namespace:=robot1]

A plain list of nodes; the same graph runs in one process with ``ros2 run weedseg_ros weedseg_all`` (both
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


def generate_launch_description():
    default_params = os.path.join(get_package_share_directory("weedseg_ros"), "config", "weedseg.yaml")
    params = [LaunchConfiguration("params_file")]
    namespace = LaunchConfiguration("namespace")
    arguments = [
        DeclareLaunchArgument("params_file", default_value=default_params, description="weedseg parameter file"),
        DeclareLaunchArgument("namespace", default_value="", description="namespace of the nodes and their topics"),
    ]
    nodes = [
        Node(package="weedseg_ros", executable="pose_corrector", name="pose_corrector", namespace=namespace, parameters=params,
             output="screen"),
        Node(package="weedseg_ros", executable="scan_integrator", name="scan_integrator", namespace=namespace, parameters=params,
             output="screen"),
        Node(package="weedseg_ros", executable="colouriser", name="colouriser", namespace=namespace, parameters=params,
             output="screen"),
        Node(package="weedseg_ros", executable="feature_extractor", name="feature_extractor", namespace=namespace, parameters=params,
             output="screen"),
        Node(package="weedseg_ros", executable="classifier", name="classifier", namespace=namespace, parameters=params,
             output="screen"),
        Node(package="weedseg_ros", executable="plant_mapper", name="plant_mapper", namespace=namespace, parameters=params,
             output="screen"),
    ]
    return LaunchDescription(arguments + nodes)
