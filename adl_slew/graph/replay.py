"""``adl-slew replay FILE.mcap``: republish a recorded run onto the graph, like ``ros2 bag play``.

Every recorded message is published again as the raw CDR bytes it was recorded as (a raw
publisher per topic, no deserialization), so any rosbag2-style MCAP file can be replayed,
and a replayed run can drive a live ``etfe_estimator`` or a lab's own nodes. Only rclpy and
the message packages of the recorded types are needed, none of this package's nodes.

Timing
    Messages go out in the order of their MCAP *log time* (the time the recorder received
    them; in a lockstep recording that is simulation time, in steps of the plant's
    ``/clock`` period), each when the wall clock has advanced by ``(log time - start) /
    rate`` since the replay began. The header stamps inside the messages are not changed.
    Messages sharing one log time go out together, in file order (per topic, the order they
    were received in).
QoS
    Each topic is offered with the QoS the recording says its publisher offered (channel
    metadata ``offered_qos_profiles``, rosbag2's Jazzy YAML or the older numeric form):
    reliability, durability (latched topics stay transient local, so a late subscriber gets
    their latest value) and history depth. A channel without that metadata is offered
    reliable, volatile, keep last 1000.
``--clock``
    ``/clock`` (best effort, keep last 1, like rclpy's time source) carries the bag's log
    time: once before the messages of each new log time, and at least every 0.1 s of wall
    clock while waiting (at rate 1 a lockstep recording gives about 100 Hz). Nodes with
    ``use_sim_time`` then run on the recorded time.

The replay ends after the last message, once every reliable subscriber has acknowledged
what it was sent (at most ``ACK_TIMEOUT_S``); Ctrl-C (or SIGTERM) stops it at once, cleanly
(exit status 130). Exit status 0 when done, 2 for bad input (missing file, unknown topic,
rate <= 0, ...), 1 if the graph fails (e.g. ``--wait-for-subscribers`` timed out).
"""
from __future__ import annotations

import argparse
import importlib
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import yaml

#: How long the end of a replay waits for reliable subscribers to acknowledge [s].
ACK_TIMEOUT_S = 5.0
#: Longest wall-clock interval between two /clock messages while waiting [s].
CLOCK_IDLE_PERIOD_S = 0.1
#: Longest sleep between two checks for Ctrl-C [s].
POLL_S = 0.01
#: QoS of a channel that has no ``offered_qos_profiles`` metadata.
DEFAULT_QOS = {'reliability': 'reliable', 'durability': 'volatile', 'history': 'keep_last',
               'depth': 1000}
#: QoS of ``/clock``, the one rclpy's time source subscribes with.
CLOCK_QOS = {'reliability': 'best_effort', 'durability': 'volatile', 'history': 'keep_last',
             'depth': 1}
_NAMES = {'reliability': {1: 'reliable', 2: 'best_effort', 0: 'reliable', 3: 'reliable'},
          'durability': {1: 'transient_local', 2: 'volatile', 0: 'volatile', 3: 'volatile'},
          'history': {1: 'keep_last', 2: 'keep_all', 0: 'keep_last', 3: 'keep_last'}}
_CHOICES = {'reliability': ('reliable', 'best_effort'),
            'durability': ('transient_local', 'volatile'),
            'history': ('keep_last', 'keep_all')}


class ReplayError(RuntimeError):
    """A failure of the graph during a replay."""


@dataclass(frozen=True)
class Channel:
    """One recorded topic to republish.

    Attributes
    ----------
    topic : str
        Absolute topic name, as recorded.
    type_name : str
        ``pkg/msg/Type`` (the MCAP schema name).
    qos : dict
        ``reliability``, ``durability``, ``history``, ``depth`` (see :func:`offered_qos`).
    count : int
        Messages to replay.
    """

    topic: str
    type_name: str
    qos: dict
    count: int


def offered_qos(metadata_yaml: str | None) -> dict:
    """The first offered QoS profile of a channel's ``offered_qos_profiles`` metadata.

    Accepts rosbag2's Jazzy layout (``reliability: reliable``) and the older numeric one
    (``reliability: 1``); returns :data:`DEFAULT_QOS` for missing or empty metadata.

    Raises
    ------
    ValueError
        If the metadata is not a YAML list of profiles or names an unknown policy value.
    """
    if not metadata_yaml or not metadata_yaml.strip():
        return dict(DEFAULT_QOS)
    try:
        profiles = yaml.safe_load(metadata_yaml)
    except yaml.YAMLError as exc:
        raise ValueError(f'offered_qos_profiles is not YAML: {exc}') from None
    if not profiles:
        return dict(DEFAULT_QOS)
    if not isinstance(profiles, list) or not isinstance(profiles[0], dict):
        raise ValueError(f'offered_qos_profiles = {metadata_yaml[:80]!r} is not a list of '
                         'QoS profiles')
    first = profiles[0]
    out = dict(DEFAULT_QOS)
    for key, names in _NAMES.items():
        if key not in first:
            continue
        value = first[key]
        value = names.get(value, value) if isinstance(value, int) else str(value).lower()
        if value not in _CHOICES[key]:
            raise ValueError(f'offered_qos_profiles {key} = {first[key]!r} is not allowed; '
                             f'use one of {list(_CHOICES[key])}')
        out[key] = value
    depth = int(first.get('depth', out['depth']) or 0)
    # rosbag2 stores depth 0 for keep_all and for system-default profiles.
    out['depth'] = depth if depth > 0 else DEFAULT_QOS['depth']
    return out


def qos_profile(qos: dict):
    """The rclpy ``QoSProfile`` of a dict from :func:`offered_qos`."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=(HistoryPolicy.KEEP_ALL if qos['history'] == 'keep_all'
                 else HistoryPolicy.KEEP_LAST),
        depth=qos['depth'],
        reliability=(ReliabilityPolicy.RELIABLE if qos['reliability'] == 'reliable'
                     else ReliabilityPolicy.BEST_EFFORT),
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if qos['durability'] == 'transient_local'
                    else DurabilityPolicy.VOLATILE))


def _absolute(topic: str) -> str:
    return topic if topic.startswith('/') else '/' + topic


def read_bag(path, topics=None, start_offset_s: float = 0.0) -> tuple:
    """The channels and the messages of a recording, in log-time order.

    Parameters
    ----------
    path : path-like
        The ``.mcap`` file; one without summary (a killed recorder) is read linearly.
    topics : iterable of str or None
        Topics to keep (with or without the leading ``/``); None: all.
    start_offset_s : float
        Skip the messages logged less than this long after the first one [s].

    Returns
    -------
    channels : dict
        ``{topic: Channel}`` of the kept topics, in recorded order.
    messages : list of (int, str, bytes)
        ``(log_time_ns, topic, cdr)``, sorted by log time (stable: file order within one).
    first_log_time_ns : int or None
        Log time of the bag's first message (of any topic).

    Raises
    ------
    ValueError
        If the file is missing or not MCAP, a topic is not in it, or the offset is negative.
    """
    from mcap.reader import NonSeekingReader

    path = Path(path)
    if not path.is_file():
        raise ValueError(f'FILE = {str(path)!r} is not allowed: no such file')
    if not start_offset_s >= 0.0 or start_offset_s == float('inf'):
        raise ValueError(f'start_offset = {start_offset_s!r} is not allowed; '
                         'use a finite number of seconds >= 0')
    wanted = None if topics is None else {_absolute(t) for t in topics}
    schemas: dict = {}
    rows = []
    try:
        with open(path, 'rb') as stream:
            try:
                for schema, channel, message in NonSeekingReader(stream).iter_messages(
                        log_time_order=False):
                    schemas.setdefault(channel.topic, (schema, channel))
                    rows.append((message.log_time, channel.topic, message.data))
            except Exception:  # noqa: BLE001 - a torn end (killed recorder) ends the data
                if not rows:
                    raise
    except Exception as exc:  # noqa: BLE001 - whatever the reader finds wrong with the file
        raise ValueError(f'FILE = {str(path)!r} is not a readable MCAP file: {exc}') from None
    if wanted is not None:
        unknown = sorted(wanted - set(schemas))
        if unknown:
            raise ValueError(f'--topics {" ".join(unknown)} is not allowed: not in '
                             f'{path.name}; recorded topics: {sorted(schemas)}')
    first = min((r[0] for r in rows), default=None)
    start = None if first is None else first + int(round(start_offset_s * 1e9))
    keep = [r for r in rows if (wanted is None or r[1] in wanted) and r[0] >= start]
    keep.sort(key=lambda r: r[0])
    counts: dict = {}
    for _, topic, _ in keep:
        counts[topic] = counts.get(topic, 0) + 1
    channels = {}
    for topic, (schema, channel) in schemas.items():
        if wanted is not None and topic not in wanted:
            continue
        try:
            qos = offered_qos(channel.metadata.get('offered_qos_profiles'))
        except ValueError as exc:
            raise ValueError(f'{topic}: {exc}') from None
        channels[topic] = Channel(topic, schema.name if schema else '', qos,
                                  counts.get(topic, 0))
    return channels, keep, first


def message_class(type_name: str):
    """The Python message class of ``pkg/msg/Type``; ``ValueError`` if it is not installed."""
    parts = type_name.split('/')
    if len(parts) != 3 or not all(parts):
        raise ValueError(f'schema name {type_name!r} is not allowed; expected pkg/msg/Type')
    try:
        return getattr(importlib.import_module(f'{parts[0]}.{parts[1]}'), parts[2])
    except (ImportError, AttributeError):
        raise ValueError(f'message type {type_name} is not installed (no Python module '
                         f'{parts[0]}.{parts[1]} with {parts[2]})') from None


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``adl-slew replay``."""
    parser = argparse.ArgumentParser(prog='adl-slew replay',
                                     description=__doc__.splitlines()[0])
    parser.add_argument('file', metavar='FILE.mcap', help='the recording')
    parser.add_argument('--rate', type=float, default=1.0,
                        help='playback speed: 2 plays twice as fast [-] (> 0)')
    parser.add_argument('--topics', nargs='+', metavar='T',
                        help='replay only these topics (default: all)')
    parser.add_argument('--clock', action='store_true',
                        help="publish /clock from the bag's log time (see the module doc)")
    parser.add_argument('--start-offset', type=float, default=0.0, metavar='S',
                        help='skip the first S seconds of the bag [s] (>= 0)')
    parser.add_argument('--wait-for-subscribers', type=float, default=0.0, metavar='S',
                        help='before starting, wait up to S seconds until every replayed '
                        'topic has a subscriber (0: start at once) [s]')
    parser.add_argument('--namespace', default='',
                        help='prefix every replayed topic with this namespace')
    parser.add_argument('--quiet', action='store_true', help='no summary line on stderr')
    return parser


_STOP: list = []


def _on_signal(signum, frame) -> None:
    # Only noted; the replay loop checks it at least every POLL_S.
    _STOP.append(signum)


class _Interrupted(Exception):
    """Ctrl-C or SIGTERM arrived."""


def _sleep_until(deadline: float) -> None:
    while True:
        if _STOP:
            raise _Interrupted()
        left = deadline - time.monotonic()
        if left <= 0:
            return
        time.sleep(min(left, POLL_S))


def _target(topic: str, namespace: str) -> str:
    namespace = namespace.strip('/')
    return f'/{namespace}{topic}' if namespace and topic != '/clock' else topic


def play(channels: dict, messages: list, rate: float, clock: bool = False,
         wait_for_subscribers_s: float = 0.0, namespace: str = '') -> dict:
    """Publish ``messages`` (from :func:`read_bag`) with their recorded timing.

    Returns ``{topic: messages published}``. Raises :class:`ReplayError` if
    ``wait_for_subscribers_s`` runs out, ``_Interrupted`` on Ctrl-C / SIGTERM.
    """
    import rclpy
    from rclpy.duration import Duration
    from rclpy.signals import SignalHandlerOptions

    classes = {topic: message_class(c.type_name) for topic, c in channels.items()}
    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        node = rclpy.create_node('adl_slew_replay', context=context,
                                 start_parameter_services=False)
        pubs = {topic: node.create_publisher(classes[topic], _target(topic, namespace),
                                             qos_profile(c.qos))
                for topic, c in channels.items()}
        clock_pub = clock_msg = None
        if clock:
            from rosgraph_msgs.msg import Clock

            clock_pub = node.create_publisher(Clock, '/clock', qos_profile(CLOCK_QOS))
            clock_msg = Clock()
        if wait_for_subscribers_s > 0:
            end = time.monotonic() + wait_for_subscribers_s
            while any(p.get_subscription_count() == 0 for p in pubs.values()):
                if time.monotonic() > end:
                    missing = [t for t, p in pubs.items() if p.get_subscription_count() == 0]
                    raise ReplayError(f'no subscriber on {missing} within '
                                      f'{wait_for_subscribers_s:g} s')
                _sleep_until(time.monotonic() + POLL_S)

        def tick(bag_ns: int) -> None:
            clock_msg.clock.sec, clock_msg.clock.nanosec = divmod(int(bag_ns), 1_000_000_000)
            clock_pub.publish(clock_msg)

        sent = {topic: 0 for topic in channels}
        if messages:
            start_ns = messages[0][0]
            wall0 = time.monotonic()
            last_clock_ns, last_clock_wall = None, wall0
            for log_ns, topic, data in messages:
                due = wall0 + (log_ns - start_ns) / 1e9 / rate
                if clock_pub is not None:
                    # Keep /clock going through long gaps, at the bag time reached.
                    while due - time.monotonic() > CLOCK_IDLE_PERIOD_S:
                        _sleep_until(min(due, last_clock_wall + CLOCK_IDLE_PERIOD_S))
                        now = time.monotonic()
                        if now - last_clock_wall >= CLOCK_IDLE_PERIOD_S:
                            tick(start_ns + int((now - wall0) * rate * 1e9))
                            last_clock_wall = now
                _sleep_until(due)
                if clock_pub is not None and log_ns != last_clock_ns:
                    tick(log_ns)
                    last_clock_ns, last_clock_wall = log_ns, time.monotonic()
                pubs[topic].publish(data)
                sent[topic] += 1
        for topic, pub in pubs.items():
            if channels[topic].qos['reliability'] == 'reliable':
                pub.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT_S))
        return sent
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)


def main(argv=None) -> int:
    """Entry point of ``adl-slew replay`` (``argv`` without the word ``replay``)."""
    args = build_parser().parse_args(argv)
    prog = 'adl-slew replay'
    try:
        if not args.rate > 0 or args.rate == float('inf'):
            raise ValueError(f'rate = {args.rate!r} is not allowed; use a finite number > 0')
        if not args.wait_for_subscribers >= 0:
            raise ValueError(f'wait_for_subscribers = {args.wait_for_subscribers!r} is not '
                             'allowed; use seconds >= 0')
        channels, messages, _ = read_bag(args.file, args.topics, args.start_offset)
        for c in channels.values():
            message_class(c.type_name)
    except ValueError as exc:
        print(f'{prog}: error: {exc}', file=sys.stderr)
        return 2
    _STOP.clear()
    previous = {sig: signal.signal(sig, _on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    t0 = time.monotonic()
    try:
        sent = play(channels, messages, args.rate, args.clock, args.wait_for_subscribers,
                    args.namespace)
    except _Interrupted:
        print(f'{prog}: interrupted', file=sys.stderr)
        return 130
    except ReplayError as exc:
        print(f'{prog}: {exc}', file=sys.stderr)
        return 1
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if not args.quiet:
        print(f'{prog}: {sum(sent.values())} messages on {len(sent)} topics in '
              f'{time.monotonic() - t0:.2f} s (rate {args.rate:g})', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
