"""Thin rclpy node shells: declare parameters, convert messages, call the core, publish, diagnose."""
