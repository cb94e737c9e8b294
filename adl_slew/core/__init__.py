"""ROS-free numerical core: plant, sensors, shapers, estimators, ADL logic, metrics.

Everything here depends on numpy/scipy only, so the same code runs inside the rclpy nodes and
in offline simulation.
"""
