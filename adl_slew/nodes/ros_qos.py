"""The contract's QoS and message types as rclpy objects (the only ROS side of the contract).

:mod:`adl_slew.contract` states the QoS as plain data; this maps it to ``QoSProfile`` and
imports the message classes, for the nodes, the bringup and the replay.
"""
from __future__ import annotations

import importlib

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from adl_slew.contract import QOS, Qos, Topic


def qos_profile(qos: Qos, depth: int | None = None, reliable: bool | None = None
                ) -> QoSProfile:
    """The rclpy ``QoSProfile`` of ``qos``, optionally with another depth or reliability."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=qos.depth if depth is None else depth,
        reliability=(ReliabilityPolicy.RELIABLE if (qos.reliable if reliable is None
                                                    else reliable)
                     else ReliabilityPolicy.BEST_EFFORT),
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if qos.transient_local
                    else DurabilityPolicy.VOLATILE))


STREAM, LATCHED, CLOCK = (qos_profile(QOS[name]) for name in ('stream', 'latched', 'clock'))


def profile(topic: Topic) -> QoSProfile:
    """The publisher's QoS profile of a contract topic."""
    return qos_profile(topic.qos_profile)


def msg_type(topic: Topic):
    """The message class of a contract topic."""
    package, kind, name = topic.type_name.split('/')
    return getattr(importlib.import_module(f'{package}.{kind}'), name)
