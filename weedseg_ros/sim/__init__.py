"""Simulated field with ground truth: terrain, crop, weeds, robot motion, lidar and camera models."""
