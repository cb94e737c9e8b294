"""The testbed's topic contract, ROS-free: names, types, QoS, field layouts and their CDR bytes.

One module that the nodes, the recorder, offline bags, the recording reader, the bringup's
readiness check and ``docs/topic_contract.md`` all read, so that they cannot disagree. It
imports neither rclpy nor message packages: the node side only maps the QoS data to rclpy
objects (:mod:`adl_slew.nodes.ros_qos`). Names are relative (so namespaces and remapping
work) except ``/clock``, which ROS time requires at the root.

QoS (REP 2003, sized for 1 kHz on a VM, see ``ROS_FROM_PYPI.md`` of the project's notes):

- ``stream``: every 1 kHz stream (DAQ, measurements, ground truth, torque command): reliable,
  volatile, KEEP_LAST 4000 (four seconds). Reliable because the lockstep loop stalls on a
  lost sample and the rate differentiator needs consecutive samples; a deep history because a
  reliable KEEP_LAST writer overwrites samples a slow reader has not acknowledged yet, and the
  VM stalls a process for up to ~70 ms now and then (depth 1 lost samples even when reliable),
  and a recorder starved by other work for up to seconds (depth 1000 lost 10-344 of 5 000
  samples in lockstep, which runs 1.2-1.7x real time, with two test suites on two cores).
- ``latched``: node diagnostics: reliable, TRANSIENT_LOCAL, KEEP_LAST 1, so a late
  subscriber gets the latest value.
- ``events``: the estimates, their diagnostics and the controller status: reliable,
  TRANSIENT_LOCAL, KEEP_LAST 10. Every one matters (the controller applies each window's
  estimate, the record holds every status change): with depth 1 a reader that had not taken
  one when the next came lost it (the initial estimate in a replay into a live estimator, the
  recorder's first ``idle`` status, both on a loaded machine); a late subscriber gets the
  last ten, which its readers sort by maneuver.
- ``clock``: ``/clock`` best effort, KEEP_LAST 1, what rclpy's time source subscribes with.
- ``plan``: torque plans and the driver's plan events: reliable, volatile, KEEP_LAST 100 (a
  run has a handful of revisions; none may be lost).
- Readers of latched topics (the recorder, a bringup) use transient local with
  ``LATCHED_READER_DEPTH``; the recorder reads the streams with ``stream``.

Field mapping (also in ``docs/topic_contract.md``):

- ``daq/raw`` (``sensor_msgs/JointState``, raw DAQ channels, not joints): ``name`` =
  ``[hub_encoder_counts, root_gauge_v]``, ``position`` = [encoder reading [counts] (an
  integer held exactly in a float64), bridge voltage at the ADC output [V]]; velocity and
  effort empty.
- ``sensors/joint_states`` and ``ground_truth/joint_states`` (``sensor_msgs/JointState``):
  ``name`` = ``[hub_joint, beam_root_joint]``; ``position[0]`` hub angle [rad],
  ``velocity[0]`` hub rate [rad/s], ``effort[1]`` root bending moment [N m] (the moment the
  hub applies to the beam root, positive about +z); ``effort[0]`` is the torque applied by the
  motor [N m] (as the driver reports it); the beam root
  has no position or velocity of its own (NaN), as ros2_control's joint_state_broadcaster
  fills interfaces that do not exist.
- ``torque_plan`` (``trajectory_msgs/JointTrajectory``): a time-stamped torque plan
  (:mod:`adl_slew.core.plan`). ``header.stamp`` is the maneuver's sample 0 on the driver's
  clock, ``header.frame_id`` the arming id the driver issued (``driver/arm``; a joint-space
  trajectory has no frame, and this is the message's one free text field),
  ``joint_names`` ``[hub_joint]``; each point holds
  ``effort[0]`` [N m] from ``header.stamp + time_from_start`` (a sample time) until the next
  point; positions, velocities and accelerations are empty. A message is a revision: it
  replaces the plan from its first point on; the last point's effort is 0 (a complete plan).
- ``torque_plan/final_until`` (``builtin_interfaces/Time``, lockstep only): samples stamped
  before this time are final in the plan; the lockstep plant runs up to there.
- ``daq/raw`` carries a third channel ``hub_torque_n_m``: the torque the driver applied from
  that sample on [N m]; ``sensors/joint_states`` passes it on in ``effort[0]``.
- ``driver/plan_events`` (``diagnostic_msgs/DiagnosticArray``, one per revision the driver
  received): ``first_sample``, ``arrival_sample`` (the next sample to execute when it
  arrived), ``late_samples``, ``refused`` (the reason, or null).
- ``driver/state`` (``diagnostic_msgs/DiagnosticArray``, on every change): ``state``
  (``idle``, ``armed``, ``executing``), ``arming_id``, ``ended`` (why the last arming ended:
  ``completed``, ``stopped``, ``expired``, ``hard_limit``), ``hard_limit`` (the last trip),
  the arming and plan counters.
- ``estimate``, ``estimate/diagnostics``, ``controller/status``, ``diagnostics``
  (``diagnostic_msgs/DiagnosticArray``): one ``DiagnosticStatus`` whose ``values`` hold
  JSON-encoded values (floats by ``repr``, so they round-trip exactly; ``null`` for None).

Every sample message is stamped with its sample time ``t_start + k / sample_rate_hz``.

The messages are built and read directly as CDR bytes (``*_cdr`` functions), the format
rmw_fastrtps puts on the wire (XCDR1 with its alignment rules): an rclpy message object costs
15-25 us to build and serialize or to deserialize, the CDR path 2-6 us, which is some 15 % of
the graph's CPU per sample on a two-core machine. The tests check these bytes against
``rclpy.serialization`` both ways. A reader raises ``ValueError`` on bytes that are not plain
CDR; the node side then falls back on rclpy (:mod:`adl_slew.nodes.conversions`).
"""
from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from adl_slew.core import dl
from adl_slew.core.estimators import FrequencyEstimate
from adl_slew.core.maneuver import WindowResult
from adl_slew.core.params import TestbedConfig
from adl_slew.core.plan import TorquePlan

#: Node (and executable) names.
PLANT = 'plant_sim'
SENSORS = 'sensor_publisher'
ESTIMATOR = 'etfe_estimator'
CONTROLLER = 'adl_controller'
RECORDER = 'recorder'
NODES = (PLANT, SENSORS, ESTIMATOR, CONTROLLER)

NS_PER_S = 1_000_000_000
NAN = float('nan')


# ----------------------------------------------------------------------------- QoS
@dataclass(frozen=True)
class Qos:
    """A QoS profile as plain data (KEEP_LAST history).

    Attributes
    ----------
    reliable : bool
        Reliable (else best effort).
    transient_local : bool
        Transient local durability (else volatile).
    depth : int
        History depth [messages].
    """

    reliable: bool
    transient_local: bool
    depth: int


STREAM_DEPTH = 4000
#: History of a reader of a latched topic: one sample per writer is kept by each writer, and
#: several writers (``diagnostics``) or quick successive values (``estimate``) must all fit.
LATCHED_READER_DEPTH = 100
QOS = {'stream': Qos(True, False, STREAM_DEPTH), 'latched': Qos(True, True, 1),
       'events': Qos(True, True, 10),
       'clock': Qos(False, False, 1), 'plan': Qos(True, False, 100)}


# ----------------------------------------------------------------------------- topics
#: Joint and channel names used in the JointState messages.
HUB_JOINT = 'hub_joint'
BEAM_ROOT_JOINT = 'beam_root_joint'
ENCODER_CHANNEL = 'hub_encoder_counts'
GAUGE_CHANNEL = 'root_gauge_v'
TORQUE_CHANNEL = 'hub_torque_n_m'
DAQ_NAMES = (ENCODER_CHANNEL, GAUGE_CHANNEL, TORQUE_CHANNEL)
JOINT_NAMES = (HUB_JOINT, BEAM_ROOT_JOINT)
#: frame_id of the torque command (the hub frame, z along the slew axis, REP 103).
HUB_FRAME = 'hub'
#: ``diagnostic_msgs/DiagnosticStatus`` levels.
LEVEL_OK, LEVEL_WARN, LEVEL_ERROR = 0, 1, 2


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
    lockstep_only : bool
        Whether it exists only in lockstep mode.
    """

    name: str
    type_name: str
    qos: str
    publishers: tuple
    subscribers: tuple
    recorded: bool = True
    lockstep_only: bool = False

    @property
    def qos_profile(self) -> Qos:
        """The publisher's QoS."""
        return QOS[self.qos]

    def resolved(self, namespace: str = '/') -> str:
        """The topic's full name in ``namespace`` (as a recording names it)."""
        if self.name.startswith('/'):
            return self.name
        return namespace.rstrip('/') + '/' + self.name


JOINT_STATE = 'sensor_msgs/msg/JointState'
JOINT_TRAJECTORY = 'trajectory_msgs/msg/JointTrajectory'
TIME = 'builtin_interfaces/msg/Time'
DIAGNOSTIC_ARRAY = 'diagnostic_msgs/msg/DiagnosticArray'

DAQ_RAW = Topic('daq/raw', JOINT_STATE, 'stream', (PLANT,), (SENSORS,))
GROUND_TRUTH = Topic('ground_truth/joint_states', JOINT_STATE, 'stream', (PLANT,), ())
MEASUREMENT = Topic('sensors/joint_states', JOINT_STATE, 'stream', (SENSORS,),
                    (ESTIMATOR, CONTROLLER))
#: Plans are few and each one counts: reliable, deep enough for every revision of a run.
TORQUE_PLAN = Topic('torque_plan', JOINT_TRAJECTORY, 'plan', (CONTROLLER,), (PLANT,))
FINAL_UNTIL = Topic('torque_plan/final_until', TIME, 'stream', (CONTROLLER,), (PLANT,),
                    lockstep_only=True)
PLAN_EVENTS = Topic('driver/plan_events', DIAGNOSTIC_ARRAY, 'plan', (PLANT,), ())
DRIVER_STATE = Topic('driver/state', DIAGNOSTIC_ARRAY, 'events', (PLANT,), (CONTROLLER,))
ESTIMATE = Topic('estimate', DIAGNOSTIC_ARRAY, 'events', (ESTIMATOR,), (CONTROLLER,))
ESTIMATE_DIAGNOSTICS = Topic('estimate/diagnostics', DIAGNOSTIC_ARRAY, 'events',
                             (ESTIMATOR,), ())
STATUS = Topic('controller/status', DIAGNOSTIC_ARRAY, 'events', (CONTROLLER,), (ESTIMATOR,))
DIAGNOSTICS = Topic('diagnostics', DIAGNOSTIC_ARRAY, 'latched', NODES + (RECORDER,), ())
CLOCK_TOPIC = Topic('/clock', 'rosgraph_msgs/msg/Clock', 'clock', (PLANT,), (),
                    recorded=False)

TOPICS = (DAQ_RAW, GROUND_TRUTH, MEASUREMENT, TORQUE_PLAN, FINAL_UNTIL, PLAN_EVENTS,
          DRIVER_STATE, ESTIMATE,
          ESTIMATE_DIAGNOSTICS, STATUS, DIAGNOSTICS, CLOCK_TOPIC)
RECORDED = tuple(t for t in TOPICS if t.recorded)

#: The controller's services (std_srvs/srv/Trigger), node-private: start one maneuver (it
#: arms the driver), abort the maneuver under way (it stops the driver).
START_SERVICE = 'start'
ABORT_SERVICE = 'abort'
#: The driver's services (std_srvs/srv/Trigger), relative names (the controller does not need
#: to know the driver's node name): arm for one maneuver (the reply's message is JSON with the
#: arming id every plan must carry in ``header.frame_id``, the next sample and its stamp, the
#: encoder reading and the hard limits); zero the torque at once and end the arming.
ARM_SERVICE = 'driver/arm'
STOP_SERVICE = 'driver/stop'

#: Keys of the per-node readiness diagnostics (values: matched endpoint counts).
PUBLISHER_KEY = 'publisher '
SUBSCRIPTION_KEY = 'subscription '


def expected_matches(nodes, recording: bool, lockstep: bool = True) -> dict:
    """Matched endpoint counts each node must report before a maneuver can start.

    Parameters
    ----------
    nodes : iterable of str
        The testbed nodes that run (a subset of :data:`NODES`).
    recording : bool
        Whether the recorder runs (it subscribes to every recorded topic).
    lockstep : bool
        Whether the graph runs in lockstep (else the lockstep-only topics are left out).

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
        if entry in (DIAGNOSTICS, CLOCK_TOPIC) or (entry.lockstep_only and not lockstep):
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


# ----------------------------------------------------------------------------- time
def sample_time_ns(start_ns: int, k: int, sample_rate_hz: float) -> int:
    """Stamp of sample ``k`` of a stream that started at ``start_ns`` [ns]."""
    return int(start_ns) + int(round(k * NS_PER_S / sample_rate_hz))


def sample_index(stamp_ns: int, start_ns: int, sample_rate_hz: float) -> int:
    """Index of the sample stamped ``stamp_ns`` in a stream that started at ``start_ns``."""
    return int(round((stamp_ns - start_ns) * sample_rate_hz / NS_PER_S))


# ----------------------------------------------------------------------------- field values
def _channels(names, values, what: str) -> dict:
    if len(names) != len(values):
        raise ValueError(f'{what}: {len(values)} values for {len(names)} names')
    return dict(zip(names, values))


def daq_channels(names, position) -> tuple[int, float, float]:
    """(encoder counts, bridge voltage [V], applied torque [N m]) from the names and
    positions of ``daq/raw``; the torque is NaN when the DAQ does not report it.

    Raises
    ------
    ValueError
        If a channel is missing or the encoder reading is not an integer.
    """
    values = _channels(names, position, 'daq/raw position')
    try:
        counts_f, volts = values[ENCODER_CHANNEL], values[GAUGE_CHANNEL]
    except KeyError as exc:
        raise ValueError(f'daq/raw: channel {exc.args[0]!r} missing; got names '
                         f'{list(names)}') from None
    if not (math.isfinite(counts_f) and counts_f == int(counts_f)):
        raise ValueError(f'daq/raw: {ENCODER_CHANNEL} = {counts_f!r} is not an integer count')
    return int(counts_f), float(volts), float(values.get(TORQUE_CHANNEL, NAN))


def joint_values(names, position, velocity, effort) -> tuple[float, float, float, float]:
    """(hub angle [rad], hub rate [rad/s], root moment [N m], hub torque [N m]).

    Raises
    ------
    ValueError
        If the joints or their fields are missing.
    """
    names = list(names)
    try:
        hub, root = names.index(HUB_JOINT), names.index(BEAM_ROOT_JOINT)
    except ValueError:
        raise ValueError(f'joint_states: need joints {HUB_JOINT!r} and '
                         f'{BEAM_ROOT_JOINT!r}; got {names}') from None
    if not (len(position) == len(velocity) == len(effort) == len(names)):
        raise ValueError('joint_states: position, velocity and effort must each have one '
                         f'value per name ({len(names)})')
    return (float(position[hub]), float(velocity[hub]), float(effort[root]),
            float(effort[hub]))


def plain(value: Any) -> Any:
    """JSON-ready copy: numpy arrays and scalars to lists and Python numbers."""
    if isinstance(value, np.ndarray):
        return [plain(v) for v in value.tolist()]
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, complex):
        return [value.real, value.imag]
    return value


def encode_values(values: Mapping[str, Any]) -> list[tuple[str, str]]:
    """The (key, JSON text) pairs of a status's ``values``."""
    return [(str(k), json.dumps(plain(v))) for k, v in values.items()]


def decode_values(pairs) -> dict:
    """The values of (key, JSON text) pairs (inverse of :func:`encode_values`)."""
    return {k: json.loads(v) for k, v in pairs}


def estimate_values(estimate: FrequencyEstimate) -> dict:
    """The scalar fields of an estimate (its diagnostics go to ``estimate/diagnostics``)."""
    return {'estimator': estimate.estimator, 'omega_1_rad_s': float(estimate.omega_1_rad_s),
            'omega_2_rad_s': float(estimate.omega_2_rad_s),
            'static_gain_n_m_per_n_m': (None if estimate.static_gain_n_m_per_n_m is None
                                        else float(estimate.static_gain_n_m_per_n_m)),
            'n_samples': int(estimate.n_samples)}


def estimate_from_values(values: Mapping[str, Any]) -> FrequencyEstimate:
    """Rebuild the :class:`FrequencyEstimate` of an ``estimate`` message (no diagnostics)."""
    return FrequencyEstimate(values['estimator'], float(values['omega_1_rad_s']),
                             float(values['omega_2_rad_s']),
                             values['static_gain_n_m_per_n_m'], int(values['n_samples']))


def estimate_message(start_ns: int, done: WindowResult, k_star: int, cfg: TestbedConfig
                     ) -> tuple[dict, dict]:
    """The values of the ``estimate`` and ``estimate/diagnostics`` messages of one window.

    ``estimate`` holds the window (``maneuver_start_ns``, ``window``, ``n_samples``,
    ``t_star_s``, ``estimator``), the estimate's scalars (:func:`estimate_values`), DL by
    eq (11) and the compute time, or only the window when the estimator failed;
    ``estimate/diagnostics`` the window and the estimator's own diagnostics (None on failure).
    """
    dt = cfg.maneuver.dt_s
    common = {'maneuver_start_ns': start_ns, 'window': done.window,
              'n_samples': done.n_samples, 't_star_s': k_star * dt,
              'estimator': cfg.estimator.name}
    if done.estimate is None:
        return common, None
    values = dict(common)
    values.update(estimate_values(done.estimate))
    values['dl_ratio'] = dl.dl_from_t_star(done.estimate.omega_1_rad_s, k_star * dt,
                                           cfg.controller.trigger_fraction)
    values['compute_time_s'] = done.compute_time_s
    details = dict(common)
    details.update(done.estimate.diagnostics)
    return values, details


# ----------------------------------------------------------------------------- raw CDR
_CDR_LE = b'\x00\x01\x00\x00'
_STAMP = struct.Struct('<iI')


class _CdrWriter:
    """Little-endian XCDR1 writer; offsets are relative to the end of the 4-byte header."""

    def __init__(self):
        self.parts = [_CDR_LE]
        self.size = 0

    def _align(self, n: int) -> None:
        pad = -self.size % n
        if pad:
            self.parts.append(b'\x00' * pad)
            self.size += pad

    def put(self, data: bytes, align: int = 1) -> None:
        self._align(align)
        self.parts.append(data)
        self.size += len(data)

    def time(self, ns: int) -> None:
        self.put(struct.pack('<iI', ns // NS_PER_S, ns % NS_PER_S), 4)

    def octet(self, value: int) -> None:
        self.put(struct.pack('<B', value))

    def string(self, text: str) -> None:
        data = text.encode() + b'\x00'
        self.put(struct.pack('<I', len(data)) + data, 4)

    def strings(self, texts) -> None:
        self.put(struct.pack('<I', len(texts)), 4)
        for text in texts:
            self.string(text)

    def doubles(self, values) -> None:
        self.put(struct.pack('<I', len(values)), 4)
        if values:
            self.put(struct.pack(f'<{len(values)}d', *values), 8)

    def bytes(self) -> bytes:
        return b''.join(self.parts)


class _CdrReader:
    """Reads what :class:`_CdrWriter` writes (either byte order)."""

    def __init__(self, data: bytes):
        if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
            raise ValueError('not plain CDR')
        self.data = memoryview(data)[4:]
        self.order = '<' if data[1] == 1 else '>'
        self.pos = 0

    def take(self, fmt: str, size: int, align: int) -> tuple:
        self.pos += -self.pos % align
        values = struct.unpack_from(self.order + fmt, self.data, self.pos)
        self.pos += size
        return values

    def time(self) -> int:
        sec, nanosec = self.take('iI', 8, 4)
        return sec * NS_PER_S + nanosec

    def octet(self) -> int:
        return self.take('B', 1, 1)[0]

    def string(self) -> str:
        (n,) = self.take('I', 4, 4)
        if n < 1 or self.pos + n > len(self.data):
            raise ValueError('bad CDR string length')
        text = bytes(self.data[self.pos:self.pos + n - 1]).decode()
        self.pos += n
        return text

    def count(self) -> int:
        (n,) = self.take('I', 4, 4)
        if n > len(self.data):
            raise ValueError('bad CDR sequence length')
        return n

    def strings(self) -> list:
        return [self.string() for _ in range(self.count())]

    def doubles(self) -> tuple:
        n = self.count()
        return self.take(f'{n}d', 8 * n, 8) if n else ()


def _reading(what: str):
    """Decorator: any malformed input becomes ``ValueError`` naming the message type."""
    def wrap(func):
        def read(data: bytes):
            try:
                return func(_CdrReader(data))
            except (ValueError, struct.error, IndexError) as exc:
                raise ValueError(f'{what}: malformed CDR ({exc})') from None
        read.__doc__, read.__name__ = func.__doc__, func.__name__
        return read
    return wrap


def header_stamp_ns(cdr: bytes) -> int | None:
    """The ``header.stamp`` of a CDR message whose first field is a ``std_msgs/Header``."""
    if len(cdr) < 12:
        return None
    little = cdr[1] & 1
    sec, nanosec = struct.unpack_from('<iI' if little else '>iI', cdr, 4)
    return sec * NS_PER_S + nanosec


def joint_state_cdr(stamp_ns: int, names, position, velocity=(), effort=(),
                    frame_id: str = '') -> bytes:
    """A ``sensor_msgs/JointState`` as CDR bytes."""
    w = _CdrWriter()
    w.time(int(stamp_ns))
    w.string(frame_id)
    w.strings(names)
    w.doubles(position)
    w.doubles(velocity)
    w.doubles(effort)
    return w.bytes()


@_reading('sensor_msgs/msg/JointState')
def read_joint_state_cdr(r: _CdrReader) -> tuple:
    """(stamp [ns], names, position, velocity, effort) of a CDR ``sensor_msgs/JointState``."""
    stamp = r.time()
    r.string()
    return stamp, r.strings(), r.doubles(), r.doubles(), r.doubles()


class JointStateLayout:
    """A ``sensor_msgs/JointState`` whose frame, names and field lengths are fixed.

    Its CDR bytes are then a template in which only the stamp and the doubles change: the
    1 kHz streams are encoded by filling the template and decoded by checking its constant
    bytes and unpacking the numbers in one call each (a few microseconds instead of a
    general CDR walk). Any other layout of the same message (another driver's names, order
    or frame) is not matched, and its readers fall back to the general path.

    Parameters
    ----------
    names : sequence of str
        Joint (or channel) names.
    lengths : tuple of int
        Lengths of ``position``, ``velocity`` and ``effort``.
    frame_id : str
        ``header.frame_id``.
    """

    def __init__(self, names, lengths: tuple[int, int, int], frame_id: str = ''):
        w = _CdrWriter()
        w.time(0)
        w.string(frame_id)
        w.strings(names)
        # Offsets below count the 4-byte encapsulation header.
        self._fields = []
        for n in lengths:
            w.put(struct.pack('<I', n), 4)
            if n:
                w._align(8)
                self._fields.append((4 + w.size, struct.Struct(f'<{n}d')))
                w.put(b'\x00' * (8 * n))
            else:
                self._fields.append((None, None))
        self.template = w.bytes()
        self.lengths = tuple(lengths)
        # The bytes that never change: everything but the stamp and the doubles.
        constant, start = [], 12
        for offset, fmt in self._fields:
            if offset is not None:
                constant.append((start, offset))
                start = offset + fmt.size
        constant.append((start, len(self.template)))
        self._constant = [(a, b, self.template[a:b]) for a, b in constant if b > a]

    def encode(self, stamp_ns: int, *fields) -> bytes:
        """CDR bytes for ``stamp_ns`` and the ``position``, ``velocity``, ``effort`` values."""
        out = bytearray(self.template)
        _STAMP.pack_into(out, 4, stamp_ns // NS_PER_S, stamp_ns % NS_PER_S)
        for (offset, fmt), values in zip(self._fields, fields):
            if offset is not None:
                fmt.pack_into(out, offset, *values)
        return bytes(out)

    def decode(self, data: bytes) -> tuple | None:
        """``(stamp [ns], position, velocity, effort)`` of bytes in this layout, else None."""
        if len(data) != len(self.template) or data[:4] != _CDR_LE:
            return None
        for a, b, same in self._constant:
            if data[a:b] != same:
                return None
        sec, nanosec = _STAMP.unpack_from(data, 4)
        return (sec * NS_PER_S + nanosec,) + tuple(
            () if offset is None else fmt.unpack_from(data, offset)
            for offset, fmt in self._fields)


def daq_values(message: tuple) -> tuple:
    """(stamp [ns], encoder counts, bridge voltage [V], applied torque [N m]) of a read
    ``daq/raw`` message."""
    stamp, names, position, _, _ = message
    return (stamp,) + daq_channels(names, position)


def read_daq_raw_cdr(data: bytes) -> tuple:
    """(stamp [ns], encoder counts, bridge voltage [V], applied torque [N m]) of a CDR
    ``daq/raw`` message."""
    fast = DAQ_LAYOUT.decode(data)
    if fast is None:
        return daq_values(read_joint_state_cdr(data))
    return (fast[0],) + daq_channels(DAQ_NAMES, fast[1])


def joint_state_values_cdr(stamp_ns: int, angle_rad: float, rate_rad_s: float,
                           root_moment_n_m: float, hub_torque_n_m: float = NAN) -> bytes:
    """Hub angle [rad] and rate [rad/s], root moment [N m] and, ground truth only, the
    applied torque [N m] (else NaN) as a CDR ``sensor_msgs/JointState``."""
    return JOINT_LAYOUT.encode(int(stamp_ns), (float(angle_rad), NAN), (float(rate_rad_s), NAN),
                               (float(hub_torque_n_m), float(root_moment_n_m)))


def joint_state_values(message: tuple) -> tuple:
    """(stamp [ns], angle [rad], rate [rad/s], root moment [N m], hub torque [N m]) of a read
    ``sensor_msgs/JointState``."""
    stamp, names, position, velocity, effort = message
    return (stamp,) + joint_values(names, position, velocity, effort)


def read_joint_state_values_cdr(data: bytes) -> tuple:
    """(stamp [ns], angle [rad], rate [rad/s], root moment [N m], hub torque [N m])."""
    fast = JOINT_LAYOUT.decode(data)
    if fast is None:
        return joint_state_values(read_joint_state_cdr(data))
    stamp, position, velocity, effort = fast
    return stamp, position[0], velocity[0], effort[1], effort[0]


def diagnostic_array_cdr(stamp_ns: int, name: str, values: Mapping[str, Any],
                         level: int = LEVEL_OK, message: str = '',
                         hardware_id: str = 'adl_slew') -> bytes:
    """One ``DiagnosticStatus`` in a stamped ``diagnostic_msgs/DiagnosticArray``, each value
    JSON-encoded, as CDR bytes."""
    w = _CdrWriter()
    w.time(int(stamp_ns))
    w.string('')
    w.put(struct.pack('<I', 1), 4)
    w.octet(int(level))
    w.string(name)
    w.string(message)
    w.string(hardware_id)
    pairs = encode_values(values)
    w.put(struct.pack('<I', len(pairs)), 4)
    for key, text in pairs:
        w.string(key)
        w.string(text)
    return w.bytes()


@_reading('diagnostic_msgs/msg/DiagnosticArray')
def read_diagnostic_array_cdr(r: _CdrReader) -> tuple:
    """(stamp [ns], [(level, name, message, hardware_id, {key: value}), ...]) of a CDR
    ``diagnostic_msgs/DiagnosticArray`` whose values are JSON (as the testbed writes them)."""
    stamp = r.time()
    r.string()
    statuses = []
    for _ in range(r.count()):
        level, name, message, hardware_id = r.octet(), r.string(), r.string(), r.string()
        pairs = [(r.string(), r.string()) for _ in range(r.count())]
        try:
            values = decode_values(pairs)
        except json.JSONDecodeError as exc:
            raise ValueError(f'diagnostic value is not JSON ({exc})') from None
        statuses.append((level, name, message, hardware_id, values))
    return stamp, statuses


def daq_raw_cdr(stamp_ns: int, encoder_counts: int, gauge_v: float,
                hub_torque_n_m: float) -> bytes:
    """What a DAQ driver publishes on ``daq/raw`` for one sample, as CDR bytes: the encoder,
    the bridge voltage and the torque the driver applied from this sample on."""
    return DAQ_LAYOUT.encode(int(stamp_ns), (float(encoder_counts), float(gauge_v),
                                             float(hub_torque_n_m)))


#: The layouts this package publishes (:class:`JointStateLayout`).
DAQ_LAYOUT = JointStateLayout(DAQ_NAMES, (len(DAQ_NAMES), 0, 0))
JOINT_LAYOUT = JointStateLayout(JOINT_NAMES, (2, 2, 2))


def time_cdr(stamp_ns: int) -> bytes:
    """A ``builtin_interfaces/Time`` as CDR bytes."""
    w = _CdrWriter()
    w.time(int(stamp_ns))
    return w.bytes()


@_reading('builtin_interfaces/msg/Time')
def read_time_cdr(r: _CdrReader) -> int:
    """Nanoseconds of a CDR ``builtin_interfaces/Time``."""
    return r.time()


def plan_cdr(origin_ns: int, plan, sample_rate_hz: float, arming_id: str = '') -> bytes:
    """A torque plan (``adl_slew.core.plan.TorquePlan``, samples from the maneuver start) as a
    CDR ``trajectory_msgs/JointTrajectory`` stamped at ``origin_ns`` (sample 0), carrying the
    driver's ``arming_id`` in ``header.frame_id``."""
    w = _CdrWriter()
    w.time(int(origin_ns))
    w.string(arming_id)
    w.strings([HUB_JOINT])
    w.put(struct.pack('<I', len(plan.samples)), 4)
    for k, torque in zip(plan.samples, plan.torque_n_m):
        for _ in range(3):
            w.doubles(())
        w.doubles((float(torque),))
        w.time(sample_time_ns(0, k, sample_rate_hz))
    return w.bytes()


@_reading('trajectory_msgs/msg/JointTrajectory')
def read_plan_cdr(r: _CdrReader) -> tuple:
    """(stamp [ns], frame_id, joint names, [(time_from_start [ns], effort), ...]) of a CDR
    ``trajectory_msgs/JointTrajectory``; ``effort`` is the point's effort tuple."""
    stamp = r.time()
    frame = r.string()
    names = r.strings()
    points = []
    for _ in range(r.count()):
        r.doubles()
        r.doubles()
        r.doubles()
        effort = r.doubles()
        sec, nanosec = r.take('iI', 8, 4)
        points.append((sec * NS_PER_S + nanosec, effort))
    return stamp, frame, names, points


def plan_from_message(message: tuple, driver_origin_ns: int, sample_rate_hz: float):
    """The ``TorquePlan`` (samples of the driver's own grid from ``driver_origin_ns``) of a
    read ``torque_plan`` message.

    Raises
    ------
    ValueError
        If the message is not a plan for ``hub_joint`` with one effort per point, or a point
        is not on the sample grid.
    """
    stamp, _, names, points = message
    if list(names) != [HUB_JOINT]:
        raise ValueError(f'torque_plan: joint_names = {list(names)}; allowed [{HUB_JOINT!r}]')
    if not points:
        raise ValueError('torque_plan: no point; a plan needs at least one')
    samples, torques = [], []
    for i, (offset_ns, effort) in enumerate(points):
        if len(effort) != 1:
            raise ValueError(f'torque_plan point {i}: {len(effort)} efforts; allowed 1')
        exact = (stamp + offset_ns - driver_origin_ns) * sample_rate_hz / NS_PER_S
        k = int(round(exact))
        if abs(exact - k) > 1e-3:
            raise ValueError(f'torque_plan point {i}: time {(stamp + offset_ns) / 1e9:.9f} s '
                             'is not on the sample grid')
        samples.append(k)
        torques.append(float(effort[0]))
    return TorquePlan(tuple(samples), tuple(torques))
