"""ROS-free numerical core: plant, sensors, shapers, estimators, ADL logic, metrics.

Everything here depends on numpy only (scipy is for the tests: its import costs more than a
maneuver; ``numerics`` holds the few routines taken from it), so the same code runs inside
the rclpy nodes and in offline simulation.
"""
