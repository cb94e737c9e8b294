"""Fuzz of every subscribed topic of the node processes: sensor_publisher, etfe_estimator,
the recorder, adl_controller and plant_sim (real-time mode, each in a namespace of its own so that
none feeds another), sent stamps 0, negative, at the end of the stamp range, far past and
future, NaN and inf values, wrong names and frame ids, unreadable bytes, bursts at 10 kHz
and a second publisher on every topic.

Each node must stay alive and responsive (a parameter get after every case answers within
``ANSWER_S``, generous for a loaded two-core machine; the reply also tells that the node
has taken what came before it, its executor working in arrival order), grow by less than
``RSS_GROWTH_MB`` and exit with status 0 within ``STOP_S`` of a SIGINT. Asserted on counts
and flags, never on how soon anything arrives. adl_controller is fuzzed idle: what its
inputs do to a running maneuver is its own tests' subject.
"""
import argparse
import json
import math
import signal
import sys
import time

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from rcl_interfaces.srv import GetParameters  # noqa: E402

from adl_slew import contract  # noqa: E402
from adl_slew.core.params import default_config_path, load_config  # noqa: E402
from adl_slew.core.plan import TorquePlan  # noqa: E402
from adl_slew.graph.bringup import (NodeProcess, node_overrides, package_paths,  # noqa: E402
                                    ros_environment)
from adl_slew.nodes import conversions, ros_qos  # noqa: E402
from conftest import DOMAIN_ID  # noqa: E402

ENV = ros_environment(domain_id=DOMAIN_ID)
CFG = load_config()
NS = contract.NS_PER_S
MS = 1_000_000
ANSWER_S = 10.0
RSS_GROWTH_MB = 50.0
STOP_S = 15.0
START_S = 120.0
WAIT_S = 60.0
#: The nodes, the namespace each runs in, and the topics each subscribes to.
NODES = {
    contract.SENSORS: ('fuzz_sensors', (contract.DAQ_RAW,)),
    contract.ESTIMATOR: ('fuzz_estimator', (contract.MEASUREMENT, contract.STATUS)),
    contract.RECORDER: ('fuzz_recorder', contract.RECORDED),
    contract.CONTROLLER: ('fuzz_controller', (contract.MEASUREMENT, contract.ESTIMATE)),
    contract.PLANT: ('fuzz_plant', (contract.TORQUE_PLAN,)),
}
#: A writer the node's reader cannot match (best effort on a reliable stream): reported as
#: ``unmatched_publishers`` (what rclpy's default QoS event handler would have logged).
UNMATCHED = {contract.SENSORS: contract.DAQ_RAW}
YEAR_NS = 365 * 86400 * NS
#: The input tracker's counts every stream reader must show after the fuzz.
INPUT_COUNTS = ('future', 'jumps', 'long_gaps', 'rate_mismatch')
#: How far behind the wall clock the 10 kHz case is stamped [s]: further than any stamp the
#: cases before it had (each case is stamped from the time it is sent, and a parameter get
#: after each takes less than ``ANSWER_S``).
BEHIND_S = 3 * ANSWER_S
RNG = np.random.default_rng(11)


# ----------------------------------------------------------------------------- messages
def sample(entry, stamp_ns, torque=0.0, value=0.001):
    """A well-formed sample of a stream topic."""
    if entry is contract.DAQ_RAW:
        return contract.daq_raw_cdr(stamp_ns, 1000, value * CFG.sensors.gauge_gain_v_per_n_m,
                                    torque)
    return contract.joint_state_values_cdr(stamp_ns, 0.0, 0.0, value, torque)


def unreadable_bytes(valid: bytes) -> list:
    """Bytes no reader can take: one byte, header only, cut short, huge sequence lengths,
    random. (An empty payload is never delivered by Fast DDS, nor acknowledged, which stalls
    that writer's reliable stream: see :meth:`Fuzzer.send_empty`.)"""
    out = [b'\x00', b'\x00\x01\x00\x00', valid[:len(valid) // 2],
           b'\x00\x01\x00\x00' + b'\xff' * 64, b'\x00\x00\x00\x00' + b'\xff' * 64]
    out += [bytes(RNG.integers(0, 256, int(RNG.integers(4, 400)), dtype=np.uint8))
            for _ in range(8)]
    return out


def stream_cases(entry, t0_ns):
    """(name, messages, how many of them cannot be read as this topic's samples)."""
    base = [sample(entry, t0_ns + k * MS) for k in range(200)]
    end = t0_ns + 200 * MS
    odd_stamps = [0, -2 ** 31 * NS, (2 ** 31 - 1) * NS + NS - 1, end - 10 * YEAR_NS,
                  end + 10 * YEAR_NS, end + 500 * MS, end + 2 * NS]
    if entry is contract.DAQ_RAW:
        names = list(contract.DAQ_NAMES)
        wrong = [contract.joint_state_cdr(end, ['a', 'b', 'c'], [1.0, 2.0, 3.0]),
                 contract.joint_state_cdr(end, names[:1], [1.0]),
                 contract.joint_state_cdr(end, names, [1.0, 2.0]),
                 contract.joint_state_cdr(end, names, [math.nan, 0.0, 0.0]),
                 contract.joint_state_cdr(end, names, [math.inf, 0.0, 0.0]),
                 contract.joint_state_cdr(end, names, [1.5, 0.0, 0.0])]
        framed = contract.joint_state_cdr(end + MS, names, [1000.0, 0.0, 0.0],
                                          frame_id='map')
    else:
        names = list(contract.JOINT_NAMES)
        wrong = [contract.joint_state_cdr(end, ['a', 'b'], [0.0, 0.0], [0.0, 0.0],
                                          [0.0, 0.0]),
                 contract.joint_state_cdr(end, names, [0.0], [0.0], [0.0]),
                 contract.joint_state_cdr(end, names[:1], [0.0], [0.0], [0.0])]
        framed = contract.joint_state_cdr(end + MS, names, [0.0, math.nan], [0.0, math.nan],
                                          [0.0, 0.001], frame_id='base_link')
    non_finite = [sample(entry, end + 2 * MS, torque=math.nan),
                  sample(entry, end + 3 * MS, value=math.nan),
                  sample(entry, end + 4 * MS, value=math.inf, torque=-math.inf),
                  sample(entry, end + 5 * MS, value=1e308, torque=1e308)]
    bad = unreadable_bytes(base[0])
    burst = [sample(entry, end + (10 + k) * MS) for k in range(2000)]
    # Stamped far behind every stamp taken so far (a jump), two samples a period apart (the
    # stream restarts there: a long gap), then a tenth of a period apart: a rate mismatch,
    # whatever came before and however long the cases before took.
    behind = t0_ns - BEHIND_S * NS
    tenth = [sample(entry, behind + k * MS) for k in range(2)]
    tenth += [sample(entry, behind + MS + k * MS // 10) for k in range(1, 1000)]
    # Then the stream again, from now: it restarts there (jump, long gap) and is taken.
    after = t0_ns
    return [
        # The estimator's first sample: stamp 0 with a torque (a maneuver "starts" there).
        ('stamp_0_with_torque', [sample(entry, 0, torque=0.01)], 0),
        ('stream', base, 0),
        ('odd_stamps', [sample(entry, s, torque=0.01) for s in odd_stamps], 0),
        ('wrong_names_and_values', wrong, len(wrong)),
        ('wrong_frame_id', [framed], 0),
        ('non_finite', non_finite, 0),
        ('unreadable', bad, len(bad)),
        ('burst_10khz', burst, 0),
        ('stamps_at_10khz', tenth, 0),
        ('stream_again', [sample(entry, after + k * MS) for k in range(200)], 0),
    ]


def status_msg(values, raw_values=None, statuses=1):
    msg = DiagnosticArray()
    msg.header.stamp = conversions.to_time(time.time_ns())
    for _ in range(statuses):
        status = DiagnosticStatus(name='fuzz')
        status.values = ([KeyValue(key=k, value=v) for k, v in raw_values.items()]
                         if raw_values is not None else
                         [KeyValue(key=k, value=v) for k, v in contract.encode_values(values)])
        msg.status.append(status)
    return msg


def event_cases(entry):
    """Cases of a DiagnosticArray topic: (name, messages, how many are not statuses)."""
    not_json = [status_msg(None, {'state': 'done {'}),
                status_msg(None, {'state': '[' * 100000 + ']' * 100000}),
                DiagnosticArray()]
    odd = [status_msg({'state': [1, 2], 'maneuver_start_ns': 'x', 'n_samples': -1}),
           status_msg({'state': None, 'omega_1_rad_s': math.nan, 'n_samples': 2 ** 62}),
           status_msg({'k%d' % i: i for i in range(100)}, statuses=50)]
    stamps = []
    for stamp in (0, -2 ** 31 * NS, (2 ** 31 - 1) * NS):
        msg = status_msg({'state': 'idle'})
        msg.header.stamp = conversions.to_time(stamp)
        stamps.append(msg)
    raw = unreadable_bytes(contract.diagnostic_array_cdr(0, 'x', {'state': 'idle'}))
    burst = [contract.diagnostic_array_cdr(time.time_ns(), entry.name, {'state': 'idle'})
             for _ in range(entry.qos_profile.depth)]
    return [('not_a_status', not_json, len(not_json)), ('odd_values', odd, 0),
            ('odd_stamps', stamps, 0), ('unreadable', raw, 0), ('burst_10khz', burst, 0)]


def plan_cases(entry):
    if entry is contract.FINAL_UNTIL:
        good = [contract.time_cdr(s) for s in (0, (2 ** 31 - 1) * NS, time.time_ns())]
    else:
        good = [contract.plan_cdr(s, TorquePlan((0, 10), (0.15, 0.0)), 1000.0)
                for s in (0, (2 ** 31 - 1) * NS, time.time_ns())]
        good.append(contract.plan_cdr(0, TorquePlan((0, 10), (math.nan, 0.0)), 1000.0))
    return [('odd_values', good, 0), ('unreadable', unreadable_bytes(good[0]), 0)]


def cases_of(entry, t0_ns):
    if entry.qos == 'stream' and entry.type_name == contract.JOINT_STATE:
        return stream_cases(entry, t0_ns)
    if entry.type_name == contract.DIAGNOSTIC_ARRAY:
        return event_cases(entry)
    return plan_cases(entry)


# ----------------------------------------------------------------------------- processes
def rss_mb(pid: int) -> float:
    with open(f'/proc/{pid}/status') as stream:
        for line in stream:
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    raise AssertionError(f'no VmRSS for {pid}')


def node_process(name: str, namespace: str, tmp_path) -> NodeProcess:
    run = argparse.Namespace(controller='adl', estimator=None, mode='realtime', seed=0)
    overrides = tmp_path / f'{name}.yaml'
    overrides.write_text(yaml.safe_dump(node_overrides(run, CFG.plant,
                                                       tmp_path / 'fuzz.mcap')))
    argv = [sys.executable, '-m', f'adl_slew.nodes.{name}', '--ros-args',
            '--params-file', str(default_config_path()), '--params-file',
            str(package_paths()[1]), '--params-file', str(overrides),
            '-r', f'__ns:=/{namespace}']
    return NodeProcess(name, argv, tmp_path / f'{name}.log')


class Fuzzer:
    """Two publishers per topic of every node, its diagnostics, parameter gets."""

    def __init__(self):
        from rclpy.executors import SingleThreadedExecutor

        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=DOMAIN_ID)
        self.node = rclpy.create_node('fuzzer', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.pubs = {}
        self.diagnostics = {}
        self.clients = {}
        latched = ros_qos.qos_profile(contract.QOS['latched'],
                                      depth=contract.LATCHED_READER_DEPTH)
        for name, (namespace, topics) in NODES.items():
            for entry in topics:
                self.pubs[(name, entry.name)] = [
                    self.node.create_publisher(ros_qos.msg_type(entry),
                                               f'/{namespace}/{entry.name}',
                                               ros_qos.profile(entry))
                    for _ in range(2)]
            self.clients[name] = self.node.create_client(
                GetParameters, f'/{namespace}/{name}/get_parameters')
            self.node.create_subscription(
                DiagnosticArray, f'/{namespace}/{contract.DIAGNOSTICS.name}',
                lambda msg, name=name: self._on_diagnostics(name, msg), latched)
        self.unmatched = [
            self.node.create_publisher(ros_qos.msg_type(entry), f'/{NODES[name][0]}/{entry.name}',
                                       ros_qos.qos_profile(entry.qos_profile, reliable=False))
            for name, entry in UNMATCHED.items()]

    def _on_diagnostics(self, name, msg):
        for index, status in enumerate(msg.status):
            if status.name.rsplit('/', 1)[-1] == name:
                self.diagnostics[name] = conversions.diagnostic_values(msg, index)

    def spin_until(self, condition, what, timeout_s=WAIT_S):
        deadline = time.monotonic() + timeout_s
        while not condition():
            assert time.monotonic() < deadline, f'timed out: {what}'
            self.executor.spin_once(timeout_sec=0.02)

    def answers(self, name) -> float:
        """Seconds a parameter get of ``name`` took (asserted below ``ANSWER_S``)."""
        t0 = time.monotonic()
        future = self.clients[name].call_async(GetParameters.Request(names=['use_sim_time']))
        self.spin_until(future.done, f'{name} answering a parameter get', ANSWER_S)
        assert future.result().values[0].bool_value is False
        return time.monotonic() - t0

    def send(self, name, entry, messages, second: bool, rate_hz=10000.0) -> int:
        """Publish at most at ``rate_hz`` (a burst); how many this writer refused.

        Not waited for until acknowledged: acknowledgements come with the writer's
        heartbeat, every few seconds; meanwhile a reliable writer whose history (the
        topic's depth) is full of unacknowledged messages refuses more (after blocking for
        a while): those were not sent.
        """
        pub = self.pubs[(name, entry.name)][1 if second else 0]
        period = 1.0 / rate_hz
        t0 = time.perf_counter()
        refused = 0
        for i, msg in enumerate(messages):
            while time.perf_counter() < t0 + i * period:
                pass
            try:
                pub.publish(msg)
            except RuntimeError:  # rclpy's RCLError: "cannot publish data"
                refused += 1
        return refused

    def send_empty(self, name, entry) -> None:
        """An empty payload, from a publisher of its own (see :func:`unreadable_bytes`)."""
        namespace = NODES[name][0]
        pub = self.node.create_publisher(ros_qos.msg_type(entry), f'/{namespace}/{entry.name}',
                                         ros_qos.profile(entry))
        self.spin_until(lambda: pub.get_subscription_count() >= 1, 'an empty publisher')
        pub.publish(b'')
        self.node.destroy_publisher(pub)

    def close(self):
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def expected(out) -> dict:
    """What each node's diagnostics must show once it has taken everything it was sent:
    {node: [(what, condition of its values)]} (waited for, then asserted)."""
    readers = {contract.SENSORS: contract.DAQ_RAW.name,
               contract.ESTIMATOR: contract.MEASUREMENT.name}
    checks = {}
    for name, (namespace, topics) in NODES.items():
        single = sorted(e.name for e in topics if e is not contract.DIAGNOSTICS)
        checks[name] = [(f'second_publisher = {single}',
                         lambda v, single=single: v.get('second_publisher') == single)]
        unmatched = ([f'/{namespace}/{UNMATCHED[name].name}'] if name in UNMATCHED else None)
        checks[name].append((f'unmatched_publishers = {unmatched}',
                             lambda v, u=unmatched: v.get('unmatched_publishers') == u))
    for name, stream in readers.items():
        want = out['unreadable'][name]
        checks[name] += [
            (f'bad_messages = {want}', lambda v, want=want: v.get('bad_messages') == want),
            (f'foreign_clock = [{stream}]',
             lambda v, stream=stream: v.get('foreign_clock') == [stream]),
            (f'input {", ".join(INPUT_COUNTS)} counted',
             lambda v: all(v.get('input ' + k, 0) > 0 for k in INPUT_COUNTS))]
    # The stream after the fuzz is calibrated and published again.
    checks[contract.SENSORS].append(('published >= 400', lambda v: v['published'] >= 400))
    # The first sample, stamped 0 with a torque, "started" a maneuver that the real stream
    # then ended by a long gap: given up, nothing filled across it.
    checks[contract.ESTIMATOR].append((
        'maneuvers_given_up >= 1, nothing filled',
        lambda v: v.get('maneuvers_given_up', 0) >= 1 and 'filled' not in v))
    sent = out['sent'][contract.RECORDER]
    for entry in contract.RECORDED:
        key = 'count ' + entry.name
        if entry.qos in ('stream', 'plan'):
            checks[contract.RECORDER].append((f'{key} = {sent[entry.name]}',
                                              lambda v, key=key, n=sent[entry.name]:
                                              v.get(key) == n))
        elif entry is not contract.DIAGNOSTICS:
            # Keep-last 1 or 10 writers: a burst may overwrite what was not yet taken.
            checks[contract.RECORDER].append((f'{key} > 0',
                                              lambda v, key=key: (v.get(key) or 0) > 0))
    checks[contract.RECORDER].append(('bad_status > 0', lambda v: v.get('bad_status', 0) > 0))
    # Nobody armed the driver: every plan refused (off its sample grid, unreadable, or not
    # armed), none executed.
    checks[contract.PLANT].append((
        'plan: refused > 0, revisions 0',
        lambda v: v['plan']['refused'] > 0 and v['plan']['revisions'] == 0))
    return checks


@pytest.fixture(scope='module')
def fuzz(tmp_path_factory):
    """Every case on every subscribed topic of every node; what each node showed; how
    each stopped on SIGINT."""
    tmp_path = tmp_path_factory.mktemp('fuzz')
    procs = {name: node_process(name, namespace, tmp_path)
             for name, (namespace, _) in NODES.items()}
    fuzzer = Fuzzer()
    out = {'sent': {name: {} for name in NODES}, 'unreadable': {name: 0 for name in NODES},
           'cases': 0, 'refused': 0, 'slowest_answer_s': 0.0, 'exit': {}, 'stop_s': {}}
    try:
        for proc in procs.values():
            proc.start(ENV)
        fuzzer.spin_until(lambda: all(c.service_is_ready() for c in fuzzer.clients.values())
                          and all(p.get_subscription_count() >= 1
                                  for pubs in fuzzer.pubs.values() for p in pubs)
                          and set(fuzzer.diagnostics) == set(NODES)
                          and all(fuzzer.diagnostics[name].get(contract.SUBSCRIPTION_KEY
                                                               + entry.name, 0) >= 2
                                  for name, (_, topics) in NODES.items() for entry in topics),
                          'the nodes to start and match both publishers', START_S)
        for name in NODES:
            fuzzer.answers(name)
        out['rss_start_mb'] = {name: rss_mb(p.popen.pid) for name, p in procs.items()}
        for name, (_, topics) in NODES.items():
            for entry in topics:
                for index in range(len(cases_of(entry, 0))):
                    for second in (False, True):
                        # Stamped from now: the stream's stamps follow the wall clock.
                        case, messages, unreadable = cases_of(entry, time.time_ns())[index]
                        refused = fuzzer.send(name, entry, messages, second)
                        out['refused'] += refused
                        for other, proc in procs.items():
                            assert proc.exit_code() is None, (case, other, proc.log_tail())
                        out['slowest_answer_s'] = max(out['slowest_answer_s'],
                                                      fuzzer.answers(name))
                        sent = out['sent'][name]
                        sent[entry.name] = sent.get(entry.name, 0) + len(messages) - refused
                        if entry.qos == 'stream' or entry is contract.STATUS:
                            out['unreadable'][name] += unreadable
                        out['cases'] += 1
                fuzzer.send_empty(name, entry)
                out['cases'] += 1
        out['rss_end_mb'] = {name: rss_mb(p.popen.pid) for name, p in procs.items()}
        checks = expected(out)
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline and not all(
                ok(fuzzer.diagnostics[name]) for name, items in checks.items()
                for _, ok in items):
            fuzzer.executor.spin_once(timeout_sec=0.02)
        out['failed'] = {name: [what for what, ok in items if not ok(fuzzer.diagnostics[name])]
                         for name, items in checks.items()}
        out['diagnostics'] = dict(fuzzer.diagnostics)
    finally:
        for name, proc in procs.items():
            t0 = time.monotonic()
            proc.signal_group(signal.SIGINT)
            while proc.exit_code() is None and time.monotonic() < t0 + STOP_S:
                time.sleep(0.02)
            out['stop_s'][name] = time.monotonic() - t0
            out['exit'][name] = proc.exit_code()
            if proc.exit_code() is None:
                proc.signal_group(signal.SIGKILL)
                proc.popen.wait()
        fuzzer.close()
        out['logs'] = {name: p.log_tail(30) for name, p in procs.items()}
    return out


def test_every_node_stays_responsive_and_bounded(fuzz):
    total = sum(sum(s.values()) for s in fuzz['sent'].values())
    print(f"\nfuzz: {total} messages ({fuzz['refused']} more refused by the fuzzer's own "
          f"writers) in {fuzz['cases']} cases on "
          f"{sum(len(t) for _, t in NODES.values())} subscriptions of {len(NODES)} nodes; "
          f"slowest parameter get {fuzz['slowest_answer_s']:.3f} s; RSS [MB] "
          + ', '.join(f"{n} {fuzz['rss_start_mb'][n]:.0f} -> {fuzz['rss_end_mb'][n]:.0f}"
                      for n in NODES))
    assert fuzz['slowest_answer_s'] < ANSWER_S
    for name in NODES:
        assert fuzz['rss_end_mb'][name] - fuzz['rss_start_mb'][name] < RSS_GROWTH_MB, name


@pytest.mark.parametrize('pause_s', [0.001, 0.05, 0.3, 3.0, ANSWER_S])
def test_the_stream_cases_provoke_every_input_count_however_long_they_take(pause_s):
    # The counts the node checks below ask for come from the stamps of the cases alone: a
    # node's input tracker, fed each case from both publishers at 10 kHz with ``pause_s``
    # between cases (a parameter get's time), counts each of them. Each case is stamped from
    # the time it is sent; before, the rate mismatch came only from one case's stamps
    # overlapping the next's, which a loaded machine's slower answers pulled apart.
    from adl_slew.core.guards import StreamTracker

    tracker = StreamTracker(CFG.maneuver.sample_rate_hz, 0.0, 1.0, 0.1)  # the nodes' defaults
    now_ns = time.time_ns()
    for index in range(len(stream_cases(contract.MEASUREMENT, 0))):
        for _ in range(2):
            _, messages, _ = stream_cases(contract.MEASUREMENT, now_ns)[index]
            for msg in messages:
                try:
                    stamp = conversions.read_joint_state_values_cdr(msg)[0]
                except ValueError:
                    stamp = None
                if stamp is not None:
                    tracker.accept(stamp, now_ns)
                now_ns += MS // 10
            now_ns += int(pause_s * NS)
    assert all(tracker.counts[k] > 0 for k in INPUT_COUNTS), tracker.counts


@pytest.mark.parametrize('name', list(NODES))
def test_the_node_counts_and_flags_what_it_was_sent(fuzz, name):
    values = fuzz['diagnostics'][name]
    shown = {k: v for k, v in values.items() if not k.startswith(('publisher', 'subscription'))}
    # As text: pytest shortens the repr of a long message, which once hid the count missing.
    assert fuzz['failed'][name] == [], (f"{fuzz['failed'][name]} not met; diagnostics "
                                        f"{json.dumps(shown, default=str)}; log:\n"
                                        f"{fuzz['logs'][name]}")


@pytest.mark.parametrize('name', list(NODES))
def test_the_node_stops_on_sigint(fuzz, name):
    assert fuzz['exit'][name] == 0, (fuzz['stop_s'][name], fuzz['logs'][name])
    print(f"\n{name} stopped {fuzz['stop_s'][name]:.2f} s after SIGINT")
