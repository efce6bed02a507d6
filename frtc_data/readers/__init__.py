"""Readers for teleop recordings: ROS1 bags, ROS2 bag folders, standalone MCAP."""
