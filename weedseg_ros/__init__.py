"""weedseg_ros: point-wise crop / weed / soil segmentation from lidar + colour camera for ROS 2."""

__version__ = "0.1.0"
