"""Algorithms on numpy arrays and frozen config dataclasses. Never imports rclpy."""
