"""Conversions between rclpy message objects and the contract's values.

The field layouts and their CDR bytes are in :mod:`adl_slew.contract` (ROS-free); this module
adds what needs rclpy: ``builtin_interfaces/Time`` and ``DiagnosticArray`` objects, and reading
bytes that are not plain CDR (another encoding on the wire) through ``rclpy.serialization``.
"""
from __future__ import annotations

from typing import Any, Mapping

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from adl_slew import contract
from adl_slew.contract import NS_PER_S


# ----------------------------------------------------------------------------- time
def to_time(ns: int) -> Time:
    """``builtin_interfaces/Time`` from integer nanoseconds."""
    ns = int(ns)
    return Time(sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)


def to_ns(stamp: Time) -> int:
    """Integer nanoseconds of a ``builtin_interfaces/Time``."""
    return stamp.sec * NS_PER_S + stamp.nanosec


# ----------------------------------------------------------------------------- raw bytes
def deserialize(data: bytes, msg_type):
    """``rclpy.serialization.deserialize_message``, raising ``ValueError`` (as the contract's
    readers do) on bytes it cannot read: rclpy raises its ``RMWError``, which the nodes'
    handlers of bad input would not catch."""
    try:
        return deserialize_message(bytes(data), msg_type)
    except RuntimeError as exc:
        raise ValueError(f'{msg_type.__name__}: cannot be read ({exc})') from None


def read_joint_state_cdr(data: bytes) -> tuple:
    """(stamp [ns], names, position, velocity, effort) of a ``sensor_msgs/JointState``."""
    try:
        return contract.read_joint_state_cdr(data)
    except ValueError:
        msg = deserialize(data, JointState)
        return (to_ns(msg.header.stamp), list(msg.name), tuple(msg.position),
                tuple(msg.velocity), tuple(msg.effort))


def read_plan_cdr(data: bytes) -> tuple:
    """(stamp [ns], frame_id, joint names, [(time_from_start [ns], effort), ...]) of a
    ``trajectory_msgs/JointTrajectory`` (see :func:`adl_slew.contract.read_plan_cdr`)."""
    try:
        return contract.read_plan_cdr(data)
    except ValueError:
        msg = deserialize(data, JointTrajectory)
        return (to_ns(msg.header.stamp), msg.header.frame_id, list(msg.joint_names),
                [(to_ns(p.time_from_start), tuple(p.effort)) for p in msg.points])


def read_time_cdr(data: bytes) -> int:
    """Nanoseconds of a ``builtin_interfaces/Time``."""
    try:
        return contract.read_time_cdr(data)
    except ValueError:
        return to_ns(deserialize(data, Time))


def read_daq_raw_cdr(data: bytes) -> tuple:
    """(stamp [ns], encoder counts, bridge voltage [V], applied torque [N m]) of a
    ``daq/raw`` message (the contract's reader, then rclpy's for another CDR flavour)."""
    try:
        return contract.read_daq_raw_cdr(data)
    except ValueError:
        return contract.daq_values(read_joint_state_cdr(data))


def read_joint_state_values_cdr(data: bytes) -> tuple:
    """(stamp [ns], angle [rad], rate [rad/s], root moment [N m], hub torque [N m])."""
    try:
        return contract.read_joint_state_values_cdr(data)
    except ValueError:
        return contract.joint_state_values(read_joint_state_cdr(data))


# ----------------------------------------------------------------------------- key/values
def diagnostic_array(stamp_ns: int, name: str, values: Mapping[str, Any],
                     level: bytes = DiagnosticStatus.OK, message: str = '',
                     hardware_id: str = 'adl_slew') -> DiagnosticArray:
    """One ``DiagnosticStatus`` in a stamped array; each value JSON-encoded."""
    msg = DiagnosticArray()
    msg.header.stamp = to_time(stamp_ns)
    status = DiagnosticStatus(level=level, name=name, message=message,
                              hardware_id=hardware_id)
    status.values = [KeyValue(key=key, value=text)
                     for key, text in contract.encode_values(values)]
    msg.status = [status]
    return msg


def diagnostic_values(msg: DiagnosticArray, index: int = 0) -> dict:
    """The decoded ``values`` of status ``index`` of a :func:`diagnostic_array` message.

    Raises
    ------
    ValueError
        If the message has no such status or a value is not JSON (any other publisher's).
    """
    if len(msg.status) <= index:
        raise ValueError(f'diagnostic array: no status {index} (it has {len(msg.status)})')
    try:
        return contract.decode_values((kv.key, kv.value) for kv in msg.status[index].values)
    except RecursionError:
        raise ValueError('diagnostic value: JSON nested too deeply') from None
