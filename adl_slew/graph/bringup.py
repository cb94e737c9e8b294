"""``adl-slew bringup``: run one maneuver on the node graph and print its metrics.

Starts ``plant_sim``, ``sensor_publisher``, ``etfe_estimator``, ``adl_controller`` and the
``recorder``, each as its own process in its own session (process group), with
``config/table1.yaml`` and ``config/testbed.yaml`` as parameter files; waits until every node
reports all its endpoints matched (``diagnostics``) and ``~/start`` is available; starts the
maneuver; waits for the controller's ``done`` status and for the recorder to have it on disk;
stops every process (SIGINT, then SIGTERM, then SIGKILL, each with a deadline; also on Ctrl-C
or SIGTERM, and the children get SIGTERM if the bringup itself dies); then computes from the
recorded ground truth the same summary as ``adl-slew simulate`` (same JSON keys). A node that
exits early or stalls the graph is named in the error, with the tail of its log.

Lockstep runs are deterministic for a seed and equal the offline simulation of the same
scenario; real-time runs go at the wall-clock rate.

One rig per graph: before starting anything the bringup listens on its domain and refuses
(:class:`OtherRigError`, exit status 5) when testbed nodes it did not start are there, naming
them, and checks again before ``~/start`` (:func:`other_rig_nodes`). The exit status tells
the maneuver's outcome too (:mod:`adl_slew.graph.outcome`: 3 limit exceeded, 4 disturbed).
"""
from __future__ import annotations

import argparse
import ctypes
import json
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import yaml

from adl_slew import command
from adl_slew.core.estimators import ESTIMATORS
from adl_slew.core.controllers import CONTROLLERS
from adl_slew.core.params import (PlantParams, check_estimator_used, default_config_path,
                                  load_config)
from adl_slew.graph.launch_args import check_namespace, clock_topic
from adl_slew.graph.workdir import make_work_dir, remove_work_dir
from adl_slew.nodes.gate import START_GATE_ENV

MODES = ('lockstep', 'realtime')
#: Deadlines [s] (wall clock).
READY_TIMEOUT_S = 120.0
START_TIMEOUT_S = 30.0
#: Longer than the controller's lockstep wait for an estimate (estimate_timeout_s), after
#: which it goes on by itself.
STALL_TIMEOUT_S = 60.0
FLUSH_TIMEOUT_S = 60.0
#: After the maneuver is on disk: time for the nodes' last diagnostics (reported at 20 Hz) to
#: be recorded as well [s].
DIAGNOSTICS_GRACE_S = 0.25
STOP_DEADLINES_S = (10.0, 5.0, 5.0)  # after SIGINT, after SIGTERM, after SIGKILL
#: A node process stopped at its start gate: how long it has to reach the gate (its imports)
#: and end by itself before the signals [s].
GATE_EXIT_S = 10.0
#: Free space the recording's file system must have before a run starts [bytes]: ~10x a
#: measured lockstep ADL recording (see adl_slew.graph.fault_matrix).
RECORD_MIN_FREE_MB = 64.0
#: Name prefix of a run's temporary folder (see adl_slew.graph.workdir).
WORK_PREFIX = 'adl_slew_bringup_'


class BringupError(RuntimeError):
    """A failure of the graph; the message names the node."""


class ManeuverEndedError(BringupError):
    """The controller aborted or refused the maneuver (the reason in the message): a
    disturbed run, exit status 4 (``outcome.DISTURBED``)."""


class ShutdownError(BringupError):
    """The maneuver ran and was recorded, but a node did not exit cleanly when the graph was
    stopped (``exited with code C on shutdown``, with its log's tail): e.g. rclpy's own
    teardown hung and the node was killed.

    The summary of the recording has been printed all the same; ``outcome`` is the
    maneuver's (:func:`adl_slew.graph.outcome.outcome`), ``summary`` its figures. Exit status
    1, or 3 if the maneuver exceeded its limit (what a lab must see first).
    """

    def __init__(self, message: str, summary: dict, told):
        super().__init__(message)
        self.summary = summary
        self.outcome = told


class OtherRigError(BringupError):
    """The graph already has testbed nodes this bringup did not start; the message names them.

    Exit status :data:`OTHER_RIG_STATUS`: the other rig is never touched.
    """


#: Exit status of a bringup refused because another rig is on its graph.
OTHER_RIG_STATUS = 5
#: Before starting: how long the bringup listens for other testbed nodes on its domain [s].
#: A new participant sees a running one at that one's next announcement: measured here,
#: 0.03-0.08 s for a rig with the package's discovery profile (one every 0.5 s), 0.01-2.94 s
#: for one with Fast DDS's defaults (every 3 s: a lab's nodes started without the profile).
#: So it covers the default period; a rig that comes up later is caught by the check before
#: ``~/start``.
DISCOVERY_WAIT_S = 3.5
#: The shortest listen ``--listen-s`` allows: two announcement periods of the package's
#: discovery profile (0.5 s), so that a rig started with it is always seen before any node
#: joins [s].
LISTEN_MIN_S = 1.0
#: Once another rig is seen: listen on until no new node of it appeared for this long, so
#: that the refusal names all of them [s], at most DISCOVERY_MAX_S in all.
DISCOVERY_SETTLE_S = 2.0
DISCOVERY_MAX_S = 10.0
#: Name prefix of a bringup's own monitoring node (``bringup_<pid>``).
MONITOR_PREFIX = 'bringup_'


class BringupHooks:
    """Callbacks into a bringup run, for benchmarks and fault injection; all optional.

    Subclass and override what you need; :func:`run_bringup` takes an instance.
    """

    def on_started(self, processes: list) -> None:
        """The listen found no other rig and the node processes have been released at their
        start gate (they join the graph now)."""

    def on_ready(self, processes: list, monitor) -> None:
        """The graph is connected; the maneuver has not been started yet."""

    def on_spin(self, processes: list, monitor) -> None:
        """Called after every spin of the bringup's node while the maneuver runs."""

    def may_exit(self, name: str) -> bool:
        """Whether node ``name`` is allowed to have exited (e.g. killed by a fault)."""
        return False

    def on_maneuver_done(self, processes: list, monitor) -> None:
        """The maneuver is done and recorded; the nodes still run."""

    def on_summary(self, summary: dict) -> None:
        """The run's summary (as printed), after every node has stopped."""

    def on_stopped(self, codes: dict, cut_short: list) -> None:
        """Every node has stopped after the maneuver: ``{name: exit code}``, and the nodes
        whose rclpy teardown hung and that ended on their own (:meth:`NodeProcess.
        teardown_cut_short`)."""


def package_paths() -> tuple:
    """(directory holding the ``adl_slew`` package, ``testbed.yaml``)."""
    root = Path(__file__).resolve().parent.parent
    for candidate in [root / 'config' / 'testbed.yaml', default_config_path().parent /
                      'testbed.yaml', Path(sys.prefix) / 'share' / 'adl_slew' / 'config' /
                      'testbed.yaml']:
        if candidate.is_file():
            return root, candidate
    raise FileNotFoundError('config: cannot find testbed.yaml')


#: The RMW the discovery profile is for (Jazzy's default), and the environment variables that
#: name a Fast DDS profile file (Fast DDS 2.x reads the first; 3.x the second).
FASTDDS_RMW = 'rmw_fastrtps_cpp'
PROFILE_ENV = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')


def discovery_profile_path() -> Path | None:
    """``config/fastdds_discovery.xml`` beside ``testbed.yaml`` (None if not installed)."""
    path = package_paths()[1].parent / 'fastdds_discovery.xml'
    return path if path.is_file() else None


def ros_environment(base: dict | None = None, domain_id: int | None = None) -> dict:
    """Environment for a testbed process: loopback discovery, the ament index, the package.

    Keeps everything else (the wheels' re-exec needs ``LD_LIBRARY_PATH`` and its guard
    together), sets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, puts ``sys.prefix`` on
    ``AMENT_PREFIX_PATH`` and this package on ``PYTHONPATH`` (so a source checkout runs
    without installing), ``ROS_DOMAIN_ID`` if given, and the package's Fast DDS discovery
    profile (:func:`discovery_profile_path`) unless the environment names a profile file
    already or selects another RMW.
    """
    env = dict(os.environ if base is None else base)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    profile = discovery_profile_path()
    if (profile is not None and env.get('RMW_IMPLEMENTATION', FASTDDS_RMW) == FASTDDS_RMW
            and not any(env.get(name) for name in PROFILE_ENV)):
        env[PROFILE_ENV[0]] = str(profile)
    prefixes = [p for p in env.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    if sys.prefix not in prefixes:
        prefixes.insert(0, sys.prefix)
    env['AMENT_PREFIX_PATH'] = os.pathsep.join(prefixes)
    root = str(package_paths()[0])
    paths = [p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p]
    if root not in paths:
        env['PYTHONPATH'] = os.pathsep.join([root] + paths)
    env.setdefault('PYTHONUNBUFFERED', '1')
    if domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(domain_id)
    return env


def node_pids(domain_id, node: str = '') -> list:
    """PIDs of the testbed's node processes on ROS domain ``domain_id`` (from ``/proc``).

    A process counts if it runs ``adl_slew.nodes.<node>`` (any node if ``node`` is empty)
    with ``ROS_DOMAIN_ID=<domain_id>`` in its environment; this process is left out.
    """
    marker = f'ROS_DOMAIN_ID={domain_id}'.encode()
    module = f'adl_slew.nodes.{node}'.encode()
    found = []
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / 'cmdline').read_bytes()
            environ = (entry / 'environ').read_bytes()
        except OSError:
            continue
        if module in cmdline and marker in environ.split(b'\0'):
            found.append(int(entry.name))
    return found


def _die_with_parent() -> None:
    """In the child: get SIGTERM if the bringup dies, even by SIGKILL (Linux)."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


@dataclass
class NodeProcess:
    """A node process in its own session, with its log file."""

    name: str
    argv: list
    log_path: Path
    popen: subprocess.Popen | None = None

    def start(self, env: dict, gated: bool = False) -> None:
        """Start the process; ``gated``: it imports, then waits for :meth:`release` before
        it joins the graph (:mod:`adl_slew.nodes.gate`)."""
        if gated:
            env = {**env, START_GATE_ENV: '1'}
        with open(self.log_path, 'wb') as log:
            self.popen = subprocess.Popen(self.argv, env=env,
                                          stdin=subprocess.PIPE if gated else subprocess.DEVNULL,
                                          stdout=log, stderr=subprocess.STDOUT,
                                          start_new_session=True,
                                          preexec_fn=_die_with_parent)

    def release(self, go: bool = True) -> bool:
        """Open a gated process's gate (``go``: it joins the graph; else it ends, status 0,
        without joining); whether it was waiting (False if not gated or released before)."""
        pipe = self.popen.stdin if self.popen is not None else None
        if pipe is None or pipe.closed:
            return False
        try:
            if go:
                pipe.write(b'go\n')
            pipe.close()
        except (BrokenPipeError, OSError):
            pass
        return True

    def exit_code(self) -> int | None:
        return None if self.popen is None else self.popen.poll()

    def signal_group(self, sig: int) -> None:
        if self.popen is not None and self.popen.poll() is None:
            try:
                os.killpg(self.popen.pid, sig)
            except ProcessLookupError:
                pass

    def log_tail(self, lines: int = 15) -> str:
        try:
            text = self.log_path.read_text(errors='replace').splitlines()
        except OSError:
            return ''
        return '\n'.join('    ' + line for line in text[-lines:])

    def teardown_cut_short(self) -> bool:
        """Whether the node's log holds the stacks its shutdown writes when rclpy's teardown
        hangs (``faulthandler``'s ``Timeout (h:mm:ss)!``; the process then ends on its own,
        see :data:`adl_slew.nodes.base.SHUTDOWN_EXIT_S`)."""
        try:
            text = self.log_path.read_text(errors='replace')
        except OSError:
            return False
        return re.search(r'^Timeout \(\d+:\d\d:\d\d\)!$', text, re.MULTILINE) is not None


def stop_all(processes: list, deadlines=STOP_DEADLINES_S) -> dict:
    """SIGINT every process group, then SIGTERM, then SIGKILL, each after a deadline.

    Returns ``{name: exit code}``. The whole group of each node is signalled, not only its
    leader, while the leader runs (its process group id cannot have been reused then).
    """
    # A process still at its gate ends on its own (status 0) once the gate closes: give it
    # the time to get there (it may still be importing) before any signal.
    gated = [proc for proc in processes if proc.release(go=False)]
    end = time.monotonic() + GATE_EXIT_S
    while time.monotonic() < end and any(p.exit_code() is None for p in gated):
        time.sleep(0.02)
    for sig, deadline in zip((signal.SIGINT, signal.SIGTERM, signal.SIGKILL), deadlines):
        for proc in processes:
            proc.signal_group(sig)
        end = time.monotonic() + deadline
        while time.monotonic() < end and any(p.exit_code() is None for p in processes):
            time.sleep(0.02)
        if all(p.exit_code() is not None for p in processes):
            break
    return {p.name: p.exit_code() for p in processes}


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the options of ``adl-slew bringup`` to ``parser``."""
    parser.add_argument('--controller', choices=CONTROLLERS, required=True)
    parser.add_argument('--estimator', choices=sorted(ESTIMATORS), default=None,
                        help='estimator.name for the estimator (default: the config)')
    parser.add_argument('--mode', choices=MODES, default='lockstep',
                        help='lockstep (simulation time, deterministic, equals the offline '
                        'simulation) or realtime (wall clock)')
    parser.add_argument('--record', metavar='FILE.mcap',
                        help='keep the recording here (default: a temporary file); an '
                        'existing file is refused unless --overwrite')
    parser.add_argument('--overwrite', action='store_true',
                        help='replace an existing --record file (never through a symlink)')
    parser.add_argument('--config', help='parameter YAML (default: config/table1.yaml)')
    parser.add_argument('--params-file', action='append', default=[], metavar='FILE',
                        help='extra ROS 2 parameter file for the nodes, applied last '
                        '(repeatable)')
    command.add_plant_options(parser)
    parser.add_argument('--seed', type=int, default=0, help='sensor noise seed')
    parser.add_argument('--namespace', default='', help='ROS namespace of the testbed')
    parser.add_argument('--min-free-mb', type=float, default=RECORD_MIN_FREE_MB,
                        help='free space the recording\'s file system must have at the start '
                        f'[MiB] (default {RECORD_MIN_FREE_MB:g}; a 1 kHz run writes ~0.7 MiB)')
    parser.add_argument('--label', default='',
                        help='name of the run in the recording and in `adl-slew compare` '
                        '(default: the controller)')
    parser.add_argument('--listen-s', type=float, default=DISCOVERY_WAIT_S,
                        help='how long to listen for another rig on the domain before any '
                        f'node joins [s] (default {DISCOVERY_WAIT_S:g}: covers Fast DDS\'s '
                        'default 3 s announcement period; a rig with the package\'s '
                        'discovery profile shows within 0.1 s; any other rig is still '
                        'refused before ~/start); allowed range '
                        f'[{LISTEN_MIN_S:g}, {DISCOVERY_MAX_S:g}]')
    parser.add_argument('--json', action='store_true')
    parser.add_argument('--keep-logs', metavar='DIR', help='write the node logs here')
    return parser


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``adl-slew bringup`` run on its own."""
    return add_arguments(command.ArgumentParser(
        prog='adl-slew bringup', description=__doc__.splitlines()[0]))


def node_overrides(args, plant, record: Path, run_info: str = '') -> dict:
    """Per-node parameters of this run, as a ROS 2 parameter file's document.

    Given per node rather than with ``-p``: a node-specific entry of an earlier file
    (``testbed.yaml``) wins over a ``-p`` (wildcard) value, but a later file's entry for the
    same node overrides it. ``run_info`` (JSON of
    :func:`adl_slew.recording.mcap_files.run_metadata`)
    goes to the recorder, which writes it into the file.
    """
    lockstep = args.mode == 'lockstep'

    def estimator() -> dict:
        # A new dict each time: a shared one is dumped as a YAML alias, which rcl refuses.
        return {'estimator': {'name': args.estimator}} if args.estimator else {}
    nodes = {
        'plant_sim': {'use_sim_time': False, 'mode': args.mode, 'seed': args.seed,
                      # What the --plant-* options change: plant_sim simulates it, every
                      # other node keeps the model's.
                      'plant': {name: getattr(plant, name)
                                for name in PlantParams.MISMATCH_FIELDS}},
        'sensor_publisher': {},
        'etfe_estimator': estimator(),
        'adl_controller': dict(estimator(), controller_name=args.controller, mode=args.mode),
        'recorder': {'output_path': str(record)},
    }
    if run_info:
        nodes['recorder']['run_info'] = run_info
    for name, values in nodes.items():
        if name != 'plant_sim':
            values['use_sim_time'] = lockstep
    # '/**/<node>' so that the entries apply in any namespace (``--namespace``).
    return {f'/**/{name}': {'ros__parameters': values} for name, values in nodes.items()}


def _node_commands(args, config_path: Path, testbed_yaml: Path, overrides: Path,
                   log_dir: Path) -> list:
    base = ['--ros-args', '--params-file', str(config_path), '--params-file', str(testbed_yaml),
            '--params-file', str(overrides)]
    for extra in args.params_file:
        base += ['--params-file', str(Path(extra).resolve())]
    if args.namespace:
        # The rig's own clock: /clock is absolute, so without the remap two namespaced
        # lockstep rigs would share one (see adl_slew.graph.launch_args).
        base += ['-r', f'__ns:={args.namespace}', '-r',
                 f'/clock:={clock_topic(args.namespace)}']
    return [NodeProcess(name, [sys.executable, '-m', f'adl_slew.nodes.{name}'] + base,
                        log_dir / f'{name}.log')
            for name in ('plant_sim', 'sensor_publisher', 'etfe_estimator', 'adl_controller',
                         'recorder')]


class _Interrupted(Exception):
    """SIGINT or SIGTERM arrived; raised from the bringup's own loop, never from inside rclpy."""


_SIGNALS: list = []


def _on_signal(signum, frame) -> None:
    # Only note it: an exception raised asynchronously inside an rclpy call comes out as a
    # SystemError. The wait loops check the note after each spin.
    _SIGNALS.append(signum)


class _Monitor:
    """The bringup's own rclpy node: diagnostics, controller status and ``~/start``."""

    def __init__(self, namespace: str):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        from std_srvs.srv import Trigger

        from adl_slew import contract
        from adl_slew.nodes import conversions, ros_qos

        self.rclpy, self.contract, self.conversions = rclpy, contract, conversions
        self.Trigger = Trigger
        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(f'{MONITOR_PREFIX}{os.getpid()}',
                                      namespace=namespace or '/', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        latched = ros_qos.qos_profile(contract.QOS['latched'],
                                      depth=contract.LATCHED_READER_DEPTH)
        self.diagnostics: dict = {}
        self.status: dict = {}
        self.node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS.name,
                                      self._on_diagnostics, latched)
        self.node.create_subscription(DiagnosticArray, contract.STATUS.name, self._on_status,
                                      latched)
        self.start_client = self.node.create_client(
            Trigger, f'{contract.CONTROLLER}/{contract.START_SERVICE}')

    def _on_diagnostics(self, msg) -> None:
        # Another publisher's values need not be JSON: those are left out.
        for index, status in enumerate(msg.status):
            try:
                values = self.conversions.diagnostic_values(msg, index)
            except ValueError:
                continue
            self.diagnostics[status.name.rsplit('/', 1)[-1]] = values

    def _on_status(self, msg) -> None:
        try:
            self.status = self.conversions.diagnostic_values(msg)
        except ValueError:
            pass

    def spin(self, seconds: float = 0.05) -> None:
        self.executor.spin_once(timeout_sec=seconds)
        if _SIGNALS:
            raise _Interrupted()

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


def _monitor_name(fqn: str) -> bool:
    return fqn.rsplit('/', 1)[-1].startswith(MONITOR_PREFIX)


def _testbed_name(name: str) -> bool:
    return name in TESTBED_NODES or _monitor_name(name)


#: Node names of a rig (as started by a bringup or the launch file).
TESTBED_NODES = ('plant_sim', 'sensor_publisher', 'etfe_estimator', 'adl_controller',
                 'recorder')


def other_rig_nodes(monitor: _Monitor, lockstep: bool, started: bool = False) -> list:
    """Fully qualified names of testbed nodes on the graph that are not this bringup's.

    In the monitor's namespace: every testbed node or bringup monitor but this one (after the
    start, ``started``: a second node of a name this bringup started once). Anywhere on the
    domain, in lockstep: every other publisher of the absolute ``/clock``, which this rig's
    plant simulator owns. A rig's diagnostics (latched) name its nodes even before their
    discovery is complete.
    """
    node = monitor.node
    ours = node.get_fully_qualified_name()
    space = node.get_namespace()
    seen: dict = {}
    for name, namespace in node.get_node_names_and_namespaces():
        fqn = namespace.rstrip('/') + '/' + name
        if namespace == space and _testbed_name(name) and fqn != ours:
            seen[fqn] = seen.get(fqn, 0) + 1
    # Before the start, another bringup's monitor is a rig coming up; after it, a monitor
    # alone starts nothing here (its own check sees the doubled names and refuses).
    found = [fqn for fqn, count in seen.items()
             if (started and count > 1 and not _monitor_name(fqn))
             or (not started and count > 0)]
    if not started:
        prefix = space.rstrip('/') + '/'
        found += [prefix + name for name in monitor.diagnostics
                  if _testbed_name(name) and prefix + name not in found]
    clock = clock_topic(space)
    if lockstep:
        for info in node.get_publishers_info_by_topic(clock):
            fqn = info.node_namespace.rstrip('/') + '/' + info.node_name
            if fqn not in found and not (started and fqn == space.rstrip('/') + '/plant_sim'
                                         and seen.get(fqn) == 1):
                found.append(f'{fqn} (publishes {clock}{_endpoint_owner(info)})')
    return sorted(found)


def _endpoint_owner(info) -> str:
    """', participant <prefix>, pid <n>' for an endpoint whose node is not known (a
    participant that has not said its node names, or a node destroyed while its participant
    lives on): Fast DDS puts the process id's low 16 bits in bytes 4-5 of the GUID prefix."""
    if info.node_name and not info.node_name.startswith('_NODE_'):
        return ''
    gid = bytes(info.endpoint_gid)
    if len(gid) < 12:
        return ''
    pid = int.from_bytes(gid[4:6], 'little')
    here = ' (this process)' if pid == os.getpid() % 65536 else ''
    return f', participant {gid[:12].hex()}, pid {pid} mod 65536{here}'


def check_listen_s(value: float) -> float:
    """``--listen-s`` as given, or ValueError naming it with its allowed range."""
    if not LISTEN_MIN_S <= value <= DISCOVERY_MAX_S:
        raise ValueError(f'--listen-s = {value!r} is not allowed; allowed range '
                         f'[{LISTEN_MIN_S:g}, {DISCOVERY_MAX_S:g}] s')
    return value


def _listen_for_other_rigs(monitor: _Monitor, lockstep: bool,
                           listen_s: float = DISCOVERY_WAIT_S) -> None:
    """Spin for ``listen_s``; if another rig shows, until its node list settles."""
    t0 = time.monotonic()
    found, changed = [], t0
    while True:
        monitor.spin()
        now = time.monotonic()
        current = other_rig_nodes(monitor, lockstep)
        if current != found:
            found, changed = current, now
        if now - t0 >= DISCOVERY_MAX_S or (now - t0 >= listen_s and (
                not found or now - changed >= DISCOVERY_SETTLE_S)):
            return


def refuse_other_rig(monitor: _Monitor, lockstep: bool, started: bool = False) -> None:
    """Raise :class:`OtherRigError` naming the other rig's nodes, if there are any."""
    found = other_rig_nodes(monitor, lockstep, started)
    if found:
        where = monitor.node.get_namespace()
        raise OtherRigError(
            f'another rig is on ROS domain {os.environ.get("ROS_DOMAIN_ID", "0")} (namespace '
            f'{where}{", " + clock_topic(where) if lockstep else ""}): {", ".join(found)}; '
            'one rig per graph: stop it, or use another ROS_DOMAIN_ID or --namespace')


def _check_alive(processes: list, what: str, hooks: BringupHooks | None = None) -> None:
    for proc in processes:
        code = proc.exit_code()
        if code is not None and not (hooks is not None and hooks.may_exit(proc.name)):
            raise BringupError(f'{proc.name} exited with code {code} {what}:\n'
                               f'{proc.log_tail()}')


def _unmatched(monitor: _Monitor, expected: dict) -> list:
    missing = []
    for node, counts in expected.items():
        report = monitor.diagnostics.get(node)
        if report is None:
            missing.append(f'{node}: no diagnostics yet')
            continue
        for key, want in counts.items():
            if (report.get(key) or 0) < want:
                missing.append(f'{node}: {key} matched {report.get(key)} of {want}')
    return missing


def _names_unseen(monitor: _Monitor, processes: list) -> list:
    """The nodes started here that the monitor's graph does not name yet."""
    space = monitor.node.get_namespace()
    names = {name for name, namespace in monitor.node.get_node_names_and_namespaces()
             if namespace == space}
    return [f'{proc.name}: not on the monitor\'s graph yet' for proc in processes
            if proc.name not in names]


def _check_sample_rates(monitor: _Monitor) -> None:
    """Refuse nodes that run at different sample rates (each reports its own)."""
    rates = {node: report.get('sample_rate_hz') for node, report in monitor.diagnostics.items()
             if report.get('sample_rate_hz') is not None}
    if len(set(rates.values())) > 1:
        plant = rates.get('plant_sim')
        raise ValueError('maneuver.sample_rate_hz differs between nodes: ' + ', '.join(
            f'{node} {rate!r} Hz' for node, rate in sorted(rates.items()))
            + (f'; allowed: {plant!r} Hz (the plant\'s) in every node' if plant else ''))


def _stall_suspect(monitor: _Monitor) -> str:
    """Which node a stalled lockstep loop waits for, from the recorder's counts."""
    counts = monitor.diagnostics.get('recorder', {})
    raw = counts.get('count daq/raw') or 0
    meas = counts.get('count sensors/joint_states') or 0
    if monitor.status.get('state') == 'waiting_for_estimate':
        return 'etfe_estimator'
    if meas < raw:
        return 'sensor_publisher'
    if not counts.get('count torque_plan'):
        return 'adl_controller'
    return 'plant_sim or adl_controller (torque_plan/final_until)'


def run_bringup(args, out=sys.stdout, hooks: BringupHooks | None = None, err=None) -> int:
    """Run one maneuver as described by ``args`` (see :func:`build_parser`).

    ``hooks`` (a :class:`BringupHooks`) is called at the stages of the run. Returns the
    maneuver's exit status (:mod:`adl_slew.graph.outcome`: 0, limit exceeded or disturbed),
    with its reasons in one line on ``err`` if given.
    """
    hooks = hooks or BringupHooks()
    cfg = load_config(args.config, *args.params_file)
    config_path = Path(args.config) if args.config else default_config_path()
    plant = cfg.plant.with_changes(**command.plant_changes(args))
    check_listen_s(args.listen_s)
    if not args.min_free_mb >= 0.0:
        raise ValueError(f'--min-free-mb = {args.min_free_mb!r} is not allowed; allowed range '
                         '[0, inf)')
    args.namespace = check_namespace(args.namespace, '--namespace')
    if args.seed < 0:
        raise ValueError(f'seed = {args.seed!r} is not allowed; use an integer in [0, inf)')
    check_estimator_used(args.controller, args.estimator)
    _, testbed_yaml = package_paths()
    # Before any node starts: an unwritable output, an existing one (without --overwrite), a
    # symlink or a full disk is bad input (fault 8).
    from adl_slew.recording.outputs import check_output_path
    min_free = int(args.min_free_mb * 2 ** 20)
    if args.record:
        record = check_output_path(args.record, min_free, args.overwrite, '--record')
    work = make_work_dir(WORK_PREFIX)
    log_dir = Path(args.keep_logs) if args.keep_logs else work
    log_dir.mkdir(parents=True, exist_ok=True)
    if not args.record:
        record = work / 'testbed.mcap'
        try:
            check_output_path(record, min_free, what='--record (temporary)')
        except ValueError:
            remove_work_dir(work)
            raise
    # The recorder writes a new file: the one replaced (--overwrite) goes now.
    record.unlink(missing_ok=True)
    overrides = work / 'overrides.yaml'
    from adl_slew.recording.mcap_files import run_metadata

    run_info = run_metadata(cfg, plant, args.controller, args.estimator, args.seed, args.mode,
                            'adl-slew bringup')
    if args.label:
        run_info['label'] = args.label
    run_info = json.dumps(run_info)
    overrides.write_text(yaml.safe_dump(node_overrides(args, plant, record, run_info)))
    processes = _node_commands(args, config_path, testbed_yaml, overrides, log_dir)
    env = ros_environment()
    # The monitor's participant takes the same discovery profile as the nodes (its own
    # announcements are what lets a starting node find it soon): Fast DDS reads the variable
    # when this process creates its first participant.
    for name in PROFILE_ENV:
        if env.get(name):
            os.environ.setdefault(name, env[name])
    _SIGNALS.clear()
    previous = {sig: signal.signal(sig, _on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    monitor = None
    try:
        monitor = _Monitor(args.namespace)
        # The node processes start now and import while the bringup listens, but wait at
        # their gate: none joins the graph before the listen has found no other rig.
        for proc in processes:
            proc.start(env, gated=True)
        # One rig per graph: listen first, and let no node join if another rig is there.
        _listen_for_other_rigs(monitor, args.mode == 'lockstep', args.listen_s)
        refuse_other_rig(monitor, args.mode == 'lockstep')
        for proc in processes:
            proc.release()
        hooks.on_started(processes)
        wall = _run_maneuver(monitor, processes, args, hooks)
        hooks.on_maneuver_done(processes, monitor)
        codes = stop_all(processes)
        monitor.close()
        monitor = None
        bad = [p for p in processes if codes[p.name] != 0 and not hooks.may_exit(p.name)]
        cut = [p.name for p in processes if p.teardown_cut_short()]
        hooks.on_stopped(codes, cut)
        if cut and err is not None:
            print(f'adl-slew bringup: note: rclpy\'s teardown hung in {", ".join(cut)} after '
                  'the maneuver, the outputs closed first; its stacks are in its log, and '
                  'its exit status is below if it is not 0', file=err)
        unclean = '; '.join(f'{p.name} exited with code {codes[p.name]} on shutdown:\n'
                            f'{p.log_tail()}' for p in bad)
        from adl_slew.recording.mcap_files import maneuver_result, read_recording

        from adl_slew.graph.outcome import outcome

        # The maneuver is over and the recorder closes its file before rclpy's teardown
        # (the part that has hung): a node that did not exit cleanly does not take the
        # run's figures with it, but it is reported (ShutdownError).
        try:
            recording = read_recording(record, args.namespace or '/')
        except Exception as exc:  # noqa: BLE001 - the unclean exit is the news
            if bad:
                raise BringupError(f'{unclean}\n(and the recording: {exc})') from exc
            raise
        result = maneuver_result(recording, cfg, plant, args.controller, args.seed)
        summary = result.summary()
        summary['wall_time_s'] = wall
        hooks.on_summary(summary)
        _print(summary, args.json, out)
        told = outcome(summary, recording.plan_events)
        if bad:
            raise ShutdownError(f'the maneuver ran and its summary is above, but {unclean}',
                                summary, told)
        if told.status and err is not None:
            print(f'adl-slew bringup: {told.message()}', file=err)
        return told.status
    finally:
        stop_all(processes)
        if monitor is not None:
            monitor.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        # The temporary recording, overrides and logs (--keep-logs: elsewhere) go with it.
        remove_work_dir(work)


def _run_maneuver(monitor: _Monitor, processes: list, args, hooks: BringupHooks) -> float:
    """Wait for readiness, start, wait for done and for the recording; the wall time [s]."""
    contract = monitor.contract
    expected = contract.expected_matches(contract.NODES, recording=True,
                                         lockstep=args.mode == 'lockstep')
    deadline = time.monotonic() + READY_TIMEOUT_S
    while True:
        monitor.spin()
        _check_alive(processes, 'while starting up')
        # Connected: every node reports its endpoints matched, ~/start is served, and the
        # monitor's own graph names every node started here. (The nodes' names travel apart
        # from their endpoints: before they arrive, this rig's own /clock publisher shows
        # without a node, and the check below would take it for another rig's; it did, in
        # 3 of 5 suite runs beside a second suite.)
        missing = _unmatched(monitor, expected) + _names_unseen(monitor, processes)
        if not missing and monitor.start_client.service_is_ready():
            break
        if time.monotonic() > deadline:
            raise BringupError('the graph did not connect within '
                               f'{READY_TIMEOUT_S:g} s: ' + '; '.join(missing or ['~/start']))
    _check_sample_rates(monitor)
    # A rig that came up beside this one since the first check: its controller must never
    # get this bringup's ~/start (nor this one's nodes its plans).
    refuse_other_rig(monitor, args.mode == 'lockstep', started=True)
    servers = monitor.node.count_services(monitor.start_client.srv_name)
    if servers != 1:
        raise OtherRigError(f'{servers} servers of {monitor.start_client.srv_name} on the '
                            'graph; one rig per graph')
    hooks.on_ready(processes, monitor)
    t0 = time.monotonic()
    future = monitor.start_client.call_async(monitor.Trigger.Request())
    while not future.done():
        monitor.spin()
        _check_alive(processes, 'before the maneuver started', hooks)
        if time.monotonic() > t0 + START_TIMEOUT_S:
            raise BringupError('adl_controller did not answer ~/start')
    if not future.result().success:
        raise BringupError(f'adl_controller refused to start: {future.result().message}')
    progress, last_change = None, time.monotonic()
    while monitor.status.get('state') != 'done':
        if monitor.status.get('state') in ('aborted', 'refused'):
            raise ManeuverEndedError(f'adl_controller {monitor.status["state"]} the maneuver: '
                                     f'{monitor.status.get("reason")}')
        monitor.spin()
        hooks.on_spin(processes, monitor)
        _check_alive(processes, 'during the maneuver', hooks)
        counts = monitor.diagnostics.get('recorder', {})
        now_progress = (counts.get('count ground_truth/joint_states'),
                        monitor.status.get('state'))
        if now_progress != progress:
            progress, last_change = now_progress, time.monotonic()
        elif time.monotonic() - last_change > STALL_TIMEOUT_S:
            raise BringupError(f'the graph stalled for {STALL_TIMEOUT_S:g} s; waiting for '
                               f'{_stall_suspect(monitor)} (recorded: {counts})')
    wall = time.monotonic() - t0
    samples = monitor.status.get('samples')
    deadline = time.monotonic() + FLUSH_TIMEOUT_S
    while True:
        monitor.spin()
        _check_alive(processes, 'after the maneuver', hooks)
        if any(p.name == 'recorder' and p.exit_code() is not None for p in processes):
            return wall  # killed by a fault (allowed by the hooks): nothing more to wait for
        counts = monitor.diagnostics.get('recorder', {})
        if (counts.get('last_status_state') == 'done'
                and all((counts.get('count ' + t) or 0) >= samples
                        for t in ('ground_truth/joint_states', 'sensors/joint_states'))):
            # The nodes' last counter changes reach `diagnostics` within one report period
            # (0.05 s) and the file within one recorder poll: wait for them too, so that
            # the recording's counters are final.
            grace = time.monotonic() + DIAGNOSTICS_GRACE_S
            while time.monotonic() < grace:
                monitor.spin(0.02)
            return wall
        if time.monotonic() > deadline:
            raise BringupError(f'recorder did not record the whole maneuver: {counts}')


def _print(summary: dict, as_json: bool, out) -> None:
    if as_json:
        print(json.dumps(summary), file=out)
        return
    for key, value in summary.items():
        print(f'{key:28s} {value}', file=out)


def cmd_bringup(args) -> int:
    """Run :func:`run_bringup`; exit status 0 for a maneuver within its limit and undisturbed,
    3 if it exceeded its limit, 4 if it was disturbed (:mod:`adl_slew.graph.outcome`), 5 if
    another rig is on the graph (no node of this rig joined it, or this rig's nodes stopped before
    ``~/start``), 2 for bad input, 1 if a node fails (also one that does not exit cleanly
    after the maneuver: the summary is printed first; 3 if that maneuver exceeded its limit),
    130 if interrupted (every node is stopped in all cases)."""
    try:
        return run_bringup(args, err=sys.stderr)
    except (ValueError, FileNotFoundError) as exc:
        print(f'adl-slew bringup: error: {exc}', file=sys.stderr)
        return 2
    except OtherRigError as exc:
        print(f'adl-slew bringup: refused: {exc}', file=sys.stderr)
        return OTHER_RIG_STATUS
    except ManeuverEndedError as exc:
        from adl_slew.graph.outcome import DISTURBED
        print(f'adl-slew bringup: {exc}', file=sys.stderr)
        return DISTURBED
    except ShutdownError as exc:
        from adl_slew.graph.outcome import LIMIT_EXCEEDED
        print(f'adl-slew bringup: {exc}', file=sys.stderr)
        if exc.outcome.status == LIMIT_EXCEEDED:
            print(f'adl-slew bringup: {exc.outcome.message()}', file=sys.stderr)
            return LIMIT_EXCEEDED
        if exc.outcome.status:
            print('adl-slew bringup: the maneuver was also disturbed: '
                  + '; '.join(exc.outcome.reasons), file=sys.stderr)
        return 1
    except BringupError as exc:
        print(f'adl-slew bringup: {exc}', file=sys.stderr)
        return 1
    except (KeyboardInterrupt, _Interrupted):
        print('adl-slew bringup: interrupted; all nodes stopped', file=sys.stderr)
        return 130


def main(argv=None) -> int:
    """Entry point of ``adl-slew bringup`` (``argv`` without the word ``bringup``)."""
    return cmd_bringup(build_parser().parse_args(argv))


if __name__ == '__main__':
    sys.exit(main())
