"""``adl-slew bag``: recording tools that need neither ROS nor rclpy.

``adl-slew bag info FILE [--json]``
    What ``ros2 bag info`` shows (size, duration, start and end, message counts, topics with
    their types and counts) plus the run metadata record (``adl_slew.run``: controller,
    estimator, seed, plant, mode, source, package version). A complete file is read from its
    summary; a file without one (a recorder killed with SIGKILL) is scanned record by record
    and reported as incomplete.
``adl-slew bag recover IN OUT``
    Rewrites the readable part of ``IN`` (every chunk that checks out and the metadata
    records, a corrupt chunk skipped and reading resumed at the next good one) into a
    complete MCAP file ``OUT`` (:func:`adl_slew.recording.mcap_files.recover_file`) and
    prints what was recovered and what was skipped. A file with no readable message is
    refused (nothing written); an existing ``OUT`` is refused unless ``--overwrite``.
"""
from __future__ import annotations

import argparse
import datetime
import json
import sys
from pathlib import Path

from adl_slew import command
from adl_slew.recording.mcap_files import (RUN_METADATA_NAME, StreamScan, check_mcap_file,
                                           decode_run_metadata, recover_file)


def _scan(path: Path) -> dict:
    """Topics, types, counts, time span and damage of an MCAP file, read record by record
    (its summary is not trusted: a corrupt chunk behind an intact summary is found too)."""
    from mcap.records import Channel, Message, Metadata

    out = {'complete': False, 'topics': {}, 'metadata': {}, 'start_ns': None, 'end_ns': None,
           'messages': 0, 'stopped_at': None, 'damage': ''}
    times = []
    scan = StreamScan()
    with open(path, 'rb') as stream:
        for record, channel in scan.records(stream):
            if isinstance(record, Channel):
                schema = scan.schemas.get(record.schema_id)
                out['topics'].setdefault(record.topic, {
                    'type': schema.name if schema else '', 'count': 0,
                    'serialization_format': record.message_encoding})
            elif isinstance(record, Message):
                out['topics'][channel.topic]['count'] += 1
                times.append(record.log_time)
            elif isinstance(record, Metadata):
                out['metadata'][record.name] = dict(record.metadata)
    out['damage'] = scan.damage_text()
    out['complete'] = scan.data_end and not out['damage']
    out['stopped_at'] = 'end of the data section' if scan.data_end else scan.stopped_at
    out.update(messages=len(times), start_ns=min(times) if times else None,
               end_ns=max(times) if times else None)
    return out


def _time(ns: int | None) -> str:
    if ns is None:
        return '-'
    stamp = datetime.datetime.fromtimestamp(ns / 1e9, datetime.timezone.utc)
    return f'{stamp:%b %d %Y %H:%M:%S}.{ns % 1_000_000_000:09d} ({ns / 1e9:.9f})'


def _duration(start_ns, end_ns) -> float:
    return 0.0 if start_ns is None else (end_ns - start_ns) / 1e9


def run_summary(metadata: dict) -> dict | None:
    """The readable part of the ``adl_slew.run`` record (None if the file has none)."""
    data = metadata.get(RUN_METADATA_NAME)
    if data is None:
        return None
    info = decode_run_metadata(data)
    model = info.config.plant
    return {'controller': info.controller, 'label': data.get('label', info.controller),
            'estimator': info.estimator, 'seed': info.seed, 'mode': info.mode,
            'source': info.source, 'package_version': info.package_version,
            'created_utc': info.created_utc,
            'plant_ei_n_m2': info.plant.flexural_rigidity_n_m2,
            'plant_ei_scale': info.plant.flexural_rigidity_n_m2 / model.flexural_rigidity_n_m2,
            'plant_tip_mass_kg': info.plant.tip_mass_kg,
            'plant_changes': info.plant.changes_from(model),
            'plant': info.plant.describe_changes(model),
            'allowable_root_moment_n_m': info.config.controller.allowable_root_moment_n_m,
            'slew_angle_deg': info.config.maneuver.slew_angle_deg,
            'sample_rate_hz': info.config.maneuver.sample_rate_hz}


def info(path) -> dict:
    """``bag info`` as a JSON-ready dict (see the module docstring)."""
    path = check_mcap_file(path, 'FILE')
    scan = _scan(path)
    return {'file': str(path), 'size_bytes': path.stat().st_size, 'storage_id': 'mcap',
            'complete': scan['complete'], 'stopped_at': scan['stopped_at'],
            'damage': scan['damage'],
            'duration_s': _duration(scan['start_ns'], scan['end_ns']),
            'start_ns': scan['start_ns'], 'end_ns': scan['end_ns'],
            'messages': scan['messages'], 'topics': scan['topics'],
            'metadata': sorted(scan['metadata']), 'run': run_summary(scan['metadata'])}


def _print_info(out: dict) -> None:
    size = out['size_bytes']
    print(f'Files:             {out["file"]}')
    print(f'Bag size:          {size / 2 ** 20:.1f} MiB ({size} bytes)')
    print('Storage id:        mcap' + ('' if out['complete'] else
                                       '  (INCOMPLETE: no summary/footer, scanned; read up to '
                                       f'"{out["stopped_at"]}"; see adl-slew bag recover)'
                                       if not out['damage'] else
                                       f'  (DAMAGED: skipped {out["damage"]}; the counts are '
                                       'what is readable; see adl-slew bag recover)'))
    print(f'Duration:          {out["duration_s"]:.9f}s')
    print(f'Start:             {_time(out["start_ns"])}')
    print(f'End:               {_time(out["end_ns"])}')
    print(f'Messages:          {out["messages"]}')
    width = max((len(t) for t in out['topics']), default=0)
    for i, (topic, entry) in enumerate(out['topics'].items()):
        head = 'Topic information: ' if i == 0 else ' ' * 19
        print(f'{head}Topic: {topic:{width}s} | Type: {entry["type"]} | Count: '
              f'{entry["count"]} | Serialization Format: {entry["serialization_format"]}')
    print(f'Metadata records:  {", ".join(out["metadata"]) or "-"}')
    run = out['run']
    if run is None:
        print(f'Run:               no {RUN_METADATA_NAME} record')
        return
    print(f'Run:               {run["label"]} (controller {run["controller"]}, estimator '
          f'{run["estimator"]}), seed {run["seed"]}, mode {run["mode"]}, source {run["source"]}')
    print(f'                   plant EI {run["plant_ei_n_m2"]:.5g} N m^2 '
          f'(x{run["plant_ei_scale"]:.3f} of the model), plant {run["plant"]}; '
          'allowable moment '
          f'{run["allowable_root_moment_n_m"]:.5g} N m, slew {run["slew_angle_deg"]:g} deg, '
          f'{run["sample_rate_hz"]:g} Hz')
    print(f'                   adl_slew {run["package_version"]}, created {run["created_utc"]}')


def cmd_info(args) -> int:
    out = info(args.file)
    if args.json:
        print(json.dumps(out))
    else:
        _print_info(out)
    return 0


def cmd_recover(args) -> int:
    report = recover_file(args.input, args.output, overwrite=args.overwrite)
    out = {'input': args.input, 'output': args.output, 'messages': report.messages,
           'counts': report.counts, 'first_log_time_ns': report.first_log_time_ns,
           'last_log_time_ns': report.last_log_time_ns,
           'duration_s': _duration(report.first_log_time_ns, report.last_log_time_ns),
           'metadata': list(report.metadata), 'input_had_footer': report.had_footer,
           'stopped_at': report.stopped_at, 'skipped': report.skipped}
    if args.json:
        print(json.dumps(out))
        return 0
    state = ('whole data section' if report.had_footer
             else f'no footer; read up to "{report.stopped_at}"')
    print(f'recovered {report.messages} messages from {args.input} ({state}) into '
          f'{args.output}')
    print(f'  time span {_time(report.first_log_time_ns)} .. {_time(report.last_log_time_ns)}'
          f' ({out["duration_s"]:.3f} s)')
    for topic, count in report.counts.items():
        print(f'  {topic}: {count}')
    print(f'  metadata records: {", ".join(report.metadata) or "-"}')
    if report.skipped:
        print(f'  skipped (damaged, not readable): {report.skipped}')
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = command.ArgumentParser(prog='adl-slew bag',
                                    description='MCAP recording tools (no ROS needed).')
    sub = parser.add_subparsers(dest='command', required=True)
    p = sub.add_parser('info', help='topics, types, counts, time span and run metadata')
    p.add_argument('file', metavar='FILE', help='an .mcap file')
    p.add_argument('--json', action='store_true')
    p.set_defaults(func=cmd_info)
    p = sub.add_parser('recover', help='make a file without footer complete and readable')
    p.add_argument('input', metavar='IN', help='the damaged .mcap file (not changed)')
    p.add_argument('output', metavar='OUT', help='the .mcap file to write (not replaced '
                   'if it exists, unless --overwrite)')
    p.add_argument('--overwrite', action='store_true', help='replace an existing OUT')
    p.add_argument('--json', action='store_true')
    p.set_defaults(func=cmd_recover)
    return parser


def main(argv=None) -> int:
    """``adl-slew bag {info,recover} ...``; exit 0 ok, 2 bad input."""
    from adl_slew.command import run_command

    args = build_parser().parse_args(argv)
    return run_command('adl-slew bag', args.func, args)


if __name__ == '__main__':
    sys.exit(main())
