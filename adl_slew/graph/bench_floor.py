"""The transport floor of the node graph: bare rclpy relays in the testbed's topology.

``adl-slew bench --floor`` measures, in the same run as the testbed's figures, what rclpy and
Fast DDS alone cost on this machine for the testbed's loop: a driver process (the plant's
place) publishes one ``sensor_msgs/JointState`` (the size of a ``daq/raw`` sample) per
sample; relay 1 (the sensor publisher's place) and relay 2 (the controller's) pass the raw
bytes on without any work; the driver takes the answer. Three hops, as in the testbed, each
topic also read by passive readers in a fourth process (the recorder's and the estimator's
place), with the contract's QoS (reliable, keep-last 1000) and the EventsExecutor. Nothing
is computed, so the figures are a floor: the testbed cannot be faster than this, and the
ratio of the two says how much of the loop the testbed's own work takes.

- real time: the driver publishes at the sample rate from a steady 1 kHz timer; the figures
  are the fraction of answers that arrive before the next sample and the latency p50/p99/max;
- lockstep: the driver publishes the next sample as soon as the answer to the last one is
  in; the speed is simulated time / wall time at the testbed's 1 kHz sample rate.

Run as ``python -m adl_slew.graph.bench_floor relay|listen|drive ...`` by :func:`measure`.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

#: Topics of the three hops: driver -> relay 1 -> relay 2 -> driver.
HOPS = ('floor/raw', 'floor/measurement', 'floor/command')
#: Passive readers per topic, as in the testbed (recorder; estimator on two of the topics).
LISTENED = {'floor/raw': 1, 'floor/measurement': 2, 'floor/command': 2}


def _qos():
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def _spin(node, until) -> None:
    from rclpy.experimental import EventsExecutor

    executor = EventsExecutor()
    executor.add_node(node)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    while not stop and not until():
        executor.spin_once(timeout_sec=0.05)


def _relay(source: str, target: str) -> None:
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(f'floor_relay_{os.getpid()}')
    pub = node.create_publisher(JointState, target, _qos())
    node.create_subscription(JointState, source, pub.publish, _qos(), raw=True)
    _spin(node, lambda: False)


def _listen() -> None:
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(f'floor_listen_{os.getpid()}')
    keep = [node.create_subscription(JointState, topic, lambda _: None, _qos(), raw=True)
            for topic, n in LISTENED.items() for _ in range(n)]
    _spin(node, lambda: not keep)


def _drive(mode: str, samples: int, rate_hz: float) -> None:
    """Publish ``samples`` samples, print the latencies [ns] and the wall time as JSON."""
    import rclpy
    from rclpy.serialization import serialize_message
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(f'floor_drive_{os.getpid()}')
    pub = node.create_publisher(JointState, HOPS[0], _qos())
    message = JointState(name=['hub_encoder', 'root_gauge'], position=[0.0, 0.0])
    sent: dict = {}
    latency: list = []

    def send(k: int) -> None:
        message.header.stamp.sec, message.header.stamp.nanosec = divmod(k, 1000)
        sent[k] = time.monotonic_ns()
        pub.publish(serialize_message(message))

    def on_answer(data: bytes) -> None:
        from adl_slew.contract import header_stamp_ns

        stamp = header_stamp_ns(data)
        k = stamp // 1_000_000_000 * 1000 + (stamp % 1_000_000_000)
        latency.append((k, time.monotonic_ns() - sent[k]))
        if mode == 'lockstep' and k + 1 < samples:
            send(k + 1)

    node.create_subscription(JointState, HOPS[-1], on_answer, _qos(), raw=True)
    # Wait for the chain and the listeners to connect.
    deadline = time.monotonic() + 30.0
    from rclpy.experimental import EventsExecutor
    executor = EventsExecutor()
    executor.add_node(node)
    while time.monotonic() < deadline and (pub.get_subscription_count() < 2
                                           or node.count_publishers(HOPS[-1]) < 1):
        executor.spin_once(timeout_sec=0.05)
    time.sleep(1.0)
    t0 = time.monotonic_ns()
    if mode == 'lockstep':
        send(0)
    else:
        period_ns = int(1e9 / rate_hz)
        state = {'k': 0}

        def tick() -> None:
            due = (time.monotonic_ns() - t0) // period_ns + 1
            while state['k'] < min(due, samples):
                send(state['k'])
                state['k'] += 1
        node.create_timer(1.0 / rate_hz, tick)
    end = time.monotonic() + samples / rate_hz * 3 + 10.0
    while len(latency) < samples and time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
    wall_ns = time.monotonic_ns() - t0
    print(json.dumps({'mode': mode, 'samples': samples, 'answered': len(latency),
                      'latency_ns': [v for _, v in sorted(latency)], 'wall_ns': wall_ns}))


def measure(mode: str, samples: int = 5000, rate_hz: float = 1000.0, env=None) -> dict:
    """Run the floor chain once; its figures (see the module docstring).

    Returns ``{'mode', 'samples', 'answered', 'on_time_ratio', 'latency_s': {p50, p99, max},
    'speed_ratio'}`` (``on_time_ratio`` in real time, ``speed_ratio`` in lockstep).
    """
    import numpy as np

    cmd = [sys.executable, '-m', 'adl_slew.graph.bench_floor']
    helpers = [subprocess.Popen(cmd + ['relay', HOPS[0], HOPS[1]], env=env,
                                start_new_session=True),
               subprocess.Popen(cmd + ['relay', HOPS[1], HOPS[2]], env=env,
                                start_new_session=True),
               subprocess.Popen(cmd + ['listen'], env=env, start_new_session=True)]
    try:
        done = subprocess.run(cmd + ['drive', mode, str(samples), str(rate_hz)], env=env,
                              capture_output=True, text=True, timeout=samples / rate_hz * 3
                              + 120)
    finally:
        for proc in helpers:
            try:
                os.killpg(proc.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        for proc in helpers:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
    if done.returncode != 0:
        raise RuntimeError(f'floor driver failed ({done.returncode}): {done.stderr[-2000:]}')
    raw = json.loads(done.stdout.strip().splitlines()[-1])
    lat = np.array(raw['latency_ns'], dtype=float) / 1e9
    out = {'mode': mode, 'samples': samples, 'answered': raw['answered']}
    if lat.size:
        out['latency_s'] = {'p50': float(np.percentile(lat, 50)),
                            'p99': float(np.percentile(lat, 99)), 'max': float(lat.max())}
    if mode == 'realtime':
        # Answered before the next sample; unanswered samples count as late.
        out['on_time_ratio'] = float(np.sum(lat < 1.0 / rate_hz)) / samples
    else:
        out['speed_ratio'] = (raw['answered'] / rate_hz) / (raw['wall_ns'] / 1e9)
    return out


def main(argv=None) -> int:
    """``python -m adl_slew.graph.bench_floor relay SRC DST | listen | drive MODE N RATE``."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ['relay'] and len(argv) == 3:
        _relay(argv[1], argv[2])
    elif argv == ['listen']:
        _listen()
    elif argv[:1] == ['drive'] and len(argv) == 4 and argv[1] in ('realtime', 'lockstep'):
        _drive(argv[1], int(argv[2]), float(argv[3]))
    else:
        print('usage: python -m adl_slew.graph.bench_floor relay SRC DST | listen | '
              'drive realtime|lockstep N RATE', file=sys.stderr)
        return 2
    return 0


if __name__ == '__main__':
    sys.exit(main())
