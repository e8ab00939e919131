"""Start the five weedseg_ros nodes with config/weedseg.yaml (for robots with ``ros2 launch``).

    ros2 launch weedseg_ros weedseg.launch.py [params_file:=/path/to/weedseg.yaml]

A plain list of nodes; the same graph runs in one process with ``ros2 run weedseg_ros weedseg_all``
(the tested way to start it).  Topics are the defaults of docs/ARCHITECTURE.md; remap here if needed.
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
    return LaunchDescription(
        [
            DeclareLaunchArgument("params_file", default_value=default_params, description="weedseg parameter file"),
            Node(package="weedseg_ros", executable="pose_corrector", name="pose_corrector", parameters=params, output="screen"),
            Node(package="weedseg_ros", executable="scan_integrator", name="scan_integrator", parameters=params, output="screen"),
            Node(package="weedseg_ros", executable="colouriser", name="colouriser", parameters=params, output="screen"),
            Node(package="weedseg_ros", executable="feature_extractor", name="feature_extractor", parameters=params, output="screen"),
            Node(package="weedseg_ros", executable="classifier", name="classifier", parameters=params, output="screen"),
        ]
    )
