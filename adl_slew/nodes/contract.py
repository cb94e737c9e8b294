"""The topic contract of the testbed: names, types, QoS, publishers and subscribers.

One table that the nodes, the recorder, the bringup's readiness check and
``docs/topic_contract.md`` all read, so that they cannot disagree. Names are relative (so
namespaces and remapping work) except ``/clock``, which ROS time requires at the root.

QoS (REP 2003, sized for 1 kHz on a VM, see ``/work/shared/ROS_FROM_PYPI.md``):

- ``STREAM``: every 1 kHz stream (DAQ, measurements, ground truth, torque command): reliable,
  volatile, KEEP_LAST 1000 (one second). Reliable because the lockstep loop stalls on a lost
  sample and the rate differentiator needs consecutive samples; a deep history because a
  reliable KEEP_LAST writer overwrites samples a slow reader has not acknowledged yet, and the
  VM stalls a process for up to ~70 ms now and then (depth 1 lost samples even when reliable).
- ``LATCHED``: latest estimate, controller status and node diagnostics: reliable,
  TRANSIENT_LOCAL, KEEP_LAST 1, so a late subscriber gets the latest value.
- ``CLOCK``: ``/clock`` best effort, KEEP_LAST 1, what rclpy's time source subscribes with.
- Readers of latched topics (the recorder, a bringup) use transient local with
  ``LATCHED_READER_DEPTH``; the recorder reads the streams with ``STREAM``.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

#: Node (and executable) names.
PLANT = 'plant_sim'
SENSORS = 'sensor_publisher'
ESTIMATOR = 'etfe_estimator'
CONTROLLER = 'adl_controller'
RECORDER = 'recorder'
NODES = (PLANT, SENSORS, ESTIMATOR, CONTROLLER)

STREAM_DEPTH = 1000
#: History of a reader of a latched topic: one sample per writer is kept by each writer, and
#: several writers (``diagnostics``) or quick successive values (``estimate``) must all fit.
LATCHED_READER_DEPTH = 100

STREAM = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=STREAM_DEPTH,
                    reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)
LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
CLOCK = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                   reliability=ReliabilityPolicy.BEST_EFFORT,
                   durability=DurabilityPolicy.VOLATILE)

#: Joint and channel names used in the JointState messages.
HUB_JOINT = 'hub_joint'
BEAM_ROOT_JOINT = 'beam_root_joint'
ENCODER_CHANNEL = 'hub_encoder_counts'
GAUGE_CHANNEL = 'root_gauge_v'
#: frame_id of the torque command (the hub frame, z along the slew axis, REP 103).
HUB_FRAME = 'hub'


@dataclass(frozen=True)
class Topic:
    """One topic of the contract.

    Attributes
    ----------
    name : str
        Topic name, relative unless it starts with '/'.
    type_name : str
        ``pkg/msg/Type``.
    qos : str
        ``stream``, ``latched`` or ``clock`` (see the module docstring).
    publishers, subscribers : tuple of str
        Node names; the recorder subscribes to every recorded topic in addition.
    recorded : bool
        Whether the recorder records it by default.
    """

    name: str
    type_name: str
    qos: str
    publishers: tuple
    subscribers: tuple
    recorded: bool = True

    @property
    def msg_type(self):
        """The message class."""
        package, kind, name = self.type_name.split('/')
        return getattr(importlib.import_module(f'{package}.{kind}'), name)

    @property
    def profile(self) -> QoSProfile:
        """The publisher's QoS profile."""
        return {'stream': STREAM, 'latched': LATCHED, 'clock': CLOCK}[self.qos]


DAQ_RAW = Topic('daq/raw', 'sensor_msgs/msg/JointState', 'stream', (PLANT,), (SENSORS,))
GROUND_TRUTH = Topic('ground_truth/joint_states', 'sensor_msgs/msg/JointState', 'stream',
                     (PLANT,), ())
MEASUREMENT = Topic('sensors/joint_states', 'sensor_msgs/msg/JointState', 'stream',
                    (SENSORS,), (ESTIMATOR, CONTROLLER))
TORQUE_COMMAND = Topic('torque_command', 'geometry_msgs/msg/WrenchStamped', 'stream',
                       (CONTROLLER,), (PLANT, ESTIMATOR))
ESTIMATE = Topic('estimate', 'diagnostic_msgs/msg/DiagnosticArray', 'latched', (ESTIMATOR,),
                 (CONTROLLER,))
ESTIMATE_DIAGNOSTICS = Topic('estimate/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray',
                             'latched', (ESTIMATOR,), ())
STATUS = Topic('controller/status', 'diagnostic_msgs/msg/DiagnosticArray', 'latched',
               (CONTROLLER,), (ESTIMATOR,))
DIAGNOSTICS = Topic('diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', 'latched',
                    NODES + (RECORDER,), ())
CLOCK_TOPIC = Topic('/clock', 'rosgraph_msgs/msg/Clock', 'clock', (PLANT,), (),
                    recorded=False)

TOPICS = (DAQ_RAW, GROUND_TRUTH, MEASUREMENT, TORQUE_COMMAND, ESTIMATE, ESTIMATE_DIAGNOSTICS,
          STATUS, DIAGNOSTICS, CLOCK_TOPIC)
RECORDED = tuple(t for t in TOPICS if t.recorded)

#: The controller's service that starts one maneuver (std_srvs/srv/Trigger), node-private.
START_SERVICE = 'start'

#: Keys of the per-node readiness diagnostics (values: matched endpoint counts).
PUBLISHER_KEY = 'publisher '
SUBSCRIPTION_KEY = 'subscription '


def expected_matches(nodes, recording: bool) -> dict:
    """Matched endpoint counts each node must report before a maneuver can start.

    Parameters
    ----------
    nodes : iterable of str
        The testbed nodes that run (a subset of :data:`NODES`).
    recording : bool
        Whether the recorder runs (it subscribes to every recorded topic).

    Returns
    -------
    dict
        ``{node: {'publisher <topic>': n, 'subscription <topic>': n}}`` for the 1 kHz loop
        and the latched topics; ``diagnostics`` and ``/clock`` are left out (the first is how
        the counts are reported, the second is best effort and only sets node clocks).
    """
    running = set(nodes)
    out: dict = {node: {} for node in running}
    if recording:
        out[RECORDER] = {}
    for entry in TOPICS:
        if entry in (DIAGNOSTICS, CLOCK_TOPIC):
            continue
        subs = [n for n in entry.subscribers if n in running]
        pubs = [n for n in entry.publishers if n in running]
        readers = len(subs) + (1 if recording and entry.recorded else 0)
        for node in pubs:
            out[node][PUBLISHER_KEY + entry.name] = readers
        for node in subs:
            out[node][SUBSCRIPTION_KEY + entry.name] = len(pubs)
        if recording and entry.recorded:
            out[RECORDER][SUBSCRIPTION_KEY + entry.name] = len(pubs)
    return out
