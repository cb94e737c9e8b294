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
"""
from __future__ import annotations

import json
import math
from typing import Any, Mapping

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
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
def daq_raw_msg(stamp_ns: int, encoder_counts: int, gauge_v: float) -> JointState:
    """What a DAQ driver publishes for one sample: encoder counts and bridge voltage."""
    msg = JointState()
    msg.header.stamp = to_time(stamp_ns)
    msg.name = [contract.ENCODER_CHANNEL, contract.GAUGE_CHANNEL]
    msg.position = [float(encoder_counts), float(gauge_v)]
    return msg


def daq_raw_from_msg(msg: JointState) -> tuple[int, float]:
    """(encoder counts, bridge voltage [V]) of a ``daq/raw`` message.

    Raises
    ------
    ValueError
        If a channel is missing or the encoder reading is not an integer.
    """
    values = _channels(msg.name, msg.position, 'daq/raw position')
    try:
        counts_f, volts = values[contract.ENCODER_CHANNEL], values[contract.GAUGE_CHANNEL]
    except KeyError as exc:
        raise ValueError(f'daq/raw: channel {exc.args[0]!r} missing; got names '
                         f'{list(msg.name)}') from None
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
def joint_state_msg(stamp_ns: int, angle_rad: float, rate_rad_s: float,
                    root_moment_n_m: float, hub_torque_n_m: float = NAN) -> JointState:
    """Hub angle and rate, root bending moment (and the applied torque, ground truth only)."""
    msg = JointState()
    msg.header.stamp = to_time(stamp_ns)
    msg.name = [contract.HUB_JOINT, contract.BEAM_ROOT_JOINT]
    msg.position = [float(angle_rad), NAN]
    msg.velocity = [float(rate_rad_s), NAN]
    msg.effort = [float(hub_torque_n_m), float(root_moment_n_m)]
    return msg


def joint_state_values(msg: JointState) -> tuple[float, float, float, float]:
    """(hub angle [rad], hub rate [rad/s], root moment [N m], hub torque [N m]) of a message.

    Raises
    ------
    ValueError
        If the joints or their fields are missing.
    """
    names = list(msg.name)
    try:
        hub, root = names.index(contract.HUB_JOINT), names.index(contract.BEAM_ROOT_JOINT)
    except ValueError:
        raise ValueError(f'joint_states: need joints {contract.HUB_JOINT!r} and '
                         f'{contract.BEAM_ROOT_JOINT!r}; got {names}') from None
    if not (len(msg.position) == len(msg.velocity) == len(msg.effort) == len(names)):
        raise ValueError('joint_states: position, velocity and effort must each have one '
                         f'value per name ({len(names)})')
    return (float(msg.position[hub]), float(msg.velocity[hub]), float(msg.effort[root]),
            float(msg.effort[hub]))


# ----------------------------------------------------------------------------- command
def command_msg(stamp_ns: int, torque_n_m: float) -> WrenchStamped:
    """Torque command for the sample stamped ``stamp_ns``."""
    msg = WrenchStamped()
    msg.header.stamp = to_time(stamp_ns)
    msg.header.frame_id = contract.HUB_FRAME
    msg.wrench.torque.z = float(torque_n_m)
    return msg


def command_torque(msg: WrenchStamped) -> float:
    """Commanded torque about the slew axis [N m]."""
    return float(msg.wrench.torque.z)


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
#: Keys of the ``estimate`` message that rebuild a :class:`FrequencyEstimate`.
ESTIMATE_KEYS = ('estimator', 'omega_1_rad_s', 'omega_2_rad_s', 'static_gain_n_m_per_n_m',
                 'n_samples')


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
