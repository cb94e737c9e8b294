"""MCAP recording of the testbed, rosbag2-compatible, and reading it back (no ROS needed).

Writing (:class:`McapRecordingWriter`, used by the ``recorder`` node): profile ``ros2``, one
schema per type named ``pkg/msg/Type`` with encoding ``ros2msg`` and the full definition text
(the root ``.msg``, then each dependency once after a line of 80 ``=`` and ``MSG: pkg/Type``),
messages in CDR exactly as received (raw subscriptions), channel metadata
``topic_type_hash`` (RIHS01) and ``offered_qos_profiles``, a summary with statistics. Chunks
are small and flushed periodically, so a killed recorder loses only the last moments (a file
without footer is recovered by :func:`recover_file`). ``log_time`` is the recorder's receive
time on its clock (simulation time in lockstep), ``publish_time`` the message's header stamp.

Reading (:func:`read_recording`): the testbed's signals as numpy arrays, sorted by stamp,
and the latched status and estimates, decoded with ``mcap_ros2``; :func:`recording_summary`
turns a recording into the same summary as ``adl-slew simulate --json``.
"""
from __future__ import annotations

import json
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

import numpy as np

#: Chunk size of the MCAP writer [bytes]; small, so that little is lost if the process dies.
CHUNK_SIZE_BYTES = 64 * 1024
SEPARATOR = '=' * 80
#: Name of the MCAP metadata record that says what produced a recording (see
#: :func:`run_metadata`).
RUN_METADATA_NAME = 'adl_slew.run'
_PRIMITIVES = {'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
               'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'}


# ----------------------------------------------------------------------------- schemas
def _share_dirs() -> list:
    prefixes = [sys.prefix] + os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)
    return [Path(p) / 'share' for p in dict.fromkeys(prefixes) if p]


def _interface_file(type_name: str, suffix: str) -> Path:
    package, kind, name = type_name.split('/')
    for share in _share_dirs():
        path = share / package / kind / f'{name}{suffix}'
        if path.is_file():
            return path
    raise FileNotFoundError(f'{type_name}: {package}/{kind}/{name}{suffix} not found under '
                            f'{[str(s) for s in _share_dirs()]} (is AMENT_PREFIX_PATH set?)')


def _dependencies(type_name: str, text: str) -> list:
    """Message types a ``.msg`` text uses, in order of first use, as ``pkg/msg/Type``.

    Each field line is ``type name [default]`` and each constant ``type NAME=value``, the
    type possibly with an array or bound suffix; constants are always primitive.
    """
    package = type_name.split('/')[0]
    out = []
    for line in text.splitlines():
        line = line.split('#')[0].strip()
        if not line:
            continue
        base = re.split(r'[\[<]', line.split()[0])[0]
        if base in _PRIMITIVES:
            continue
        pkg, _, name = base.rpartition('/')
        dep = f'{pkg or package}/msg/{name}'
        if dep not in out:
            out.append(dep)
    return out


def message_definition(type_name: str) -> str:
    """Full ``ros2msg`` definition of ``pkg/msg/Type`` as rosbag2 stores it."""
    root = _interface_file(type_name, '.msg').read_text()
    parts = [root.rstrip('\n')]
    seen = {type_name}
    queue = _dependencies(type_name, root)
    while queue:
        dep = queue.pop(0)
        if dep in seen:
            continue
        seen.add(dep)
        text = _interface_file(dep, '.msg').read_text()
        package, _, name = dep.split('/')
        parts.append(f'{SEPARATOR}\nMSG: {package}/{name}\n{text.rstrip(chr(10))}')
        queue.extend(d for d in _dependencies(dep, text) if d not in seen)
    return '\n'.join(parts) + '\n'


def type_hash(type_name: str) -> str | None:
    """The RIHS01 type hash of ``pkg/msg/Type`` from its ``.json`` description, if present."""
    try:
        document = json.loads(_interface_file(type_name, '.json').read_text())
    except (FileNotFoundError, ValueError):
        return None
    for entry in document.get('type_hashes', ()):
        if entry.get('type_name') == type_name:
            return entry.get('hash_string')
    return None


def qos_metadata(reliable: bool, transient_local: bool, depth: int) -> str:
    """``offered_qos_profiles`` channel metadata in rosbag2's (Jazzy) YAML layout."""
    infinite = '{sec: 9223372036, nsec: 854775807}'
    return (f'- history: keep_last\n  depth: {depth}\n'
            f'  reliability: {"reliable" if reliable else "best_effort"}\n'
            f'  durability: {"transient_local" if transient_local else "volatile"}\n'
            f'  deadline: {infinite}\n  lifespan: {infinite}\n  liveliness: automatic\n'
            f'  liveliness_lease_duration: {infinite}\n'
            '  avoid_ros_namespace_conventions: false\n')


# ----------------------------------------------------------------------------- writing
class McapRecordingWriter:
    """Writes raw CDR messages to an MCAP file that rosbag2 and rosbags read.

    Parameters
    ----------
    path : path-like
        Output ``.mcap`` file (overwritten).
    chunk_size_bytes : int
        Largest chunk; a chunk is also closed by :meth:`flush`.
    """

    def __init__(self, path, chunk_size_bytes: int = CHUNK_SIZE_BYTES):
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self._stream: BinaryIO = open(self.path, 'wb')
        # Data-section CRC: the records outside chunks get a check too (see mcap_scan).
        self._writer = Writer(self._stream, chunk_size=chunk_size_bytes,
                              compression=CompressionType.ZSTD, enable_data_crcs=True)
        self._writer.start(profile='ros2', library='adl_slew')
        self._schemas: dict = {}
        self._channels: dict = {}
        self._sequence: dict = {}
        self.counts: dict = {}
        self._closed = False

    def add_channel(self, topic: str, type_name: str, qos_yaml: str = '') -> None:
        """Register a topic (once) with its type and offered QoS."""
        if topic in self._channels:
            return
        metadata = {'offered_qos_profiles': qos_yaml}
        digest = type_hash(type_name)
        if digest:
            metadata['topic_type_hash'] = digest
        self.add_raw_channel(topic, type_name, message_definition(type_name).encode(),
                             metadata)

    def add_raw_channel(self, topic: str, schema_name: str, schema_data: bytes,
                        metadata: dict) -> None:
        """Register a topic with a given ``ros2msg`` schema text and channel metadata."""
        if schema_name not in self._schemas:
            self._schemas[schema_name] = self._writer.register_schema(
                name=schema_name, encoding='ros2msg', data=schema_data)
        self._channels[topic] = self._writer.register_channel(
            topic=topic, message_encoding='cdr', schema_id=self._schemas[schema_name],
            metadata=dict(metadata))
        self._sequence[topic] = 0
        self.counts[topic] = 0

    def add_metadata(self, name: str, data: dict) -> None:
        """Write an MCAP metadata record (string keys and values), flushed at once."""
        self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})
        self.flush()

    def add_attachment(self, attachment) -> None:
        """Copy an MCAP attachment record (``mcap.records.Attachment``)."""
        self._writer.add_attachment(attachment.create_time, attachment.log_time,
                                    attachment.name, attachment.media_type, attachment.data)

    def has_channel(self, topic: str) -> bool:
        """Whether ``topic`` is registered."""
        return topic in self._channels

    def write(self, topic: str, cdr: bytes, log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
        """Append one serialized message."""
        self._sequence[topic] += 1
        self.counts[topic] += 1
        self._writer.add_message(
            channel_id=self._channels[topic], log_time=int(log_time_ns), data=bytes(cdr),
            publish_time=int(log_time_ns if publish_time_ns is None else publish_time_ns),
            sequence=self._sequence[topic])

    def flush(self) -> None:
        """Close the current chunk and push everything to the file."""
        if not self._closed:
            self._writer.flush()

    def close(self) -> None:
        """Write the summary (statistics, indexes) and the footer."""
        if not self._closed:
            self._closed = True
            self._writer.finish()
            self._stream.close()


@dataclass(frozen=True)
class RecoveryReport:
    """What :func:`recover_file` copied.

    Attributes
    ----------
    messages : int
        Messages copied.
    counts : dict
        Messages per topic, in order of first appearance.
    first_log_time_ns, last_log_time_ns : int or None
        Span of the copied messages' log times [ns] (None without messages).
    metadata : tuple of str
        Names of the metadata records copied.
    had_footer : bool
        Whether the whole data section was read (its ``DataEnd`` record reached; the
        summary and footer after it may be torn, they are rewritten anyway).
    stopped_at : str
        Why reading stopped: ``end of file`` or the error at the torn record.
    skipped : str
        The damaged parts skipped, in words ('' if none).
    """

    messages: int
    counts: dict
    first_log_time_ns: int | None
    last_log_time_ns: int | None
    metadata: tuple
    had_footer: bool
    stopped_at: str
    skipped: str = ''


MCAP_MAGIC = b'\x89MCAP0\r\n'


def check_mcap_file(path, what: str = 'file') -> Path:
    """``path`` as a Path if it exists and starts with the MCAP magic, else a clear error.

    Raises
    ------
    FileNotFoundError
        If the file does not exist.
    ValueError
        If it is not an MCAP file.
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f'{what} = {str(path)!r} is a directory; give an .mcap file')
    if not path.is_file():
        raise FileNotFoundError(f'{what} = {str(path)!r} does not exist (or is not a file)')
    try:
        with open(path, 'rb') as stream:
            head = stream.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise ValueError(f'{what} = {str(path)!r} cannot be read: {exc.strerror}') from None
    if head != MCAP_MAGIC:
        raise ValueError(f'{what} = {str(path)!r} is not an MCAP file (it does not start '
                         f'with the MCAP magic; {path.stat().st_size} bytes)')
    return path


def check_scan(path, scan: 'StreamScan', readable: int) -> None:
    """Refuse a recording that :class:`StreamScan` found damaged or incomplete, saying what
    is wrong and what is still readable (``readable`` messages), in one line."""
    damage = scan.damage_text()
    if damage:
        raise ValueError(f'file = {str(path)!r} is damaged: skipped {damage}; {readable} '
                         'messages are readable around it (adl-slew bag recover IN OUT keeps '
                         'them in a complete file)')
    if not scan.data_end:
        raise ValueError(f'file = {str(path)!r} is incomplete (no end of data section: '
                         f'{scan.stopped_at}; a recorder stopped without closing it); '
                         f'{readable} messages are readable (adl-slew bag recover IN OUT '
                         'makes it complete)')


class StreamScan:
    """Reads an MCAP file record by record, past any damage, so that a file without summary or
    footer (a killed recorder) or with a corrupt chunk yields everything readable
    (:class:`adl_slew.recording.mcap_scan.RecordScan`).

    Attributes
    ----------
    schemas, channels : dict
        The schemas and channels seen so far, by id.
    data_end : bool
        Whether the end of the data section (``DataEnd`` or ``Footer``) was reached.
    stopped_at : str
        ``end of file`` or what ended the readable part of a truncated file.
    damage : list of Damage
        The parts skipped (corrupt chunks, a torn end), in file order.
    orphans : int
        Messages skipped because their channel was in a skipped part.
    """

    def __init__(self):
        self.schemas: dict = {}
        self.channels: dict = {}
        self.data_end = False
        self.stopped_at = 'end of file'
        self.damage: list = []
        self.orphans = 0

    def records(self, stream):
        """Yield ``(record, channel)`` for each Schema, Channel, Message, Metadata and
        Attachment record in file order (``channel``: a message's Channel, else None)."""
        from mcap.records import Channel, Message, Schema

        from adl_slew.recording.mcap_scan import RecordScan

        scan = RecordScan()
        try:
            for record in scan.records(stream.read()):
                channel = None
                if isinstance(record, Schema):
                    self.schemas[record.id] = record
                elif isinstance(record, Channel):
                    self.channels[record.id] = record
                elif isinstance(record, Message):
                    channel = self.channels.get(record.channel_id)
                    if channel is None:
                        self.orphans += 1
                        continue
                yield record, channel
        finally:
            self.data_end, self.stopped_at, self.damage = (scan.data_end, scan.stopped_at,
                                                           scan.damage)

    def damage_text(self) -> str:
        """The skipped parts in words ('' if none)."""
        parts = [str(d) for d in self.damage]
        if self.orphans:
            parts.append(f'{self.orphans} messages on a channel defined in a skipped part')
        return '; '.join(parts)


def recover_file(damaged, repaired, overwrite: bool = False) -> RecoveryReport:
    """Rewrite what is readable of an MCAP file (e.g. without footer) into a complete one.

    The input is read record by record (:class:`StreamScan`): every chunk that checks out
    (CRC, decompression, the records inside) and every metadata and attachment record is
    copied, schemas and channels as they were (QoS and type-hash metadata included), messages
    with their log and publish times and in their order. A corrupt chunk is skipped and the
    reading resynchronises on the next good chunk; the report says what was skipped. The
    output gets a summary and footer, so every MCAP reader (rosbag2, rosbags, Foxglove) opens
    it. It is written under a temporary name and renamed at the end, so a failed recovery
    leaves no file behind.

    Parameters
    ----------
    damaged : path-like
        The MCAP file to read (it is not changed).
    repaired : path-like
        The file to write; it must not be ``damaged``, nor exist unless ``overwrite``.
    overwrite : bool
        Replace an existing ``repaired`` (never through a symlink).

    Raises
    ------
    ValueError
        If the input holds no readable message (nothing is written), the output is refused
        (:func:`adl_slew.recording.outputs.check_output_path`) or cannot be written.
    """
    from mcap.records import Attachment, Channel, Message, Metadata

    from adl_slew.recording.outputs import check_output_path, partial_path

    damaged = check_mcap_file(damaged, 'input')
    if Path(repaired).resolve() == damaged.resolve():
        raise ValueError(f'output = {str(repaired)!r} is the input; give another file')
    out = check_output_path(repaired, overwrite=overwrite, what='output')
    counts: dict = {}
    names: list = []
    times: list = []
    scan = StreamScan()
    tmp = partial_path(out)
    writer = McapRecordingWriter(tmp)
    try:
        with open(damaged, 'rb') as stream:
            for record, channel in scan.records(stream):
                if isinstance(record, Channel):
                    if not writer.has_channel(record.topic):
                        schema = scan.schemas[record.schema_id]
                        writer.add_raw_channel(record.topic, schema.name, schema.data,
                                               record.metadata)
                elif isinstance(record, Message):
                    writer.write(channel.topic, record.data, record.log_time,
                                 record.publish_time)
                    counts[channel.topic] = counts.get(channel.topic, 0) + 1
                    times.append(record.log_time)
                elif isinstance(record, Metadata):
                    writer.add_metadata(record.name, record.metadata)
                    names.append(record.name)
                elif isinstance(record, Attachment):
                    writer.add_attachment(record)
        writer.close()
        if not times:
            raise ValueError(f'input = {str(damaged)!r} holds no readable message '
                             f'({scan.damage_text() or scan.stopped_at}); nothing written')
        os.replace(tmp, out)
    except OSError as exc:
        raise ValueError(f'output = {str(out)!r} cannot be written: '
                         f'{exc.strerror or exc}') from None
    finally:
        writer.close()
        tmp.unlink(missing_ok=True)
    # The summary section after the data repeats schemas and channels: not copied.
    return RecoveryReport(messages=len(times), counts=counts,
                          first_log_time_ns=min(times) if times else None,
                          last_log_time_ns=max(times) if times else None,
                          metadata=tuple(names), had_footer=scan.data_end,
                          stopped_at=scan.stopped_at, skipped=scan.damage_text())


# ----------------------------------------------------------------------------- run metadata
def run_metadata(cfg, plant, controller: str, estimator: str | None, seed: int, mode: str,
                 source: str) -> dict:
    """What produced a run, as the string map of the ``adl_slew.run`` metadata record.

    Parameters
    ----------
    cfg : TestbedConfig
        The scenario and the model the controller and estimator use.
    plant : PlantParams
        The simulated plant (differs from ``cfg.plant`` in robustness runs).
    controller, estimator : str
        Generator and estimator names (``estimator`` None: the config's).
    seed : int
        Noise seed.
    mode : str
        ``lockstep``, ``realtime`` (graph) or ``offline`` (core simulation).
    source : str
        What wrote the file, e.g. ``adl-slew bringup``.
    """
    import dataclasses
    import datetime

    from adl_slew import __version__

    return {
        'config': json.dumps(cfg.to_dict()), 'plant': json.dumps(dataclasses.asdict(plant)),
        'controller': controller, 'estimator': estimator or cfg.estimator.name,
        'seed': str(int(seed)), 'mode': mode, 'source': source,
        'package': 'adl_slew', 'package_version': __version__,
        'created_utc': datetime.datetime.now(datetime.timezone.utc).isoformat(),
    }


@dataclass(frozen=True)
class RunInfo:
    """The ``adl_slew.run`` record of a recording, decoded (see :func:`run_metadata`)."""

    config: object
    plant: object
    controller: str
    estimator: str
    seed: int
    mode: str
    source: str
    package_version: str
    created_utc: str


def decode_run_metadata(data: dict) -> RunInfo:
    """A :class:`RunInfo` from the string map written by :func:`run_metadata`.

    Raises
    ------
    ValueError
        If a key is missing or a value does not decode (a damaged record), naming it.
    """
    from adl_slew.core.params import PlantParams, config_from_dict

    try:
        return RunInfo(
            config=config_from_dict(json.loads(data['config']), 'recorded config'),
            plant=PlantParams(**json.loads(data['plant'])), controller=data['controller'],
            estimator=data['estimator'], seed=int(data['seed']), mode=data['mode'],
            source=data['source'], package_version=data['package_version'],
            created_utc=data['created_utc'])
    except KeyError as exc:
        raise ValueError(f'{RUN_METADATA_NAME} metadata lacks {exc}') from None
    except (TypeError, ValueError) as exc:
        text = ' '.join(str(exc).split())
        raise ValueError(f'{RUN_METADATA_NAME} metadata does not decode ({text})') from None


def read_run_record(path) -> dict | None:
    """The raw string map of the run record of an MCAP file (None if it has none).

    Besides the keys of :func:`run_metadata` it may hold others, e.g. ``label`` (the run's
    name in comparisons, written by offline bags). Reads a file without footer, or with a
    damaged part, too (:class:`StreamScan`).
    """
    from mcap.records import Metadata

    scan = StreamScan()
    with open(path, 'rb') as stream:
        for record, _ in scan.records(stream):
            if isinstance(record, Metadata) and record.name == RUN_METADATA_NAME:
                return dict(record.metadata)
    return None


def read_run_info(path) -> RunInfo | None:
    """The run record of an MCAP file (None if it has none); reads a file without footer.

    Raises
    ------
    ValueError
        If the record does not decode; the message names the file.
    """
    data = read_run_record(path)
    try:
        return None if data is None else decode_run_metadata(data)
    except ValueError as exc:
        raise ValueError(f'file = {str(path)!r}: {exc}') from None


# ----------------------------------------------------------------------------- reading
@dataclass
class Recording:
    """The signals of a recording, per topic, sorted by header stamp.

    Attributes
    ----------
    ground_truth : dict
        ``stamp_ns``, ``hub_angle_rad``, ``hub_rate_rad_s``, ``root_moment_n_m``,
        ``torque_n_m`` (applied) arrays.
    measurement : dict
        ``stamp_ns``, ``hub_angle_rad``, ``hub_rate_rad_s``, ``root_moment_n_m``.
    command : dict
        ``stamp_ns``, ``torque_n_m``: the torque the driver reports it applied, as the
        measurement stream carries it (what the estimator sees).
    plans : list of dict
        Every ``torque_plan`` revision in order: ``stamp_ns`` (the plan's sample 0),
        ``log_time_ns``, ``points`` ([time from start [ns], torque [N m]], ...).
    plan_events : list of dict
        Decoded ``driver/plan_events`` values (with ``level`` and ``message``), in order.
    daq : dict
        ``stamp_ns``, ``encoder_counts``, ``gauge_v``, ``torque_n_m`` (applied; NaN if the
        DAQ does not report it).
    status : list of dict
        Decoded ``controller/status`` values, in order.
    estimates : list of dict
        Decoded ``estimate`` values (with ``level`` and ``message``), in order.
    counts : dict
        Messages per topic.
    """

    ground_truth: dict = field(default_factory=dict)
    measurement: dict = field(default_factory=dict)
    command: dict = field(default_factory=dict)
    daq: dict = field(default_factory=dict)
    status: list = field(default_factory=list)
    plans: list = field(default_factory=list)
    plan_events: list = field(default_factory=list)
    estimates: list = field(default_factory=list)
    estimate_diagnostics: list = field(default_factory=list)
    counts: dict = field(default_factory=dict)


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _columns(rows: list, names: tuple) -> dict:
    rows.sort(key=lambda r: r[0])
    array = np.array(rows, dtype=float).reshape(-1, len(names))
    out = {name: array[:, i] for i, name in enumerate(names)}
    out['stamp_ns'] = np.array([r[0] for r in rows], dtype=np.int64)
    return out


def _values(msg) -> dict:
    status = msg.status[0]
    out = {kv.key: json.loads(kv.value) for kv in status.values}
    out['level'] = status.level if isinstance(status.level, int) else ord(status.level)
    out['message'] = status.message
    return out


def read_recording(path, namespace: str = '/') -> Recording:
    """Read a testbed recording (see :class:`Recording`).

    Parameters
    ----------
    path : path-like
        The ``.mcap`` file.
    namespace : str
        Namespace the testbed ran in (topic prefix).
    """
    from mcap.records import Message
    from mcap_ros2.decoder import DecoderFactory

    prefix = namespace.rstrip('/') + '/'
    rows: dict = {'ground_truth': [], 'measurement': [], 'daq': []}
    rec = Recording()
    topics = {prefix + 'ground_truth/joint_states': 'ground_truth',
              prefix + 'sensors/joint_states': 'measurement',
              prefix + 'torque_plan': 'plans', prefix + 'driver/plan_events': 'plan_events',
              prefix + 'daq/raw': 'daq',
              prefix + 'controller/status': 'status', prefix + 'estimate': 'estimates',
              prefix + 'estimate/diagnostics': 'estimate_diagnostics'}
    path = check_mcap_file(path, 'file')
    scan = StreamScan()
    messages = []
    readable = 0
    with open(path, 'rb') as stream:
        for record, channel in scan.records(stream):
            if isinstance(record, Message):
                readable += 1
                if channel.topic in topics:
                    messages.append((record, channel))
    check_scan(path, scan, readable)
    # In log-time order, ties in file order, as mcap's indexed reader gives them.
    messages.sort(key=lambda item: item[0].log_time)
    factory = DecoderFactory()
    decoders: dict = {}
    for record, channel in messages:
        if channel.id not in decoders:
            decoders[channel.id] = factory.decoder_for(channel.message_encoding,
                                                       scan.schemas.get(channel.schema_id))
        try:
            msg = decoders[channel.id](record.data)
        except Exception as exc:  # noqa: BLE001 - the decoder's errors have no common base
            raise ValueError(f'file = {str(path)!r}: a {channel.topic} message at log time '
                             f'{record.log_time} ns does not decode '
                             f'({type(exc).__name__})') from None
        kind = topics[channel.topic]
        rec.counts[channel.topic] = rec.counts.get(channel.topic, 0) + 1
        if kind in ('ground_truth', 'measurement'):
            rows[kind].append((_stamp(msg), msg.position[0], msg.velocity[0],
                               msg.effort[1], msg.effort[0]))
        elif kind == 'plans':
            rec.plans.append({'stamp_ns': _stamp(msg), 'log_time_ns': record.log_time,
                              'points': [[p.time_from_start.sec * 1_000_000_000
                                          + p.time_from_start.nanosec, p.effort[0]]
                                         for p in msg.points]})
        elif kind == 'daq':
            rows[kind].append((_stamp(msg), msg.position[0], msg.position[1],
                               msg.position[2] if len(msg.position) > 2 else np.nan))
        else:
            getattr(rec, kind).append(dict(_values(msg), stamp_ns=_stamp(msg)))
    joint = ('stamp', 'hub_angle_rad', 'hub_rate_rad_s', 'root_moment_n_m', 'torque_n_m')
    rec.ground_truth = _columns(rows['ground_truth'], joint)
    rec.measurement = _columns(rows['measurement'], joint)
    rec.command = {'stamp_ns': rec.measurement['stamp_ns'],
                   'torque_n_m': rec.measurement.pop('torque_n_m')}
    rec.daq = _columns(rows['daq'], ('stamp', 'encoder_counts', 'gauge_v', 'torque_n_m'))
    for part in (rec.ground_truth, rec.measurement, rec.daq):
        part.pop('stamp', None)
    return rec


# ----------------------------------------------------------------------------- results
def maneuver_result(rec: Recording, cfg, plant, controller: str, seed: int):
    """The maneuver of a recording as a core ``SimulationResult`` (same summary as offline).

    The last ``done`` controller status gives the maneuver's start, length, switch times and
    flags; the ground truth over those samples gives the metrics (with
    :func:`adl_slew.core.metrics.maneuver_metrics`, as offline); the estimates of that
    maneuver give the initial and refined estimate.

    Parameters
    ----------
    rec : Recording
        From :func:`read_recording`.
    cfg : TestbedConfig
        The scenario (allowable moment, slew angle, residual window, sample rate).
    plant : PlantParams
        The simulated plant (for the true omega_1).
    controller : str
        Generator name.
    seed : int
        Noise seed of the run.

    Raises
    ------
    ValueError
        If the recording holds no finished maneuver or its ground truth has gaps.
    """
    import dataclasses

    from adl_slew.core.controllers import ControllerStatus
    from adl_slew.core.estimators import FrequencyEstimate
    from adl_slew.core.metrics import maneuver_metrics
    from adl_slew.core.plant import modal_model
    from adl_slew.core.sensors import Measurement
    from adl_slew.core.simulate import SimulationResult

    done = [s for s in rec.status if s.get('state') == 'done']
    if not done:
        raise ValueError('the recording holds no finished maneuver (no "done" status)')
    last = done[-1]
    used = last.get('run_config')
    if used:
        # The values the maneuver ran with (fixed at its start; a parameter set while the
        # graph ran may differ from the run's description).
        cfg = dataclasses.replace(
            cfg, maneuver=dataclasses.replace(cfg.maneuver,
                                              slew_angle_deg=used['slew_angle_deg'],
                                              residual_window_s=used['residual_window_s']),
            controller=dataclasses.replace(cfg.controller, **used['controller']))
    start, n = int(last['maneuver_start_ns']), int(last['samples'])
    rate = cfg.maneuver.sample_rate_hz

    def window(part: dict, names, what: str, gaps: bool = False) -> dict:
        index = np.round((part['stamp_ns'] - start) * rate / 1e9).astype(np.int64)
        keep = (index >= 0) & (index < n)
        if not gaps and (keep.sum() != n or np.any(index[keep] != np.arange(n))):
            raise ValueError(f'the recording lacks samples of the maneuver on {what}: '
                             f'{keep.sum()} of {n}')
        out = {name: np.full(n, np.nan) for name in names}
        for name in names:
            out[name][index[keep]] = part[name][keep]
        return out

    truth = window(rec.ground_truth, ('hub_angle_rad', 'root_moment_n_m', 'torque_n_m'),
                   'ground_truth/joint_states')
    # A maneuver slews from where the hub stood at its start (not 0 after an earlier one).
    angle_start = float(last.get('hub_angle_start_rad') or 0.0)
    truth['hub_angle_rad'] = truth['hub_angle_rad'] - angle_start
    # Measurements lost on the way (sensor loss in real time) are NaN: the metrics come from
    # the ground truth, which the plant publishes for every sample.
    meas = window(rec.measurement, ('hub_angle_rad', 'hub_rate_rad_s', 'root_moment_n_m'),
                  'sensors/joint_states', gaps=True)
    meas['hub_angle_rad'] = meas['hub_angle_rad'] - angle_start
    t = np.arange(n) * cfg.maneuver.dt_s  # as offline
    status = ControllerStatus(**{
        f.name: tuple(last[f.name]) if isinstance(last[f.name], list) else last[f.name]
        for f in dataclasses.fields(ControllerStatus)})
    estimates = [FrequencyEstimate(e['estimator'], e['omega_1_rad_s'], e['omega_2_rad_s'],
                                   e['static_gain_n_m_per_n_m'], e['n_samples'])
                 for e in rec.estimates
                 if e.get('maneuver_start_ns') == start and e['level'] == 0]
    is_adl = controller == 'adl'
    metrics = maneuver_metrics(t, truth['torque_n_m'], truth['root_moment_n_m'],
                               truth['hub_angle_rad'], cfg.maneuver.slew_angle_rad,
                               cfg.controller.allowable_root_moment_n_m,
                               cfg.maneuver.residual_window_s)
    measured = Measurement(gauge_v=np.full(n, np.nan), **meas)
    return SimulationResult(
        controller=controller, estimator=last.get('estimator') if is_adl else None, seed=seed,
        t_s=t, torque_n_m=truth['torque_n_m'], root_moment_n_m=truth['root_moment_n_m'],
        hub_angle_rad=truth['hub_angle_rad'], measured=measured, status=status,
        estimate=estimates[0] if is_adl and estimates else None, metrics=metrics,
        refined_estimate=estimates[-1] if is_adl and len(estimates) > 1 else None,
        omega_1_true_rad_s=float(modal_model(plant).flexible_omega_rad_s[0]), plant=plant,
        extra={'maneuver_start_ns': start})
