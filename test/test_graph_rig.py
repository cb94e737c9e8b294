"""One rig per graph and no hidden nodes, on the real node processes.

A second ``adl-slew bringup`` on the domain of a running one is refused by name (exit
status 5) and starts nothing; the first finishes its maneuver as usual. Every node of a
running graph is one of the README's and answers a parameter list; a ``__node`` remap of the
recorder names one node only."""
import io
import json
import os
import signal
import subprocess
import sys
import time

import pytest

pytest.importorskip('rclpy')
pytest.importorskip('mcap_ros2')

from adl_slew.graph import bringup  # noqa: E402
from adl_slew.graph.bringup import OTHER_RIG_STATUS, node_pids, ros_environment  # noqa: E402
from conftest import DOMAIN_ID  # noqa: E402

ENV = ros_environment(domain_id=DOMAIN_ID)
RUN_TIMEOUT_S = 600
#: Generous: a parameter list answers in milliseconds on an idle machine.
PARAM_TIMEOUT_S = 10.0
NAMES_TIMEOUT_S = 60.0


def bringup_cmd(*args) -> list:
    return [sys.executable, '-m', 'adl_slew.graph.bringup', *args]


def wait_for(condition, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f'timed out waiting for {what}'
        time.sleep(0.05)


class _SecondRig(bringup.BringupHooks):
    """Runs a second bringup on the domain while the first is connected, before its start."""

    def __init__(self):
        self.second = None
        self.pids = None

    def on_ready(self, processes, monitor):
        self.pids = sorted(p.popen.pid for p in processes)
        self.second = subprocess.run(bringup_cmd('--controller', 'bang_bang', '--json'),
                                     env=ENV, capture_output=True, text=True,
                                     timeout=RUN_TIMEOUT_S)
        # It started nothing: the node processes are the first rig's.
        self.after = sorted(node_pids(DOMAIN_ID))


def test_second_bringup_is_refused_by_name_and_the_first_finishes(monkeypatch, tmp_path):
    from adl_slew.core.params import load_config
    from adl_slew.core.simulate import simulate

    for key, value in ENV.items():
        monkeypatch.setenv(key, value)
    hooks = _SecondRig()
    logs = tmp_path / 'logs'
    args = bringup.build_parser().parse_args(['--controller', 'adl', '--json', '--keep-logs',
                                              str(logs)])
    out = io.StringIO()
    status = bringup.run_bringup(args, out=out, hooks=hooks)
    second = hooks.second
    assert second.returncode == OTHER_RIG_STATUS, second.stderr
    assert 'another rig is on ROS domain' in second.stderr
    # It names the first rig's nodes it has seen in its listening window: on a loaded
    # machine a node's name can be discovered later than the window, so not always all five.
    named = [name for name in bringup.TESTBED_NODES if f'/{name}' in second.stderr]
    assert named, second.stderr
    assert second.stdout == ''
    assert hooks.after == hooks.pids
    # The first rig is unharmed: its maneuver is the offline one, its exit status 0, and
    # its controller got one ~/start, its own.
    summary = json.loads(out.getvalue())
    ref = simulate(load_config(), 'adl', seed=0).summary()
    assert status == 0
    assert summary['flags'] == ref['flags']
    assert summary['switch_times_s'] == pytest.approx(ref['switch_times_s'], abs=1e-12)
    assert (logs / 'adl_controller.log').read_text().count('driver armed (') == 1
    assert node_pids(DOMAIN_ID) == []


class _ParameterProbe(bringup.BringupHooks):
    """At readiness: every node on the graph and whether it answers a parameter list."""

    def __init__(self):
        self.nodes = None
        self.answers = {}

    def on_ready(self, processes, monitor):
        from rcl_interfaces.srv import ListParameters

        node = monitor.node
        # The graph is ready (every topic matched) before every node's name has been
        # discovered on a loaded machine: wait for the names, with a deadline.
        deadline = time.monotonic() + NAMES_TIMEOUT_S
        while (not set(bringup.TESTBED_NODES) <= set(node.get_node_names())
               and time.monotonic() < deadline):
            monitor.spin(0.05)
        self.nodes = sorted(node.get_node_names_and_namespaces())
        for name, namespace in self.nodes:
            if name == node.get_name():
                continue
            fqn = namespace.rstrip('/') + '/' + name
            client = node.create_client(ListParameters, fqn + '/list_parameters')
            future = client.call_async(ListParameters.Request())
            deadline = time.monotonic() + PARAM_TIMEOUT_S
            while not future.done() and time.monotonic() < deadline:
                monitor.spin(0.05)
            self.answers[fqn] = (list(future.result().result.names) if future.done()
                                 else None)
            node.destroy_client(client)
        raise _Done()


class _Done(Exception):
    pass


def test_every_node_is_listed_and_answers_a_parameter_list(monkeypatch):
    for key, value in ENV.items():
        monkeypatch.setenv(key, value)
    probe = _ParameterProbe()
    args = bringup.build_parser().parse_args(['--controller', 'adl'])
    with pytest.raises(_Done):
        bringup.run_bringup(args, out=io.StringIO(), hooks=probe)
    names = [name for name, _ in probe.nodes]
    monitor = [n for n in names if n.startswith(bringup.MONITOR_PREFIX)]
    assert len(monitor) == 1
    # Exactly the README's node table, each once, plus the bringup's own monitor.
    assert sorted(set(names) - set(monitor)) == sorted(bringup.TESTBED_NODES)
    assert len(names) == len(bringup.TESTBED_NODES) + 1
    for fqn, answer in probe.answers.items():
        assert answer is not None, f'{fqn} did not answer list_parameters'
        assert 'use_sim_time' in answer, (fqn, answer)
    assert node_pids(DOMAIN_ID) == []


def test_a_node_remap_of_the_recorder_names_one_node(tmp_path, context):
    import rclpy

    from adl_slew.core.params import default_config_path

    _, testbed = bringup.package_paths()
    argv = [sys.executable, '-m', 'adl_slew.nodes.recorder', '--ros-args', '--params-file',
            str(default_config_path()), '--params-file', str(testbed), '-p',
            f'output_path:={tmp_path / "r.mcap"}', '-r', '__node:=bench_recorder']
    proc = subprocess.Popen(argv, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            start_new_session=True)
    node = rclpy.create_node('remap_probe', context=context)
    try:
        def names():
            return [n for n, _ in node.get_node_names_and_namespaces() if n != 'remap_probe']

        wait_for(lambda: 'bench_recorder' in names() or proc.poll() is not None, 60,
                 'the recorder to join')
        assert proc.poll() is None, proc.communicate()[0]
        # Discovery of any second node of the process has had as long as the first.
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            time.sleep(0.05)
        assert names() == ['bench_recorder']
    finally:
        node.destroy_node()
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
        output = proc.communicate(timeout=30)[0]
    assert proc.returncode == 0, output


class _ClockProbe(bringup.BringupHooks):
    """At readiness: the publishers of the absolute and of the rig's clock topic."""

    def on_ready(self, processes, monitor):
        node = monitor.node
        self.clock = {topic: sorted(f'{i.node_namespace}/{i.node_name}'
                                    for i in node.get_publishers_info_by_topic(topic))
                      for topic in ('/clock', '/rig_a/clock')}
        self.clock_subscribers = node.count_subscribers('/rig_a/clock')


def test_a_namespaced_lockstep_rig_runs_on_its_own_clock(monkeypatch):
    from adl_slew.core.params import load_config
    from adl_slew.core.simulate import simulate

    for key, value in ENV.items():
        monkeypatch.setenv(key, value)
    probe = _ClockProbe()
    out = io.StringIO()
    args = bringup.build_parser().parse_args(['--controller', 'adl', '--namespace', 'rig_a',
                                              '--json'])
    assert bringup.run_bringup(args, out=out, hooks=probe) == 0
    assert probe.clock == {'/clock': [], '/rig_a/clock': ['/rig_a/plant_sim']}
    # Every node on simulation time follows it (the four but plant_sim, which owns it).
    assert probe.clock_subscribers >= 4
    summary = json.loads(out.getvalue())
    ref = simulate(load_config(), 'adl', seed=0).summary()
    assert summary['switch_times_s'] == pytest.approx(ref['switch_times_s'], abs=1e-12)
    assert node_pids(DOMAIN_ID) == []
