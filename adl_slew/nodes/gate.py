"""The start gate: a node process that imports first and joins the graph when told.

``adl-slew bringup`` starts its node processes while it listens for another rig on the domain
(see :mod:`adl_slew.graph.bringup`, "One rig per graph"), so that their imports, about 0.5 s of
CPU each, overlap the listen instead of following it. Each such process has
:data:`START_GATE_ENV` set to ``1`` and a pipe on its standard input: :func:`wait_at_gate`,
called before ``rclpy.init``, reads one line; ``go`` lets the node join the graph, anything
else (end of file: the bringup refused to start, failed, or died) ends the process with
status 0 before it has joined. Without the variable (``ros2 run``, ``ros2 launch``) there is
no gate. No rclpy here: the bringup imports this module.
"""
from __future__ import annotations

import os
import sys

#: Set to ``1`` in the environment of a node process that must wait at its gate.
START_GATE_ENV = 'ADL_SLEW_START_GATE'


def wait_at_gate(stream=None) -> bool:
    """Whether the process may join the graph: True without a gate, else once ``go`` is read
    from ``stream`` (standard input); False on anything else, end of file or Ctrl-C."""
    if os.environ.get(START_GATE_ENV) != '1':
        return True
    stream = sys.stdin if stream is None else stream
    try:
        line = stream.readline()
    except (KeyboardInterrupt, OSError, ValueError):
        return False
    return line.strip() == 'go'
