"""What every testbed node shares: core parameters, readiness diagnostics and ``main``.

Parameters
    Each node declares the core parameter groups it uses (``plant.beam_length_m``, ...) with a
    ``ParameterDescriptor`` built from the core dataclass itself (type from the annotation,
    description and unit from its numpydoc, allowed range from its validation), plus its own
    parameters. The values are turned into the core :class:`~adl_slew.core.params.TestbedConfig`
    by :func:`~adl_slew.core.params.config_from_dict`, so the validation and the messages are
    the core's; an on-set-parameters callback runs the same validation on live changes and
    refuses bad values with the core's message. The ranges are stated in the descriptor's
    ``additional_constraints`` and not as ``floating_point_range``: rclpy would enforce those
    itself, with its own message and edge tolerance, and most core bounds are open.

Readiness
    Each node publishes on ``diagnostics`` (latched) the number of matched endpoints of every
    publisher and subscription it owns, whenever it changes, so that a bringup can wait for the
    whole graph to be connected before starting a maneuver (DDS matching is per endpoint pair;
    seeing a node in the graph does not mean its peers have matched it). A subscription with
    more publishers matched than the topic contract names (every topic but ``diagnostics``
    has one source; ``/clock`` too, under ``use_sim_time``) is flagged there, once seen, in
    ``second_publisher``, and warned about.
"""
from __future__ import annotations

import ctypes
import dataclasses
import faulthandler
import functools
import gc
import inspect
import json
import math
import os
import re
import signal
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable

import rclpy
from rcl_interfaces.msg import ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy

from adl_slew import contract
from adl_slew.core import params as core_params
from adl_slew.core.estimators import ESTIMATORS, check_estimator
from adl_slew.core.injection import FaultParams
from adl_slew.core.params import Rule, TestbedConfig, config_from_dict, required_names

from . import conversions, ros_qos
from .gate import wait_at_gate

_PARAMETER_TYPES = {'float': ParameterType.PARAMETER_DOUBLE,
                    'int': ParameterType.PARAMETER_INTEGER,
                    'bool': ParameterType.PARAMETER_BOOL,
                    'str': ParameterType.PARAMETER_STRING}

#: Groups of :class:`TestbedConfig` and their dataclasses.
GROUPS = {f.name: type(f.default_factory()) for f in dataclasses.fields(TestbedConfig)}

#: Core parameters that may change while a node runs (they take effect at the next
#: maneuver); every other core parameter is read-only, since the plant model, the sensor
#: calibration and the sample rate are fixed when a node starts.
LIVE_GROUPS = ('controller', 'estimator')
LIVE_PARAMETERS = ('maneuver.slew_angle_deg', 'maneuver.residual_window_s')

STEADY = Clock(clock_type=ClockType.STEADY_TIME)
#: rclpy's part of a node's shutdown (after its outputs are closed) still running after this
#: long writes every thread's stack to stderr [s] ...
SHUTDOWN_TRACE_S = 5.0
#: ... and after this long the process exits on its own, with the node's exit status
#: (:func:`exit_after`): rclpy's teardown hung in 1-3 of 45 benchmark bringups and in 1 of 6
#: test-suite runs beside another, with the GIL held [s].
SHUTDOWN_EXIT_S = 6.0

#: Benchmark switches, read from the environment (``adl-slew bench`` sets them; a node started
#: with a bad value exits with status 2 and the message naming it):
#: the executor ``run`` spins (``events``, the default, or ``single``);
EXECUTOR_ENV = 'ADL_SLEW_EXECUTOR'
EXECUTORS = ('events', 'single')
#: the QoS of the 1 kHz streams in the four testbed nodes, ``RELIABILITY:DEPTH`` with
#: RELIABILITY ``reliable`` or ``best_effort`` (applied to the readers; writers stay reliable,
#: so the recorder's reliable readers still match) and DEPTH the history of both sides;
STREAM_QOS_ENV = 'ADL_SLEW_STREAM_QOS'
STREAM_RELIABILITY = {'reliable': ReliabilityPolicy.RELIABLE,
                      'best_effort': ReliabilityPolicy.BEST_EFFORT}
#: a directory where each node writes ``<node name>.json`` with ``TestbedNode.timing`` when it
#: is destroyed (per-sample timing of the plant and the controller; off when unset).
TIMING_DIR_ENV = 'ADL_SLEW_TIMING_DIR'
#: a directory where each node writes ``<node name>.prof`` (cProfile of its spin loop).
PROFILE_DIR_ENV = 'ADL_SLEW_PROFILE_DIR'


def stream_qos(text: str | None, name: str = STREAM_QOS_ENV) -> tuple | None:
    """(reliability, depth) from a ``RELIABILITY:DEPTH`` text (``None`` for none).

    Raises
    ------
    ValueError
        Naming ``name``, the value and what is allowed.
    """
    if not text:
        return None
    reliability, _, depth = text.partition(':')
    try:
        depth_value = int(depth)
    except ValueError:
        depth_value = 0
    if reliability not in STREAM_RELIABILITY or not 1 <= depth_value <= 100000:
        raise ValueError(f'{name} = {text!r} is not allowed; give RELIABILITY:DEPTH with '
                         f'RELIABILITY one of {sorted(STREAM_RELIABILITY)} and DEPTH an '
                         'integer in [1, 100000], e.g. best_effort:10')
    return STREAM_RELIABILITY[reliability], depth_value


def _profiler():
    """A running ``cProfile.Profile`` if :data:`PROFILE_DIR_ENV` is set (development aid)."""
    if not os.environ.get(PROFILE_DIR_ENV):
        return None
    import cProfile
    profile = cProfile.Profile()
    profile.enable()
    return profile


class _SigVal(ctypes.Union):
    _fields_ = [('sival_int', ctypes.c_int), ('sival_ptr', ctypes.c_void_p)]


class _SigevThread(ctypes.Structure):
    _fields_ = [('function', ctypes.c_void_p), ('attribute', ctypes.c_void_p)]


class _SigevUnion(ctypes.Union):
    _fields_ = [('pad', ctypes.c_int * 12), ('thread', _SigevThread)]


class _SigEvent(ctypes.Structure):
    """glibc's ``struct sigevent`` (64 bytes on 64-bit Linux)."""

    _fields_ = [('value', _SigVal), ('signo', ctypes.c_int), ('notify', ctypes.c_int),
                ('un', _SigevUnion)]


class _TimeSpec(ctypes.Structure):
    _fields_ = [('tv_sec', ctypes.c_long), ('tv_nsec', ctypes.c_long)]


class _ITimerSpec(ctypes.Structure):
    _fields_ = [('interval', _TimeSpec), ('value', _TimeSpec)]


_SIGEV_THREAD = 2
_CLOCK_MONOTONIC = 1


def exit_after(seconds: float, status: int) -> Callable[[], None] | None:
    """End the process with ``status`` after ``seconds``, whatever its threads are doing,
    unless the returned ``disarm()`` is called first.

    A POSIX timer whose expiry runs libc's ``_exit(status)`` on a thread of the C library
    (``SIGEV_THREAD``): no Python code runs, so it works while the main thread hangs in a C
    call holding the GIL, where a Python timer thread never runs (tried: its stack showed it
    waiting). Nothing is flushed or torn down. Linux with glibc (``struct sigevent`` as it
    lays it out on 64-bit machines); elsewhere it does nothing and returns None.

    Returns
    -------
    callable or None
        ``disarm()``, which deletes the timer; None if no timer could be armed.
    """
    if not sys.platform.startswith('linux') or ctypes.sizeof(_SigEvent) != 64:
        return None
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        event = _SigEvent()
        event.value.sival_int = int(status)
        event.notify = _SIGEV_THREAD
        event.un.thread.function = ctypes.cast(libc._exit, ctypes.c_void_p).value
        timer = ctypes.c_void_p()
        if libc.timer_create(_CLOCK_MONOTONIC, ctypes.byref(event), ctypes.byref(timer)):
            return None
        whole = int(seconds)
        spec = _ITimerSpec()
        spec.value.tv_sec, spec.value.tv_nsec = whole, int((seconds - whole) * 1e9)
        if libc.timer_settime(timer, 0, ctypes.byref(spec), None) != 0:
            libc.timer_delete(timer)
            return None
    except (AttributeError, OSError):
        return None
    return functools.partial(libc.timer_delete, timer)


def make_executor(name: str | None = None):
    """The executor ``run`` spins: ``name`` or :data:`EXECUTOR_ENV` (default ``events``)."""
    if name is None:
        name = os.environ.get(EXECUTOR_ENV) or 'events'
    core_params.check_choice(EXECUTOR_ENV, name, EXECUTORS)
    if name == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    from rclpy.executors import SingleThreadedExecutor
    return SingleThreadedExecutor()


@dataclass(frozen=True)
class NodeParameter:
    """A node's own (non-core) parameter.

    Attributes
    ----------
    name : str
        Parameter name.
    default : bool, int, float or str
        Default value; its type is the parameter's type.
    description : str
        Meaning, with the unit in brackets.
    check : callable
        Raises ``ValueError`` with the core's message style for a bad value.
    constraints : str
        The allowed values in words (``additional_constraints``).
    read_only : bool
        Whether the value is fixed once the node runs.
    """

    name: str
    default: Any
    description: str
    check: Callable[[Any], None]
    constraints: str
    read_only: bool = True


def range_parameter(name: str, default: float, description: str, low=None, high=None,
                    low_open: bool = False, high_open: bool = False,
                    read_only: bool = True) -> NodeParameter:
    """A numeric :class:`NodeParameter` with the core's range :class:`Rule`."""
    return _ruled(name, default, description, Rule.range(low, high, low_open, high_open),
                  read_only)


def choice_parameter(name: str, default: str, description: str, choices: Iterable[str],
                     read_only: bool = True) -> NodeParameter:
    """A string :class:`NodeParameter` with the core's choice :class:`Rule`."""
    return _ruled(name, default, description, Rule.choice(choices), read_only)


def bool_parameter(name: str, default: bool, description: str,
                   read_only: bool = True) -> NodeParameter:
    """A boolean :class:`NodeParameter`."""
    return _ruled(name, default, description, Rule.boolean(), read_only)


def _ruled(name: str, default, description: str, rule: Rule, read_only: bool) -> NodeParameter:
    return NodeParameter(name, default, description, functools.partial(rule.check, name),
                         rule.text(), read_only)


def field_docs(cls) -> dict:
    """Descriptions of a dataclass's fields from the numpydoc ``Parameters`` section."""
    doc = inspect.getdoc(cls) or ''
    match = re.search(r'^Parameters\n-+\n(.*?)(?:\n\n[A-Z][a-z]+\n-+\n|\Z)', doc, re.S | re.M)
    docs: dict = {}
    names: list = []
    for line in (match.group(1) if match else '').splitlines():
        if line and not line[0].isspace() and ' : ' in line:
            names = [n.strip() for n in line.split(' : ')[0].split(',')]
            for n in names:
                docs[n] = ''
        elif line.strip():
            for n in names:
                docs[n] = (docs[n] + ' ' + line.strip()).strip()
    return docs


#: Rules the core checks where a value is used rather than in its dataclass: an estimator
#: name is checked against the estimator registry (which the parameters cannot import).
REGISTRY_RULES = {'estimator.name': Rule.choice(ESTIMATORS)}


def core_parameter_table(groups: Iterable[str]) -> list:
    """(name, default, type, description, constraints) of every core parameter in ``groups``.

    Used for the descriptors and for ``docs/topic_contract.md``; the constraints are the
    dataclasses' own :class:`~adl_slew.core.params.Rule` data.
    """
    rows = []
    for group in groups:
        cls = GROUPS[group]
        defaults = cls()
        docs = field_docs(cls)
        for f in dataclasses.fields(cls):
            name = f'{group}.{f.name}'
            type_name = f.type if isinstance(f.type, str) else f.type.__name__
            rule = REGISTRY_RULES.get(name) or cls.RULES.get(f.name)
            text = rule.text() if rule is not None else ''
            rows.append((name, getattr(defaults, f.name), type_name, docs.get(f.name, ''),
                         text))
    return rows


# ----------------------------------------------------------------------------- shared
#: The graph's modes: lockstep (simulation time, the plant waits for the controller) or
#: realtime (the wall clock, as hardware runs).
MODES = ('lockstep', 'realtime')


def _fault_parameter(f: dataclasses.Field) -> NodeParameter:
    doc = field_docs(FaultParams)[f.name].replace('``spike_n_m``', 'fault_spike_n_m')
    return _ruled(f'fault_{f.name}', f.default, 'Fault injection: ' + doc[0].lower() + doc[1:],
                  FaultParams.RULES[f.name], True)


#: The fault injection parameters of ``plant_sim`` and ``sensor_publisher``: ``fault_<field>``
#: of :class:`~adl_slew.core.injection.FaultParams`, with its rules and descriptions.
FAULT_PARAMETERS = tuple(_fault_parameter(f) for f in dataclasses.fields(FaultParams))

#: The real-time chain's scheduling (driver, sensors, estimator, controller; not the recorder).
REALTIME_PARAMETERS = (
    range_parameter('realtime_priority', 0,
                    'Real time (no use_sim_time): SCHED_FIFO priority given to every thread of '
                    'the process at start (1-99, as ros2_control\'s controller manager asks '
                    'for 50; 0: the normal scheduler). A lab PC grants it by an rtprio limit '
                    '(limits.conf) or CAP_SYS_NICE; without it the node warns and stays on the '
                    'normal scheduler. With one core kept busy it took the driver timer from '
                    '94.8 % to 99.9-100 % of packets within 0.5 ms here [-]', 0, 99),
)


def set_fifo_priority(priority: int) -> str | None:
    """Give every thread of this process SCHED_FIFO ``priority``; threads started later
    inherit it from their creator. Returns None, or why it could not (the threads set before
    the refusal keep the policy; the caller warns)."""
    try:
        tids = sorted(int(t) for t in os.listdir('/proc/self/task'))
        for tid in tids:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(int(priority)))
    except (OSError, AttributeError) as exc:
        return f'{type(exc).__name__}: {exc}'
    return None


def fault_params(node, lockstep: bool) -> FaultParams:
    """The node's ``fault_*`` parameters, refusing message loss in lockstep."""
    params = FaultParams(**{p.name[len('fault_'):]: node.own(p.name) for p in FAULT_PARAMETERS})
    if lockstep and params.drop_ratio > 0.0:
        raise ValueError(f'fault_drop_ratio = {params.drop_ratio!r} is not allowed in lockstep '
                         '(a lost sample stalls the loop); allowed range [0.0, 0.0] in '
                         'lockstep, [0.0, 1.0] in real time')
    return params


def watch_time_jumps(node, status: dict, key: str = 'time_jumps_backward'):
    """Count (in ``status[key]``) and warn about jumps backwards of the node's clock.

    Under ``use_sim_time`` a /clock that goes back (a restarted simulator, a replayed bag) is
    noted; the nodes keep ignoring samples older than the last one they accepted, so nothing
    is taken twice. Returns the jump handle, which must be kept.
    """
    from rclpy.clock import JumpThreshold
    from rclpy.duration import Duration

    status.setdefault(key, 0)

    def on_jump(jump) -> None:
        if jump.delta.nanoseconds < 0:
            status[key] += 1
            node.get_logger().warning(f'time jumped back by {-jump.delta.nanoseconds / 1e9:.6f} '
                                      's; older samples are ignored')
    threshold = JumpThreshold(min_forward=None, min_backward=Duration(nanoseconds=-1),
                              on_clock_change=False)
    return node.get_clock().create_jump_callback(threshold, post_callback=on_jump)


#: Input checks shared with the estimator and the controller.
INPUT_PARAMETERS = (
    range_parameter('spike_limit_n_m', 0.005, 'A root moment that differs from the last '
                    'accepted one by more than this is a spike: replaced by the last accepted '
                    'value (9 standard deviations of the gauge noise of table1.yaml) [N m]',
                    0.0, 1e6, low_open=True),
    range_parameter('spike_max_rejects', 5, 'After this many spikes in a row the new level '
                    'is accepted [-]', 1, 1000000),
    range_parameter('stuck_samples', 25, 'A gauge ADC code repeated this many times in a row '
                    'is a frozen channel (checked only when the gauge noise is at least one '
                    'LSB); 0 disables the check [-]', 0, 1000000),
    range_parameter('max_age_s', 0.0, 'A sample whose stamp is older than this against the '
                    "node's clock is stale and ignored; 0 disables the check (the clock must "
                    'be the one the stamps come from: use_sim_time in lockstep) [s]', 0.0,
                    3600.0),
    range_parameter('max_future_s', 1.0, 'A sample stamped more than this ahead of the '
                    "node's clock is refused (counted future), so that one sample stamped "
                    'ahead cannot make the real ones look older; 0 disables the check. In '
                    'lockstep the clock is /clock, which plant_sim publishes every '
                    'clock_period_s (10 samples) after the samples before it: a sample '
                    "leads a node's clock by up to that period (9 ms measured in "
                    'sensor_publisher, diagnostics input max_lead_s); a replay\'s /clock is '
                    "the recorder's log time, which lagged the stamps by up to 0.21 s in a "
                    'lockstep recording; in real time the lead is the clock offset between '
                    'the driver and this host [s]', 0.0, 3600.0),
    range_parameter('max_gap_s', 0.1, 'A gap in the stamps longer than this is never filled '
                    'by interpolation (counted long_gaps): sensor_publisher restarts its rate '
                    'differentiator after it, etfe_estimator does not estimate a window '
                    'across it; 0 disables the limit [s]', 0.0, 3600.0),
)


def input_tracker(node, sample_rate_hz: float):
    """The :class:`~adl_slew.core.guards.StreamTracker` of a node's input stream, with the
    node's ``max_age_s``, ``max_future_s`` and ``max_gap_s`` (:data:`INPUT_PARAMETERS`)."""
    from adl_slew.core.guards import StreamTracker

    return StreamTracker(sample_rate_hz, node.own('max_age_s'), node.own('max_future_s'),
                         node.own('max_gap_s'))


class QueuedLog:
    """A node's log lines from its callbacks, written by its 20 Hz diagnostics timer.

    rclpy's logger looks up the caller's source file at every call (``inspect.getframeinfo``
    walks ``sys.modules``: milliseconds, and a few hundred the first time after new imports),
    which a callback on the 1 kHz path cannot afford: the estimator once sat 300 ms on its
    "maneuver started" line while its t* window went by. Here a call records the line and
    its call site (``sys._getframe``) in a list; the flush hands both to rcutils the way
    rclpy's logger does (``rclpy_logging_rcutils_log``), so the output, its severity filter
    and its source location are rclpy's. ``throttle_duration_sec`` throttles by call site, as
    rclpy's does; at most :attr:`MAX_QUEUED` lines wait between two flushes, the rest are
    counted and said.

    Parameters
    ----------
    logger : rclpy logger
        Where the lines go.
    """

    MAX_QUEUED = 200

    def __init__(self, logger):
        from rclpy.impl.implementation_singleton import rclpy_implementation
        from rclpy.logging import LoggingSeverity

        self._logger = logger
        self._write = getattr(rclpy_implementation, 'rclpy_logging_rcutils_log', None)
        self._severity = {'info': LoggingSeverity.INFO, 'warning': LoggingSeverity.WARN,
                          'error': LoggingSeverity.ERROR}
        self._queue: list = []
        self._last: dict = {}
        self.dropped = 0

    def _put(self, severity: str, text: str, throttle_duration_sec: float | None) -> None:
        caller = sys._getframe(2)
        if throttle_duration_sec:
            key = (caller.f_code, caller.f_lineno)
            now = time.monotonic()
            if now - self._last.get(key, -math.inf) < throttle_duration_sec:
                return
            self._last[key] = now
        if len(self._queue) >= self.MAX_QUEUED:
            self.dropped += 1
            return
        self._queue.append((severity, text, caller.f_code.co_name, caller.f_code.co_filename,
                            caller.f_lineno))

    def info(self, text: str, throttle_duration_sec: float | None = None) -> None:
        """Queue an info line."""
        self._put('info', text, throttle_duration_sec)

    def warning(self, text: str, throttle_duration_sec: float | None = None) -> None:
        """Queue a warning."""
        self._put('warning', text, throttle_duration_sec)

    def error(self, text: str, throttle_duration_sec: float | None = None) -> None:
        """Queue an error."""
        self._put('error', text, throttle_duration_sec)

    def flush(self) -> None:
        """Write the queued lines (and how many were dropped)."""
        queue, self._queue = self._queue, []
        if self.dropped:
            queue.append(('warning', f'{self.dropped} log line(s) dropped (more than '
                          f'{self.MAX_QUEUED} within one flush period)', 'flush', __file__, 0))
            self.dropped = 0
        for severity, text, function, path, line in queue:
            level = self._severity[severity]
            if self._write is None:
                # Not this rclpy's internals: its logger, one call site per severity.
                self._fallback(severity, text)
            elif self._logger.is_enabled_for(level):
                self._write(level, self._logger.name, text, function, path, line)

    def _fallback(self, severity: str, text: str) -> None:
        if severity == 'info':
            self._logger.info(text)
        elif severity == 'warning':
            self._logger.warning(text)
        else:
            self._logger.error(text)


class TestbedNode(Node):
    """A node whose parameters are (a subset of) the core configuration plus its own.

    Subclasses set ``node_name`` (the default node name, equal to the executable name),
    ``groups`` (the core parameter groups the node uses; the others keep the core defaults)
    and ``own_parameters`` (tuple of :class:`NodeParameter`).

    Parameters
    ----------
    **kwargs
        Passed to :class:`rclpy.node.Node` (e.g. ``context``, ``parameter_overrides``).

    Raises
    ------
    ValueError
        If a parameter is bad; the message is the core's and names it.
    """

    node_name = ''
    groups: tuple = ()
    own_parameters: tuple = ()

    def __init__(self, **kwargs):
        super().__init__(self.node_name, **kwargs)
        self._own = {p.name: p for p in self.own_parameters}
        self._stream_qos = stream_qos(os.environ.get(STREAM_QOS_ENV))
        #: Per-run timing a node may fill in (``None`` unless :data:`TIMING_DIR_ENV` is set);
        #: written as JSON when the node is destroyed.
        self.timing: dict | None = {} if os.environ.get(TIMING_DIR_ENV) else None
        try:
            self._names = self._declare()
            self.cfg = self._validate(self._values())
        except Exception:
            # Refused: the node must not stay on the graph. (Left to the garbage collector,
            # a node refused in a test process stayed discoverable, and a bringup in that
            # process later took it for another rig's /plant_sim.) rclpy's own destroy:
            # this class's writes what the node has not built yet.
            super().destroy_node()
            raise
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._post_set_parameters)
        self._endpoints: dict = {}
        # Single-source topics this node reads: {topic: (matched publisher count, allowed)}.
        self._sources: dict = {}
        self._second_publisher: list = []
        # {topic: [matched publisher count, checks in a row with a publisher unmatched]}.
        self._subscribed: dict = {}
        self._unmatched: list = []
        self._unmatched_tick = 0
        self._foreign_clocks: list = []
        self._reported: dict | None = None
        self.node_status: dict = {}
        #: Log lines from callbacks (:class:`QueuedLog`); flushed with the diagnostics.
        self.log = QueuedLog(self.get_logger())
        self._diagnostics = self.create_publisher(
            conversions.DiagnosticArray, contract.DIAGNOSTICS.name, ros_qos.LATCHED)
        self.create_timer(0.05, self._report_connections, clock=STEADY)
        #: What ``realtime_priority`` gave this process (None: not asked for).
        self.scheduling = self._apply_realtime_priority()

    def _apply_realtime_priority(self) -> str | None:
        if 'realtime_priority' not in self._own or not self.own('realtime_priority'):
            return None
        priority = self.own('realtime_priority')
        if self.get_parameter('use_sim_time').value:
            self.get_logger().info(f'realtime_priority = {priority} applies in real time '
                                   'only; on simulation time the normal scheduler is kept')
            return 'normal (simulation time)'
        why = set_fifo_priority(priority)
        if why is not None:
            self.get_logger().warning(f'realtime_priority = {priority}: SCHED_FIFO refused '
                                      f'({why}); running on the normal scheduler (grant an '
                                      'rtprio limit or CAP_SYS_NICE)')
            return f'refused: {why}'
        return f'SCHED_FIFO {priority}'

    # ------------------------------------------------------------------ parameters
    def _declare(self) -> list:
        names = []
        required = set(required_names(self.groups))
        for name, default, type_name, doc, rule in core_parameter_table(self.groups):
            names.append(name)
            live = name.split('.')[0] in LIVE_GROUPS or name in LIVE_PARAMETERS
            descriptor = ParameterDescriptor(
                name=name, type=_PARAMETER_TYPES[type_name], description=doc,
                additional_constraints=rule + ('' if live else '; read-only while running'),
                read_only=not live)
            # A required (safety) value has no default: a node started without it is refused
            # by config_from_dict, naming it, as a parameter file lacking it is.
            self.declare_parameter(
                name, Parameter.Type(descriptor.type) if name in required else default,
                descriptor)
        for p in self._own.values():
            descriptor = ParameterDescriptor(
                name=p.name, type=_PARAMETER_TYPES[type(p.default).__name__],
                description=p.description, additional_constraints=p.constraints,
                read_only=p.read_only)
            self.declare_parameter(p.name, p.default, descriptor)
            names.append(p.name)
        return names

    def _values(self) -> dict:
        values = {}
        for name in self._names:
            try:
                values[name] = self.get_parameter(name).value
            except ParameterUninitializedException:
                pass  # a required value not given: refused by name in _validate
        return values

    def own(self, name: str) -> Any:
        """Current value of one of the node's own parameters."""
        return self.get_parameter(name).value

    def _validate(self, values: dict) -> TestbedConfig:
        """Core config from flat parameter values; raises the core's ``ValueError``."""
        nested: dict = {group: {} for group in self.groups}
        for name, value in values.items():
            group, _, key = name.partition('.')
            if group in nested and key:
                nested[group][key] = value
        cfg = config_from_dict(nested, source=self.get_name(), complete=self.groups)
        if 'estimator' in self.groups:
            check_estimator(cfg.estimator.name)
        for name, p in self._own.items():
            p.check(values[name])
        return cfg

    def _on_set_parameters(self, parameters: list) -> SetParametersResult:
        values = self._values()
        values.update({p.name: p.value for p in parameters})
        try:
            self._validate(values)
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _post_set_parameters(self, parameters: list) -> None:
        # Live parameters only: the nodes read self.cfg when a maneuver starts.
        self.cfg = self._validate(self._values())

    # ------------------------------------------------------------------ endpoints
    def create_publisher(self, *args, event_callbacks=None, **kwargs):
        """rclpy's, without its default event handlers (unless ``event_callbacks`` asks).

        rclpy gives every publisher and subscription a QoS event handler by default (it
        logs an incompatible QoS offer). The EventsExecutor's teardown hung inside such a
        handler's ``__exit__`` in 3 of 60 bringups (`adl-slew bench`, 2026-12-21, the stack
        written by ``SHUTDOWN_TRACE_S``). Without the handlers the hang still came (1 of
        60, in ``executor.shutdown()`` itself), so it is not theirs; what stays of this is
        that a publisher this node cannot match is reported in its diagnostics
        (:meth:`_check_unmatched`), where tools read it, not only logged.
        """
        return super().create_publisher(
            *args, event_callbacks=event_callbacks or PublisherEventCallbacks(
                use_default_callbacks=False), **kwargs)

    def create_subscription(self, *args, event_callbacks=None, **kwargs):
        """rclpy's, without its default event handlers (see :meth:`create_publisher`)."""
        return super().create_subscription(
            *args, event_callbacks=event_callbacks or SubscriptionEventCallbacks(
                use_default_callbacks=False), **kwargs)

    def contract_publisher(self, entry: contract.Topic, msg_type):
        """Publisher of a contract topic with the contract's QoS, tracked for readiness."""
        pub = self.create_publisher(msg_type, entry.name, self._profile(entry, writer=True))
        self._endpoints[contract.PUBLISHER_KEY + entry.name] = pub.get_subscription_count
        return pub

    def contract_subscription(self, entry: contract.Topic, msg_type, callback, **kwargs):
        """Subscription to a contract topic with the contract's QoS, tracked for readiness."""
        sub = self.create_subscription(msg_type, entry.name, callback,
                                       self._profile(entry, writer=False), **kwargs)
        self.track_subscription(entry, sub)
        return sub

    def track_subscription(self, entry: contract.Topic, sub) -> None:
        """Report ``sub``'s matched publishers for readiness and watch for a second one."""
        self._endpoints[contract.SUBSCRIPTION_KEY + entry.name] = sub.get_publisher_count
        self._subscribed[sub.topic_name] = [sub.get_publisher_count, 0]
        if entry is not contract.DIAGNOSTICS:
            self._sources[entry.name] = (sub.get_publisher_count, len(entry.publishers))

    def _profile(self, entry: contract.Topic, writer: bool) -> QoSProfile:
        """The contract's QoS, or for a stream the :data:`STREAM_QOS_ENV` override."""
        if entry.qos != 'stream' or self._stream_qos is None:
            return ros_qos.profile(entry)
        reliability, depth = self._stream_qos
        return ros_qos.qos_profile(
            entry.qos_profile, depth=depth,
            reliable=None if writer else reliability == ReliabilityPolicy.RELIABLE)

    def destroy_node(self):
        """Write the queued log lines and :attr:`timing` (if on and filled) to
        ``$ADL_SLEW_TIMING_DIR/<name>.json``."""
        self.log.flush()
        if self.timing:
            path = Path(os.environ[TIMING_DIR_ENV]) / f'{self.get_name()}.json'
            tmp = path.with_suffix('.json.tmp')
            tmp.write_text(json.dumps(self.timing))
            tmp.replace(path)
        return super().destroy_node()

    def drop_contract_subscription(self, entry: contract.Topic, sub) -> None:
        """Destroy a subscription made by :meth:`contract_subscription`."""
        self._endpoints.pop(contract.SUBSCRIPTION_KEY + entry.name, None)
        self._sources.pop(entry.name, None)
        self._subscribed.pop(sub.topic_name, None)
        self.destroy_subscription(sub)

    def note_stream_clock(self, tracker, what: str) -> None:
        """Warn once (and report ``foreign_clock``) when the stamps of the stream ``what``
        are on another clock than this node's (``tracker.clock_offset_ns`` set)."""
        offset_ns = tracker.clock_offset_ns
        if offset_ns is None or what in self._foreign_clocks:
            return
        self._foreign_clocks.append(what)
        years = abs(offset_ns) / (365.25 * 86400 * contract.NS_PER_S)
        if offset_ns < 0:
            cause = ('the stream runs on simulation time and this node on the wall clock: '
                     'start it with use_sim_time:=true, as the other nodes of a lockstep graph')
        else:
            cause = ('this node runs on simulation time (use_sim_time) and the stream on the '
                     'wall clock, or no /clock has arrived: start it with use_sim_time:=false '
                     'in a real-time graph')
        self.log.warning(f'{what}: stamps {years:.1f} years '
                         f'{"behind" if offset_ns < 0 else "ahead of"} this node\'s clock; '
                         f'{cause}')

    def _check_sources(self) -> None:
        """Flag (sticky) and warn about a single-source topic with more publishers matched
        than the contract names: a rogue node, a replay or a second rig on this domain."""
        extra = {name: count() for name, (count, allowed) in self._sources.items()
                 if count() > allowed}
        if self.get_parameter('use_sim_time').value:
            clocks = self.count_publishers(contract.CLOCK_TOPIC.name)
            if clocks > len(contract.CLOCK_TOPIC.publishers):
                extra[contract.CLOCK_TOPIC.name] = clocks
        for name, count in extra.items():
            if name not in self._second_publisher:
                self._second_publisher.append(name)
                self._second_publisher.sort()
                self.log.warning(f'{name}: {count} publishers matched where the topic '
                                 'contract has one source; another node publishes on it '
                                 '(a rogue publisher, a replay or a second rig on this '
                                 'domain?)')

    def _check_unmatched(self) -> None:
        """Flag (sticky) and warn about a topic this node reads on which the graph has more
        publishers than this node's subscription matched for :data:`UNMATCHED_CHECKS` checks
        in a row, checked every :data:`UNMATCHED_EVERY` reports (a publisher offering an
        incompatible QoS, or another type): what rclpy's default QoS event handler would
        have logged."""
        # Graph queries at 2 Hz, not at the report's 20 Hz: the recorder reads ~15 topics.
        self._unmatched_tick = (self._unmatched_tick + 1) % UNMATCHED_EVERY
        if self._unmatched_tick:
            return
        for topic, state in self._subscribed.items():
            if self.count_publishers(topic) > state[0]():
                state[1] += 1
            else:
                state[1] = 0
            if state[1] == UNMATCHED_CHECKS and topic not in self._unmatched:
                self._unmatched.append(topic)
                self._unmatched.sort()
                self.log.warning(f'{topic}: a publisher on it does not match this node\'s '
                                 'subscription (an incompatible QoS or another message '
                                 'type?); see docs/topic_contract.md for the QoS')

    def _report_connections(self) -> None:
        self._check_sources()
        self._check_unmatched()
        self.log.flush()
        report = {key: count() for key, count in self._endpoints.items()}
        report.update(self.node_status)
        if self.scheduling is not None:
            report['scheduling'] = self.scheduling
        if self._second_publisher:
            report['second_publisher'] = list(self._second_publisher)
        if self._foreign_clocks:
            report['foreign_clock'] = list(self._foreign_clocks)
        if self._unmatched:
            report['unmatched_publishers'] = list(self._unmatched)
        if report != self._reported:
            self._reported = report
            self._diagnostics.publish(conversions.diagnostic_array(
                self.get_clock().now().nanoseconds, self.get_fully_qualified_name(), report,
                message='running'))


#: The unmatched-publisher check runs every this many connection reports (20 Hz: 2 Hz).
UNMATCHED_EVERY = 10
#: Checks in a row with a publisher the subscription did not match before a node reports
#: it (2 s: discovery matches a compatible one well within that).
UNMATCHED_CHECKS = 4

#: How many stop signals (SIGINT or SIGTERM, in any mix) end a node at once instead of
#: asking it to stop.
SIGNALS_TO_FORCE = 3


def _die_of(signum: int) -> None:
    signal.signal(signum, signal.SIG_DFL)
    os.kill(os.getpid(), signum)


class StopSignals:
    """SIGINT and SIGTERM as a request to stop: true once one came; the
    :data:`SIGNALS_TO_FORCE`-th is obeyed at once (``force(signum)``: die of it)."""

    def __init__(self, force: Callable[[int], None] = _die_of):
        self.received: list = []
        self._force = force

    def install(self) -> None:
        """Handle SIGINT and SIGTERM with this object (:func:`run` ignores both once its
        node is down)."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self)

    def __call__(self, signum: int, frame=None) -> None:
        self.received.append(signum)
        if len(self.received) >= SIGNALS_TO_FORCE:
            self._force(signum)

    def __bool__(self) -> bool:
        return bool(self.received)


def run(node_class: type, args=None) -> int:
    """Jazzy ``main``: init, build the node, spin, shut down; 2 if a parameter is bad.

    Spins an ``EventsExecutor`` (the fast one at 1 kHz; :data:`EXECUTOR_ENV` selects
    another for benchmarks) in the main thread, always with a finite timeout (without one
    the EventsExecutor never runs a callback in this rclpy).

    SIGINT and SIGTERM only set a flag that the spin loop checks (at most 0.1 s later), and
    the node is then shut down in order. rclpy's own handlers would also raise
    ``KeyboardInterrupt``, at whatever bytecode the main thread is at: when that was inside
    the ``finally`` block, it cut ``destroy_node`` short (the recorder's file lost its last
    chunk and its summary) and the process died of SIGINT.

    The handlers stay through the shutdown, and once the node is down both signals are
    ignored: the shutdown and the interpreter's teardown after it (DDS participants,
    threads) took over 10 s on a loaded machine, and a SIGTERM sent then (``adl-slew
    bringup`` escalates after 10 s) killed a node that was exiting cleanly (exit code -15,
    reported as a failure). A third signal during the shutdown is obeyed at once; a hung
    teardown is for SIGKILL (which the bringup and ``ros2 launch`` send last).

    The shutdown first closes the node's outputs (``close_outputs``: the recorder's file),
    then destroys, in order, the node, the executor and the context, then the interpreter's
    teardown runs as usual. rclpy's part hung in 1-3 of 45-60 benchmark bringups and once
    in six test-suite runs beside another, in the EventsExecutor's ``remove_node`` or
    ``shutdown`` (inside an event handler's ``__exit__``, and without event handlers in
    ``shutdown`` itself), with the GIL held. So once the outputs are closed, a teardown
    still running after :data:`SHUTDOWN_TRACE_S` writes every thread's stack to stderr, and
    after :data:`SHUTDOWN_EXIT_S` the process ends with the node's own exit status
    (:func:`exit_after`: a C-library timer, since a Python timer thread never runs while
    the main thread holds the GIL; one was tried, its stack showed it waiting). By then the
    node is gone from the graph (``destroy_node`` comes first); only its DDS participant is
    left for the others to drop at its lease's end. Skipping the teardown with
    ``os._exit`` unconditionally was tried and taken back: the teardown is what releases
    the DDS participant at once, so it runs whenever it can.
    """
    from rclpy.signals import SignalHandlerOptions

    if not wait_at_gate():
        return 0
    stop = StopSignals()
    stop.install()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    logger = rclpy.logging.get_logger(getattr(node_class, 'node_name', node_class.__name__))
    try:
        executor = make_executor()
        node = node_class()
    except (ValueError, rclpy.exceptions.ParameterException) as exc:
        logger.fatal(f'bad parameter: {exc}')
        _close_context()
        return 2
    executor.add_node(node)
    # Everything built so far (modules, the model, the node) lives as long as the process:
    # keep it out of the cyclic collector's reach, so that a full collection on the 1 kHz
    # path walks only what the callbacks allocate.
    gc.collect()
    gc.freeze()
    code = 0
    profile = _profiler()
    try:
        while rclpy.ok() and not stop:
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:  # noqa: BLE001 - a callback failed
        logger.fatal('a callback failed:\n' + traceback.format_exc())
        code = 1
    finally:
        if profile is not None:
            profile.disable()
            profile.dump_stats(str(Path(os.environ[PROFILE_DIR_ENV]) / f'{node.get_name()}.prof'))
        # What the node writes (the recorder's file) is finished before rclpy's teardown,
        # in which a hang was seen (1-3 in 45-60 bringups, in the EventsExecutor's
        # remove_node or shutdown).
        close_outputs = getattr(node, 'close_outputs', None)
        if close_outputs is not None:
            close_outputs()
        # Only rclpy's teardown is left: if it hangs, every thread's stack goes to the log
        # (stderr) after SHUTDOWN_TRACE_S, and the process ends with the node's status
        # after SHUTDOWN_EXIT_S (the node is gone from the graph by then: destroy_node
        # comes first).
        logger.info('shutting down (outputs closed)')
        sys.stdout.flush()
        sys.stderr.flush()
        faulthandler.dump_traceback_later(SHUTDOWN_TRACE_S, exit=False)
        disarm = exit_after(SHUTDOWN_EXIT_S, code)
        executor.remove_node(node)
        node.destroy_node()
        executor.shutdown()
        _close_context()
        # rclpy's part is done: neither the stacks nor the exit are wanted any more.
        faulthandler.cancel_dump_traceback_later()
        if disarm is not None:
            disarm()
        # The node is down; what follows is the interpreter's teardown, at whose end Python
        # puts the default action back for signals it handles (not for ignored ones): a
        # SIGTERM then would still end a clean exit with -15. Ignore them from here on.
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)
    return code


def _close_context() -> None:
    """Shut the default rclpy context down and destroy it (with its DDS participant, once
    nothing uses it), in order, rather than in the interpreter's teardown."""
    rclpy.try_shutdown()
    rclpy.get_default_context().destroy()


def main_for(node_class: type) -> Callable:
    """A console-script ``main(args=None)`` for ``node_class``."""
    def main(args=None) -> None:
        sys.exit(run(node_class, args))
    main.__doc__ = f'Run the ``{node_class.node_name}`` node.'
    return main
