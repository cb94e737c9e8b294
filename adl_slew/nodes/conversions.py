"""Every conversion between ROS messages and core types, in one place (see the contract).

Field mapping (documented in ``docs/topic_contract.md``):

- ``daq/raw`` (``sensor_msgs/JointState``, raw DAQ channels, not joints): ``name`` =
  ``[hub_encoder_counts, root_gauge_v]``, ``position`` = [encoder reading [counts] (an
  integer held exactly in a float64), bridge voltage at the ADC output [V]]; velocity and
  effort empty.
- ``sensors/joint_states`` and ``ground_truth/joint_states`` (``sensor_msgs/JointState``):
  ``name`` = ``[hub_joint, beam_root_joint]``; ``position[0]`` hub angle [rad],
  ``velocity[0]`` hub rate [rad/s], ``effort[1]`` root bending moment [N m] (the moment the
  hub applies to the beam root, positive about +z); ``effort[0]`` is the torque applied by the
  motor [N m] in the ground truth and NaN in the measurement (not measured); the beam root
  has no position or velocity of its own (NaN), as ros2_control's joint_state_broadcaster
  fills interfaces that do not exist.
- ``torque_command`` (``geometry_msgs/WrenchStamped``): ``wrench.torque.z`` [N m] about the
  slew axis, frame ``hub``; ``header.stamp`` is the time of the sample it is meant for.
- ``estimate``, ``estimate/diagnostics``, ``controller/status``, ``diagnostics``
  (``diagnostic_msgs/DiagnosticArray``): one ``DiagnosticStatus`` whose ``values`` hold
  JSON-encoded values (floats by ``repr``, so they round-trip exactly; ``null`` for None).

Every sample message is stamped with its sample time ``t_start + k / sample_rate_hz``.

The 1 kHz messages are built and read directly as CDR bytes (``*_cdr`` functions), the
format rmw_fastrtps puts on the wire (XCDR1 with its alignment rules), and published and
taken raw: an rclpy message object costs 15-25 us to build and serialize or to deserialize,
the CDR path 2-6 us, which is some 15 % of the graph's CPU per sample on this two-core
machine. The tests check these bytes against ``rclpy.serialization`` both ways; input in any
other encoding is read through rclpy.
"""
from __future__ import annotations

import json
import math
import struct
from typing import Any, Mapping

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState

from adl_slew.core.estimators import FrequencyEstimate
from adl_slew.core.params import SensorParams

from . import contract

NAN = float('nan')
NS_PER_S = 1_000_000_000


# ----------------------------------------------------------------------------- time
def to_time(ns: int) -> Time:
    """``builtin_interfaces/Time`` from integer nanoseconds."""
    ns = int(ns)
    return Time(sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)


def to_ns(stamp: Time) -> int:
    """Integer nanoseconds of a ``builtin_interfaces/Time``."""
    return stamp.sec * NS_PER_S + stamp.nanosec


def sample_time_ns(start_ns: int, k: int, sample_rate_hz: float) -> int:
    """Stamp of sample ``k`` of a stream that started at ``start_ns`` [ns]."""
    return int(start_ns) + int(round(k * NS_PER_S / sample_rate_hz))


def sample_index(stamp_ns: int, start_ns: int, sample_rate_hz: float) -> int:
    """Index of the sample stamped ``stamp_ns`` in a stream that started at ``start_ns``."""
    return int(round((stamp_ns - start_ns) * sample_rate_hz / NS_PER_S))


# ----------------------------------------------------------------------------- DAQ
def daq_channels(names, position) -> tuple[int, float]:
    """(encoder counts, bridge voltage [V]) from the names and positions of ``daq/raw``.

    Raises
    ------
    ValueError
        If a channel is missing or the encoder reading is not an integer.
    """
    values = _channels(names, position, 'daq/raw position')
    try:
        counts_f, volts = values[contract.ENCODER_CHANNEL], values[contract.GAUGE_CHANNEL]
    except KeyError as exc:
        raise ValueError(f'daq/raw: channel {exc.args[0]!r} missing; got names '
                         f'{list(names)}') from None
    if not (math.isfinite(counts_f) and counts_f == int(counts_f)):
        raise ValueError(f'daq/raw: {contract.ENCODER_CHANNEL} = {counts_f!r} is not an '
                         'integer count')
    return int(counts_f), float(volts)


def adc_code(gauge_v: float, sensors: SensorParams) -> int:
    """The ADC code a quantised bridge voltage stands for (inverse of the DAQ's coding).

    The DAQ publishes ``adc_min_v + code * lsb``; rounding recovers the code exactly as long
    as the float error is below half an LSB, i.e. for any practical ADC.
    """
    lsb = (sensors.adc_max_v - sensors.adc_min_v) / 2 ** sensors.adc_bits
    code = int(round((gauge_v - sensors.adc_min_v) / lsb))
    return min(max(code, 0), 2 ** sensors.adc_bits - 1)


# ----------------------------------------------------------------------------- joints
def joint_values(names, position, velocity, effort) -> tuple[float, float, float, float]:
    """(hub angle [rad], hub rate [rad/s], root moment [N m], hub torque [N m]).

    Raises
    ------
    ValueError
        If the joints or their fields are missing.
    """
    names = list(names)
    try:
        hub, root = names.index(contract.HUB_JOINT), names.index(contract.BEAM_ROOT_JOINT)
    except ValueError:
        raise ValueError(f'joint_states: need joints {contract.HUB_JOINT!r} and '
                         f'{contract.BEAM_ROOT_JOINT!r}; got {names}') from None
    if not (len(position) == len(velocity) == len(effort) == len(names)):
        raise ValueError('joint_states: position, velocity and effort must each have one '
                         f'value per name ({len(names)})')
    return (float(position[hub]), float(velocity[hub]), float(effort[root]),
            float(effort[hub]))


# ----------------------------------------------------------------------------- raw CDR
_CDR_LE = b'\x00\x01\x00\x00'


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

    def _put(self, data: bytes) -> None:
        self.parts.append(data)
        self.size += len(data)

    def time(self, ns: int) -> None:
        self._align(4)
        self._put(struct.pack('<iI', ns // NS_PER_S, ns % NS_PER_S))

    def string(self, text: str) -> None:
        data = text.encode() + b'\x00'
        self._align(4)
        self._put(struct.pack('<I', len(data)) + data)

    def strings(self, texts) -> None:
        self._align(4)
        self._put(struct.pack('<I', len(texts)))
        for text in texts:
            self.string(text)

    def doubles(self, values) -> None:
        self._align(4)
        self._put(struct.pack('<I', len(values)))
        if values:
            self._align(8)
            self._put(struct.pack(f'<{len(values)}d', *values))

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

    def _align(self, n: int) -> None:
        self.pos += -self.pos % n

    def _take(self, fmt: str, size: int, align: int) -> tuple:
        self._align(align)
        values = struct.unpack_from(self.order + fmt, self.data, self.pos)
        self.pos += size
        return values

    def time(self) -> int:
        sec, nanosec = self._take('iI', 8, 4)
        return sec * NS_PER_S + nanosec

    def string(self) -> str:
        (n,) = self._take('I', 4, 4)
        text = bytes(self.data[self.pos:self.pos + n - 1]).decode()
        self.pos += n
        return text

    def strings(self) -> list:
        (n,) = self._take('I', 4, 4)
        return [self.string() for _ in range(n)]

    def doubles(self) -> tuple:
        (n,) = self._take('I', 4, 4)
        return self._take(f'{n}d', 8 * n, 8) if n else ()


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


def read_joint_state_cdr(data: bytes) -> tuple:
    """(stamp [ns], names, position, velocity, effort) of a CDR ``sensor_msgs/JointState``."""
    try:
        r = _CdrReader(data)
        stamp = r.time()
        r.string()
        return stamp, r.strings(), r.doubles(), r.doubles(), r.doubles()
    except (ValueError, struct.error, UnicodeDecodeError):
        msg = deserialize_message(bytes(data), JointState)
        return (to_ns(msg.header.stamp), list(msg.name), tuple(msg.position),
                tuple(msg.velocity), tuple(msg.effort))


def command_cdr(stamp_ns: int, torque_n_m: float) -> bytes:
    """The torque command (``geometry_msgs/WrenchStamped``) as CDR bytes."""
    w = _CdrWriter()
    w.time(int(stamp_ns))
    w.string(contract.HUB_FRAME)
    w._align(8)
    w._put(struct.pack('<6d', 0.0, 0.0, 0.0, 0.0, 0.0, float(torque_n_m)))
    return w.bytes()


def read_command_cdr(data: bytes) -> tuple:
    """(stamp [ns], torque about z [N m]) of a CDR ``geometry_msgs/WrenchStamped``."""
    try:
        r = _CdrReader(data)
        stamp = r.time()
        r.string()
        return stamp, r._take('6d', 48, 8)[5]
    except (ValueError, struct.error, UnicodeDecodeError):
        msg = deserialize_message(bytes(data), WrenchStamped)
        return to_ns(msg.header.stamp), float(msg.wrench.torque.z)


_DAQ_NAMES = (contract.ENCODER_CHANNEL, contract.GAUGE_CHANNEL)
_JOINT_NAMES = (contract.HUB_JOINT, contract.BEAM_ROOT_JOINT)


def daq_raw_cdr(stamp_ns: int, encoder_counts: int, gauge_v: float) -> bytes:
    """What a DAQ driver publishes on ``daq/raw`` for one sample, as CDR bytes."""
    return joint_state_cdr(stamp_ns, _DAQ_NAMES, (float(encoder_counts), float(gauge_v)))


def read_daq_raw_cdr(data: bytes) -> tuple:
    """(stamp [ns], encoder counts, bridge voltage [V]) of a CDR ``daq/raw`` message."""
    stamp, names, position, _, _ = read_joint_state_cdr(data)
    return (stamp,) + daq_channels(names, position)


def joint_state_values_cdr(stamp_ns: int, angle_rad: float, rate_rad_s: float,
                           root_moment_n_m: float, hub_torque_n_m: float = NAN) -> bytes:
    """Hub angle [rad] and rate [rad/s], root moment [N m] and, ground truth only, the
    applied torque [N m] (else NaN) as a CDR ``sensor_msgs/JointState``."""
    return joint_state_cdr(stamp_ns, _JOINT_NAMES, (float(angle_rad), NAN),
                           (float(rate_rad_s), NAN), (float(hub_torque_n_m),
                                                      float(root_moment_n_m)))


def read_joint_state_values_cdr(data: bytes) -> tuple:
    """(stamp [ns], angle [rad], rate [rad/s], root moment [N m], hub torque [N m])."""
    stamp, names, position, velocity, effort = read_joint_state_cdr(data)
    return (stamp,) + joint_values(names, position, velocity, effort)


# ----------------------------------------------------------------------------- key/values
def _plain(value: Any) -> Any:
    """JSON-ready copy: numpy arrays and scalars to lists and Python numbers."""
    if isinstance(value, np.ndarray):
        return [_plain(v) for v in value.tolist()]
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, complex):
        return [value.real, value.imag]
    return value


def diagnostic_array(stamp_ns: int, name: str, values: Mapping[str, Any],
                     level: bytes = DiagnosticStatus.OK, message: str = '',
                     hardware_id: str = 'adl_slew') -> DiagnosticArray:
    """One ``DiagnosticStatus`` in a stamped array; each value JSON-encoded."""
    msg = DiagnosticArray()
    msg.header.stamp = to_time(stamp_ns)
    status = DiagnosticStatus(level=level, name=name, message=message,
                              hardware_id=hardware_id)
    status.values = [KeyValue(key=str(k), value=json.dumps(_plain(v)))
                     for k, v in values.items()]
    msg.status = [status]
    return msg


def diagnostic_values(msg: DiagnosticArray, index: int = 0) -> dict:
    """The decoded ``values`` of status ``index`` of a :func:`diagnostic_array` message."""
    return {kv.key: json.loads(kv.value) for kv in msg.status[index].values}


def _channels(names, values, what: str) -> dict:
    if len(names) != len(values):
        raise ValueError(f'{what}: {len(values)} values for {len(names)} names')
    return dict(zip(names, values))


# ----------------------------------------------------------------------------- estimate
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
