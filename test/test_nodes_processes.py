"""Each executable, given a bad parameter, logs the core's message naming it and exits with
status 2 (as ``adl-slew`` does for bad input)."""
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip('rclpy')

from adl_slew.graph.bringup import ros_environment  # noqa: E402
from conftest import DOMAIN_ID  # noqa: E402

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'table1.yaml'


@pytest.mark.parametrize('executable, parameter, value, message', [
    ('plant_sim', 'plant.beam_length_m', '-1.0', 'allowed range (0.0, 100.0]'),
    ('plant_sim', 'clock_period_s', '-1.0', 'allowed range [0.0, 1.0]'),
    ('sensor_publisher', 'sensors.adc_bits', '64', 'allowed range [2, 32]'),
    ('etfe_estimator', 'estimator.name', 'fft', "choose one of ['etfe', 'model_fit']"),
    ('adl_controller', 'controller_name', 'pid', 'choose one of'),
    ('adl_controller', 'controller.dl_ratio', '0.9', 'allowed range (0.0, 0.5]'),
    ('recorder', 'flush_period_s', '-1.0', 'allowed range (0.0, 60.0]'),
])
def test_bad_parameter_exits_non_zero_naming_it(executable, parameter, value, message, tmp_path):
    cmd = [sys.executable, '-m', f'adl_slew.nodes.{executable}', '--ros-args',
           '--params-file', str(CONFIG), '-p', f'{parameter}:={value}',
           '-p', f'output_path:={tmp_path / "x.mcap"}']
    done = subprocess.run(cmd, env=ros_environment(domain_id=DOMAIN_ID), cwd=tmp_path,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    assert parameter in done.stderr and message in done.stderr, done.stderr


def test_lockstep_controller_needs_simulation_time(tmp_path):
    cmd = [sys.executable, '-m', 'adl_slew.nodes.adl_controller', '--ros-args',
           '--params-file', str(CONFIG), '-p', 'mode:=lockstep']
    done = subprocess.run(cmd, env=ros_environment(domain_id=DOMAIN_ID), cwd=tmp_path,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and 'use_sim_time' in done.stderr, done.stderr


def _started(tmp_path):
    """A plant_sim process that is spinning: its own start line is in its own log (written
    from the spin loop, so the stop-signal handlers, installed before the node, are in place;
    a node name on the graph could be another process's)."""
    from adl_slew.graph.bringup import NodeProcess

    proc = NodeProcess('plant_sim', [sys.executable, '-m', 'adl_slew.nodes.plant_sim',
                                     '--ros-args', '--params-file', str(CONFIG),
                                     '-p', 'mode:=realtime'], tmp_path / 'plant_sim.log')
    proc.start(ros_environment(domain_id=DOMAIN_ID))
    deadline = time.monotonic() + 60.0
    while 'realtime plant at' not in proc.log_tail():
        assert proc.exit_code() is None and time.monotonic() < deadline, proc.log_tail()
        time.sleep(0.1)
    return proc


def _exit_code(proc, timeout_s: float = 60.0):
    deadline = time.monotonic() + timeout_s
    while proc.exit_code() is None:
        assert time.monotonic() < deadline, proc.log_tail()
        time.sleep(0.05)
    return proc.exit_code()


def test_sigint_then_sigterm_is_a_clean_stop(tmp_path):
    """What ``adl-slew bringup`` and ``ros2 launch`` send (SIGINT, then SIGTERM after a
    deadline) ends a node with exit code 0 whenever the SIGTERM comes: the handlers stay
    installed through the shutdown and the interpreter's teardown (a SIGTERM during a slow
    teardown on a loaded machine once killed a cleanly exiting node, code -15)."""
    proc = _started(tmp_path)
    proc.signal_group(signal.SIGINT)
    time.sleep(0.2)
    proc.signal_group(signal.SIGTERM)
    assert _exit_code(proc) == 0, proc.log_tail()


def test_the_third_stop_signal_is_obeyed_at_once():
    from adl_slew.nodes.base import SIGNALS_TO_FORCE, StopSignals

    forced = []
    stop = StopSignals(force=forced.append)
    assert not stop
    stop(signal.SIGINT)
    stop(signal.SIGTERM)
    assert stop and forced == [] and SIGNALS_TO_FORCE == 3
    stop(signal.SIGINT)
    assert forced == [signal.SIGINT]


def test_fifo_priority_is_given_to_every_thread_or_refused_with_the_reason():
    """``realtime_priority``'s mechanism, in a process of its own (never this one): either
    every thread (those started before, and one started after) runs SCHED_FIFO at the
    priority, or the call says why not and the threads stay on the normal scheduler."""
    code = '''if True:
        import os, threading, time
        from adl_slew.nodes.base import set_fifo_priority
        stop = threading.Event()
        before = threading.Thread(target=stop.wait); before.start()
        why = set_fifo_priority(7)
        after = threading.Thread(target=stop.wait); after.start()
        time.sleep(0.1)
        tids = sorted(int(t) for t in os.listdir('/proc/self/task'))
        policies = {os.sched_getscheduler(t) for t in tids}
        priorities = {os.sched_getparam(t).sched_priority for t in tids}
        stop.set()
        print(repr(why), len(tids), sorted(policies), sorted(priorities))
    '''
    done = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    why, count, policies, priorities = done.stdout.split(' ', 3)
    assert int(count) >= 3
    import os
    if why == 'None':
        assert policies == f'[{os.SCHED_FIFO}]' and priorities.strip() == '[7]'
    else:
        assert 'PermissionError' in why or 'Operation not permitted' in why, why
        assert str(os.SCHED_FIFO) not in policies


HANGING_TEARDOWN = '''
import ctypes, sys
import adl_slew.nodes.base as base
from adl_slew.nodes.recorder import Recorder
real = base.make_executor


class Hanging:
    """The executor, whose shutdown never returns and holds the GIL: a C call that does not
    release it (ctypes.PyDLL), as the EventsExecutor's hang did."""

    def __init__(self, executor):
        self._executor = executor

    def __getattr__(self, name):
        return getattr(self._executor, name)

    def shutdown(self, *args, **kwargs):
        ctypes.PyDLL(None).sleep(3600)


base.make_executor = lambda name=None: Hanging(real(name))
sys.exit(base.run(Recorder, ['recorder'] + sys.argv[1:]))
'''


def test_a_hung_teardown_ends_on_its_own_after_the_recording_is_finished(tmp_path):
    """rclpy's teardown hung in 1-3 of 45 bringups (the EventsExecutor's remove_node or
    shutdown, holding the GIL); here the recorder's executor.shutdown() is made to hang in a
    C call that holds the GIL. After SIGINT the MCAP file is finished (summary, footer)
    first, every thread's stack is written after SHUTDOWN_TRACE_S, and the process ends by
    itself with status 0 after SHUTDOWN_EXIT_S, which no Python thread could have done."""
    from mcap.reader import make_reader

    from adl_slew.graph.bringup import NodeProcess
    from adl_slew.nodes.base import SHUTDOWN_EXIT_S

    out = tmp_path / 'run.mcap'
    proc = NodeProcess('recorder', [sys.executable, '-c', HANGING_TEARDOWN, '--ros-args',
                                    '--params-file', str(CONFIG),
                                    '-p', f'output_path:={out}'], tmp_path / 'recorder.log')
    proc.start(ros_environment(domain_id=DOMAIN_ID))
    try:
        deadline = time.monotonic() + 60.0
        while 'recording' not in proc.log_tail():
            assert proc.exit_code() is None and time.monotonic() < deadline, proc.log_tail()
            time.sleep(0.1)
        proc.popen.send_signal(signal.SIGINT)
        deadline = time.monotonic() + 60.0
        while 'recorder: wrote' not in proc.log_tail():
            assert time.monotonic() < deadline, proc.log_tail()
            time.sleep(0.1)
        written = time.monotonic()
        with out.open('rb') as f:
            assert make_reader(f).get_summary() is not None
        # No signal from here on: the process ends by itself (or the test fails).
        assert proc.popen.wait(timeout=60) == 0, proc.log_tail()
        assert time.monotonic() - written >= SHUTDOWN_EXIT_S - 1.0
        log = proc.log_path.read_text()
        assert 'Timeout (0:00:0' in log and 'in shutdown' in log, log[-2000:]
    finally:
        proc.popen.kill()
        proc.popen.wait(timeout=30)


EXIT_TIMER = '''
import ctypes, sys, time
from adl_slew.nodes.base import exit_after
disarm = exit_after(0.5, 7)
assert disarm is not None
if sys.argv[1] == 'disarm':
    disarm()
    time.sleep(1.0)
    sys.exit(3)
ctypes.PyDLL(None).sleep(30)  # a C call that holds the GIL
sys.exit(4)
'''


@pytest.mark.parametrize('how, status', [('hang', 7), ('disarm', 3)])
def test_the_exit_timer_ends_a_gil_holding_hang_and_can_be_disarmed(how, status):
    done = subprocess.run([sys.executable, '-c', EXIT_TIMER, how], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == status, done.stderr
