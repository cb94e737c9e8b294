"""Thin rclpy nodes of the testbed over :mod:`adl_slew.core` (one module per executable).

``contract`` holds the topic contract (names, types, QoS, who publishes and who subscribes),
``conversions`` every message <-> core-type conversion, ``base`` what all nodes share
(parameters from the core dataclasses, readiness diagnostics, the Jazzy ``main`` pattern).
"""
