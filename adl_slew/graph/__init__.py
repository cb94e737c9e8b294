"""Processes of the ROS 2 graph: bringup, replay, the graph benchmark and the fault matrix."""
