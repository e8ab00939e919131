"""ROS message <-> numpy conversions (PointCloud2, Image, CameraInfo, LaserScan, Odometry, Time)."""
