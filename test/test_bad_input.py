"""Every command given damaged input: exit status 2, one line on stderr naming the input, no
traceback; never a silent default, an empty result or a replaced file.

The damaged inputs: a real (small, offline) recording truncated at every record boundary and
with bits flipped in each record type, configuration files garbled, of the wrong shape, with
every scalar form rcl reads and lacking each required value in turn, and output paths that
exist, are directories or symbolic links. The commands run in-process through their
``main(argv)``; a few run through the installed entry point. ``CASES`` counts the cases; the
module prints the count at its end (``pytest -s``).
"""
import contextlib
import dataclasses
import io
import math
import os
import shutil
import struct
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
import yaml

from adl_slew.core import maneuver as maneuver_module
from adl_slew.core.controllers import CONTROLLERS
from adl_slew.core.estimators import ESTIMATOR_NAMES
from adl_slew.core.params import load_config, required_names
from adl_slew.core.rcl_yaml import rcl_scalar
from adl_slew.core.simulate import simulate
from adl_slew.graph import workdir
from adl_slew.recording.offline import write_offline_bag
from adl_slew.tools.cli import main

ROOT = Path(__file__).resolve().parents[1]
TABLE1 = ROOT / 'config' / 'table1.yaml'
CFG = load_config()
#: Cases run, per kind (printed at the end of the module).
CASES = Counter()
# Opcodes of the MCAP records (mcap.opcode.Opcode), by name for the messages.
OPCODES = {0x01: 'header', 0x02: 'footer', 0x03: 'schema', 0x04: 'channel', 0x05: 'message',
           0x06: 'chunk', 0x07: 'message_index', 0x08: 'chunk_index', 0x09: 'attachment',
           0x0A: 'attachment_index', 0x0B: 'statistics', 0x0C: 'metadata',
           0x0D: 'metadata_index', 0x0E: 'summary_offset', 0x0F: 'data_end'}


@pytest.fixture(scope='module', autouse=True)
def count_report():
    yield
    print(f'\ntest_bad_input: {sum(CASES.values())} damaged-input cases run: '
          + ', '.join(f'{k} {v}' for k, v in sorted(CASES.items())))


def run(argv):
    """(exit status, stdout, stderr) of ``adl-slew ARGV`` run in-process."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            status = main(argv)
        except SystemExit as exc:  # argparse
            status = exc.code
    return status, out.getvalue(), err.getvalue()


def refused(argv, *names, kind='refused'):
    """Assert ``adl-slew ARGV`` exits 2 with one stderr line naming ``names``; the line."""
    CASES[kind] += 1
    status, _, err = run(argv)
    assert status == 2, (argv, status, err)
    assert 'Traceback' not in err, err
    lines = err.splitlines()
    assert len(lines) == 1, (argv, err)
    for name in names:
        assert str(name) in lines[0], (argv, name, lines[0])
    return lines[0]


# ----------------------------------------------------------------------------- a recording
def records_of(data: bytes) -> list:
    """(offset, opcode, length) of every top-level record, footer included."""
    out, pos = [], 8
    while pos + 9 <= len(data):
        opcode, length = struct.unpack_from('<BQ', data, pos)
        out.append((pos, opcode, length))
        pos += 9 + length
        if opcode == 0x02:
            break
    return out


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    """A short bang-bang run written as an offline recording (0.3 MiB), its bytes, records
    and the intact outputs of compare and estimate."""
    folder = tmp_path_factory.mktemp('bad_input')
    cfg = dataclasses.replace(CFG, maneuver=dataclasses.replace(CFG.maneuver,
                                                                residual_window_s=0.2))
    path = write_offline_bag(folder / 'run.mcap', simulate(cfg, 'bang_bang', seed=1), cfg)
    data = path.read_bytes()
    intact = {cmd: run([cmd, str(path)]) for cmd in ('compare', 'estimate')}
    for cmd, (status, out, err) in intact.items():
        assert status == 0 and out and not err, (cmd, err)
    return {'path': path, 'folder': folder, 'data': data, 'records': records_of(data),
            'intact': intact}


def data_end_of(bag) -> int:
    """Offset just after the DataEnd record (where the summary section starts)."""
    pos, _, length = next(r for r in bag['records'] if r[1] == 0x0F)
    return pos + 9 + length


def test_the_recording_has_every_record_type_of_a_recorder_file(bag):
    kinds = {OPCODES[op] for _, op, _ in bag['records']}
    assert {'header', 'metadata', 'chunk', 'message_index', 'data_end', 'schema', 'channel',
            'chunk_index', 'statistics', 'metadata_index', 'summary_offset',
            'footer'} <= kinds
    assert sum(op == 0x06 for _, op, _ in bag['records']) >= 5


def test_truncated_at_every_record_boundary(bag, tmp_path):
    data, end = bag['data'], data_end_of(bag)
    cuts = sorted({0, 4, 8, len(data) - 8} | {pos for pos, _, _ in bag['records']})
    summary_cuts = [c for c in cuts if c >= end]
    for cut in cuts:
        path = tmp_path / f'cut_{cut}.mcap'
        path.write_bytes(data[:cut])
        if cut < 8:
            for cmd in ('compare', 'estimate'):
                refused([cmd, str(path)], path, 'not an MCAP file', kind='truncated')
            refused(['bag', 'info', str(path)], path, 'not an MCAP file', kind='truncated')
            continue
        if cut < end:
            for cmd in ('compare', 'estimate'):
                refused([cmd, str(path)], path, 'incomplete', kind='truncated')
            CASES['truncated'] += 1
            status, out, _ = run(['bag', 'info', str(path)])
            assert status == 0 and 'INCOMPLETE' in out, cut
            out_path = tmp_path / f'rec_{cut}.mcap'
            CASES['truncated'] += 1
            status, out, err = run(['bag', 'recover', str(path), str(out_path)])
            if status == 2:
                assert 'no readable message' in err and len(err.splitlines()) == 1, err
                assert not out_path.exists()
            else:
                assert status == 0 and out_path.stat().st_size > 0 and 'recovered' in out
            continue
        # Only the summary is torn: the data section is whole and read as it is.
        if cut in (summary_cuts[0], summary_cuts[-1]):
            CASES['truncated'] += 1
            assert run(['compare', str(path)])[:2] == bag['intact']['compare'][:2]


def flipped(data: bytes, offset: int, bit: int = 4) -> bytes:
    out = bytearray(data)
    out[offset] ^= 1 << bit
    return bytes(out)


def test_bit_flips_in_each_record_type(bag, tmp_path):
    """Opcode, length and body of the first record of each type: a flip in the data section
    is found and refused by name; one in the summary (not read) changes nothing."""
    data, end = bag['data'], data_end_of(bag)
    seen = set()
    for pos, opcode, length in bag['records']:
        if opcode in seen:
            continue
        seen.add(opcode)
        for where, offset in (('opcode', pos), ('length', pos + 1),
                              ('body', pos + 9 + length // 2)):
            name = f'{OPCODES[opcode]}_{where}'
            path = tmp_path / f'{name}.mcap'
            path.write_bytes(flipped(data, offset))
            for cmd in ('compare', 'estimate'):
                result = run([cmd, str(path)])
                if result[0] == 0 and not result[2]:
                    # Not refused: then nothing it reads was changed (the summary, or the
                    # length of the DataEnd record, where reading stops).
                    CASES['bit flip'] += 1
                    if cmd == 'compare':  # (estimate prints compute times)
                        assert result == bag['intact'][cmd], name
                    assert pos >= end or OPCODES[opcode] == 'data_end', name
                else:
                    refused([cmd, str(path)], path, kind='bit flip')
    for offset in range(8):
        path = tmp_path / f'magic_{offset}.mcap'
        path.write_bytes(flipped(data, offset))
        refused(['compare', str(path)], path, 'not an MCAP file', kind='bit flip')


def test_garbage_after_the_magic_and_empty_files(bag, tmp_path):
    for name, content in (('garbage', bag['data'][:8] + os.urandom(5000)),
                          ('magic_only', bag['data'][:8]), ('empty', b''),
                          ('text', b'hello world\n' * 10)):
        path = tmp_path / f'{name}.mcap'
        path.write_bytes(content)
        for argv in (['compare', str(path)], ['estimate', str(path)],
                     ['bag', 'recover', str(path), str(tmp_path / f'{name}_out.mcap')]):
            refused(argv, path, kind='garbage')
        assert not (tmp_path / f'{name}_out.mcap').exists()
    refused(['compare', str(tmp_path / 'nowhere.mcap')], 'nowhere.mcap', kind='garbage')
    refused(['estimate', str(tmp_path)], str(tmp_path), 'directory', kind='garbage')
    refused(['bag', 'info', str(tmp_path)], str(tmp_path), 'directory', kind='garbage')


def chunk_messages(data: bytes, pos: int) -> int:
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk
    from mcap.stream_reader import breakup_chunk

    _, length = struct.unpack_from('<BQ', data, pos)
    chunk = Chunk.read(ReadDataStream(io.BytesIO(data[pos + 9:pos + 9 + length])))
    return sum(type(r).__name__ == 'Message' for r in breakup_chunk(chunk))


def messages(path) -> list:
    from mcap.reader import make_reader

    with open(path, 'rb') as stream:
        return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(stream).iter_messages(
            log_time_order=False)]


@pytest.mark.parametrize('where', ['body', 'length'])
def test_recover_keeps_every_message_outside_a_corrupt_chunk(bag, tmp_path, where):
    data = bag['data']
    chunks = [pos for pos, op, _ in bag['records'] if op == 0x06]
    middle = chunks[len(chunks) // 2]
    lost = chunk_messages(data, middle)
    original = messages(bag['path'])
    assert 0 < lost < len(original)
    _, length = struct.unpack_from('<BQ', data, middle)
    # The body (CRC and decompression fail) or the top byte of the length (the chunk then
    # runs past the end of the file: the reading resynchronises on the next chunk).
    offset = middle + 9 + length // 2 if where == 'body' else middle + 8
    damaged = tmp_path / 'damaged.mcap'
    damaged.write_bytes(flipped(data, offset))
    line = refused(['compare', str(damaged)], damaged, 'damaged', f'{len(original) - lost} '
                   'messages are readable', kind='corrupt chunk')
    assert f'bytes {middle}..' in line
    out = tmp_path / 'recovered.mcap'
    status, text, err = run(['bag', 'recover', str(damaged), str(out)])
    assert status == 0, err
    assert f'recovered {len(original) - lost} messages' in text and 'skipped' in text
    report_messages = messages(out)
    assert len(report_messages) == len(original) - lost
    # Every message before and after the chunk, in order, byte for byte.
    before = sum(chunk_messages(data, pos) for pos in chunks if pos < middle)
    assert report_messages == original[:before] + original[before + lost:]


# ----------------------------------------------------------------------------- outputs
def test_outputs_are_never_replaced_nor_followed(bag, tmp_path):
    path = bag['path']
    existing = tmp_path / 'existing.mcap'
    existing.write_text('keep me')
    target = tmp_path / 'target.txt'
    target.write_text('keep me too')
    link = tmp_path / 'link.mcap'
    link.symlink_to(target)
    folder = tmp_path / 'folder'
    folder.mkdir()
    refused(['bag', 'recover', str(path), str(folder)], folder, 'directory', kind='output')
    refused(['bag', 'recover', str(path), str(folder) + '/'], 'directory', kind='output')
    refused(['bag', 'recover', str(path), str(existing)], existing, 'exists', '--overwrite',
            kind='output')
    refused(['bag', 'recover', str(path), str(link)], link, 'symbolic link', kind='output')
    refused(['bag', 'recover', str(path), str(link), '--overwrite'], link, 'symbolic link',
            kind='output')
    assert existing.read_text() == 'keep me' and target.read_text() == 'keep me too'
    assert run(['bag', 'recover', str(path), str(existing), '--overwrite'])[0] == 0
    assert existing.read_bytes()[:8] == path.read_bytes()[:8]
    out = tmp_path / 'cmp'
    out.mkdir()
    (out / 'table2.md').write_text('old table')
    refused(['compare', str(path), '--out', str(out)], 'table2.md', 'exists', kind='output')
    assert (out / 'table2.md').read_text() == 'old table'
    refused(['compare', str(path), '--out', str(existing)], existing, 'not a directory',
            kind='output')
    (out / 'table2.json').symlink_to(target)
    refused(['compare', str(path), '--out', str(out), '--overwrite'], 'table2.json',
            'symbolic link', kind='output')
    assert target.read_text() == 'keep me too'
    (tmp_path / 'sw').mkdir()
    (tmp_path / 'sw' / 'sweep.jsonl').write_text('old')
    refused(['sweep', '--seeds', '1', '--out', str(tmp_path / 'sw')], 'sweep.jsonl', 'exists',
            kind='output')
    bags = tmp_path / 'bags'
    bags.mkdir()
    (bags / 'dl_ei1.00_seed0.mcap').write_text('old bag')
    refused(['sweep', '--seeds', '1', '--record', str(bags)], 'dl_ei1.00_seed0.mcap',
            'exists', kind='output')
    (tmp_path / 't2').mkdir()
    (tmp_path / 't2' / 'runs.png').write_text('old')
    refused(['table2', '--out', str(tmp_path / 't2')], 'runs.png', 'exists', kind='output')
    refused(['feasibility', '--ratio', '5.8', '--plot', str(existing)], existing, 'exists',
            kind='output')
    refused(['feasibility', '--ratio', '5.8', '--plot', str(link)], link, 'symbolic link',
            kind='output')


def test_bringup_refuses_bad_arguments_before_any_node_starts(tmp_path):
    pytest.importorskip('rclpy')
    existing = tmp_path / 'old.mcap'
    existing.write_text('old recording')
    link = tmp_path / 'link.mcap'
    link.symlink_to(existing)
    before = set(Path(workdir.tempfile.gettempdir()).glob('adl_slew_bringup_*'))
    base = ['bringup', '--controller', 'bang_bang']
    refused(base + ['--record', str(existing)], existing, 'exists', '--overwrite',
            kind='bringup')
    refused(base + ['--record', str(link), '--overwrite'], link, 'symbolic link',
            kind='bringup')
    refused(base + ['--record', str(tmp_path)], tmp_path, 'directory', kind='bringup')
    refused(base + ['--record', str(tmp_path / 'no' / 'x.mcap')], 'does not exist',
            kind='bringup')
    refused(['bringup', '--controller', 'zv', '--estimator', 'etfe'], '--estimator',
            "'zv'", kind='bringup')
    refused(base + ['--seed', '-1'], 'seed', kind='bringup')
    refused(base + ['--min-free-mb', '-1'], '--min-free-mb', kind='bringup')
    refused(base + ['--listen-s', '0.5'], '--listen-s', '0.5', '[1, 10]', kind='bringup')
    refused(base + ['--listen-s', 'nan'], '--listen-s', 'nan', kind='bringup')
    refused(base + ['--config', str(tmp_path / 'none.yaml')], 'none.yaml', kind='bringup')
    assert existing.read_text() == 'old recording'
    after = set(Path(workdir.tempfile.gettempdir()).glob('adl_slew_bringup_*'))
    assert after <= before  # no temporary folder left behind


def test_stale_work_folders_are_removed_only_when_provably_stale(tmp_path):
    done = subprocess.run([sys.executable, '-c', 'import os; print(os.getpid())'],
                          capture_output=True, text=True, check=True)
    dead = int(done.stdout)
    stale = tmp_path / 'adl_slew_bringup_stale'
    live = tmp_path / 'adl_slew_bringup_live'
    unknown = tmp_path / 'adl_slew_bringup_unknown'
    for folder in (stale, live, unknown):
        folder.mkdir()
        (folder / 'x.log').write_text('log')
    (stale / workdir.OWNER_FILE).write_text(f'{dead} 1')
    (live / workdir.OWNER_FILE).write_text(
        f'{os.getpid()} {workdir._start_time(os.getpid())}')
    # A live pid with another start time is a reused pid: its folder is stale.
    reused = tmp_path / 'adl_slew_bringup_reused'
    reused.mkdir()
    (reused / workdir.OWNER_FILE).write_text(f'{os.getpid()} 1')
    removed = workdir.remove_stale_work_dirs('adl_slew_bringup_', str(tmp_path))
    assert sorted(removed) == sorted([stale, reused])
    assert live.is_dir() and unknown.is_dir() and not stale.exists()
    work = workdir.make_work_dir('adl_slew_test_')
    try:
        assert (work / workdir.OWNER_FILE).read_text().split()[0] == str(os.getpid())
    finally:
        workdir.remove_work_dir(work)
    assert not work.exists()


# ----------------------------------------------------------------------------- configs
def table1() -> dict:
    return yaml.safe_load(TABLE1.read_text())


def write_config(path: Path, document) -> Path:
    path.write_text(yaml.safe_dump(document, sort_keys=False))
    return path


GARBLED = {
    'unclosed': '/**:\n  ros__parameters:\n    plant: [unclosed\n',
    'stray_colon': '/**:\n  ros__parameters:\n    plant:\n      beam_length_m: 0.8: 1\n',
    'tab': '/**:\n  ros__parameters:\n\tplant:\n      beam_length_m: 0.8\n',
    'bad_indent': '/**:\n  ros__parameters:\n    plant:\n      a: 1\n     b: 2\n',
    'top_list': '- 1\n- 2\n',
    'top_scalar': 'hello\n',
    'empty': '',
    'no_section': 'plant:\n  beam_length_m: 0.8\n',
    'parameters_list': '/**:\n  ros__parameters:\n    - plant\n',
    'group_scalar': '/**:\n  ros__parameters:\n    plant: 3\n',
    'no_value': '/**:\n  ros__parameters:\n    plant:\n      beam_length_m:\n',
    'duplicate_anchor': '/**: &a\n  ros__parameters: *b\n',
}


@pytest.mark.parametrize('name', sorted(GARBLED))
def test_garbled_config_is_refused_by_every_command(bag, tmp_path, name):
    path = tmp_path / f'{name}.yaml'
    path.write_text(GARBLED[name])
    for argv in (['modes'], ['simulate'], ['table2'], ['sweep', '--seeds', '1']):
        refused(argv + ['--config', str(path)], path, kind='config')
    refused(['estimate', str(bag['path']), '--config', str(path)], path, kind='config')
    refused(['compare', str(bag['path']), '--config', str(path)], path, kind='config')


def test_non_utf8_and_unreadable_configs(tmp_path):
    binary = tmp_path / 'binary.yaml'
    binary.write_bytes(b'/**:\n  ros__parameters:\n    plant: \xff\xfe\n')
    refused(['modes', '--config', str(binary)], binary, 'UTF-8', kind='config')
    refused(['modes', '--config', str(tmp_path)], tmp_path, 'directory', kind='config')


def test_the_issue_truncated_table1_is_refused_naming_the_safety_values(tmp_path):
    path = tmp_path / 'head.yaml'
    path.write_bytes(TABLE1.read_bytes()[:700])
    line = refused(['simulate', '--controller', 'adl', '--config', str(path)], path,
                   'controller.allowable_root_moment_n_m', kind='required')
    assert 'missing required' in line


@pytest.mark.parametrize('name', required_names())
def test_a_config_lacking_a_required_value_is_refused(tmp_path, name):
    group, key = name.split('.')
    document = table1()
    del document['/**']['ros__parameters'][group][key]
    path = write_config(tmp_path / 'lacking.yaml', document)
    line = refused(['modes', '--config', str(path)], path, name, kind='required')
    assert line.count('.') >= 1 and 'missing required' in line


def test_a_node_started_without_a_required_value_exits_2_naming_it(tmp_path):
    pytest.importorskip('rclpy')
    from adl_slew.graph.bringup import ros_environment
    from conftest import DOMAIN_ID

    document = table1()
    del document['/**']['ros__parameters']['controller']['allowable_root_moment_n_m']
    path = write_config(tmp_path / 'lacking.yaml', document)
    CASES['required'] += 1
    done = subprocess.run([sys.executable, '-m', 'adl_slew.nodes.adl_controller',
                           '--ros-args', '--params-file', str(path)],
                          env=ros_environment(domain_id=DOMAIN_ID), cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    assert 'controller.allowable_root_moment_n_m' in done.stderr
    assert 'Traceback' not in done.stderr


def test_a_node_refuses_each_missing_required_value_of_its_groups(context):
    from rclpy.parameter import Parameter

    from adl_slew.nodes.plant_sim import PlantSim

    values = {f'{g}.{k}': v for g, d in CFG.to_dict().items() if g in PlantSim.groups
              for k, v in d.items()}
    for name in required_names(PlantSim.groups):
        CASES['required'] += 1
        with pytest.raises(ValueError, match=name.replace('.', r'\.')):
            PlantSim(context=context, parameter_overrides=[
                Parameter(n, value=v) for n, v in values.items() if n != name])


#: Scalars as written in a parameter file; every form rcl_yaml_param_parser types.
SCALAR_FORMS = ['5e-3', '1e6', '1E9', '.5', '5.', '-.5', '+1.5', '1.5e+3', '2.5E-2', '12',
                '+7', '-7', '0', '-0', '0x1A', '0X1a', '-0x10', '010', '08', '0.0',
                '99999999999999999999', '0x1.8p3', '1e400', '1e-400', '.inf', '-.Inf', '+.INF',
                '.nan', '.NaN', 'inf', '-infinity', 'nan', 'yes', 'No', 'on', 'OFF', 'y', 'n',
                'True', 'false', '1_000', '0b101', '0o17', '1:30', 'null', '~', 'abc', '1e',
                '.', '0x', '"5e-3"', "'12'", '"true"']


def rcl_reads(forms, tmp_path) -> dict:
    """What rcl itself makes of each form: a node's parameters from a params file."""
    rclpy = pytest.importorskip('rclpy')
    from conftest import DOMAIN_ID

    path = tmp_path / 'forms.yaml'
    path.write_text('/**:\n  ros__parameters:\n' + ''.join(
        f'    p{i}: {form}\n' for i, form in enumerate(forms)))
    ctx = rclpy.Context()
    rclpy.init(args=['--ros-args', '--params-file', str(path)], context=ctx,
               domain_id=DOMAIN_ID)
    try:
        node = rclpy.create_node('rcl_forms', context=ctx,
                                 automatically_declare_parameters_from_overrides=True)
        values = {form: node.get_parameter(f'p{i}').value for i, form in enumerate(forms)}
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    return values


def same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


def test_scalars_are_typed_as_rcl_types_them(tmp_path):
    expected = rcl_reads(SCALAR_FORMS, tmp_path)
    for form in SCALAR_FORMS:
        CASES['yaml scalar'] += 1
        quoted = form[:1] in '"\''
        ours = rcl_scalar(form[1:-1] if quoted else form, quoted=quoted)
        assert same(ours, expected[form]), (form, ours, expected[form])


@pytest.mark.parametrize('form', SCALAR_FORMS)
def test_every_scalar_form_in_a_config_means_what_it_means_to_the_nodes(tmp_path, form):
    """``plant.tip_mass_kg: <form>``: a number in range is that number; anything else is
    refused naming the parameter (never a TypeError, never a string taken as 0)."""
    text = TABLE1.read_text().replace('      tip_mass_kg: 0.0\n', f'      tip_mass_kg: {form}\n')
    assert f'tip_mass_kg: {form}\n' in text
    path = tmp_path / 'form.yaml'
    path.write_text(text)
    quoted = form[:1] in '"\''
    value = rcl_scalar(form[1:-1] if quoted else form, quoted=quoted)
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if number and math.isfinite(value) and 0.0 <= value <= 1e6:
        CASES['yaml scalar'] += 1
        assert load_config(path).plant.tip_mass_kg == value
        assert run(['modes', '--json', '--config', str(path)])[0] == 0
    else:
        refused(['modes', '--config', str(path)], 'plant.tip_mass_kg', kind='yaml scalar')


@pytest.mark.parametrize('form, value', [('yes', True), ('n', False), ('Off', False),
                                         ('"true"', None)])
def test_boolean_forms(tmp_path, form, value):
    text = TABLE1.read_text().replace('adl_mode2_shaping: true', f'adl_mode2_shaping: {form}')
    path = tmp_path / 'bool.yaml'
    path.write_text(text)
    if value is None:
        refused(['modes', '--config', str(path)], 'controller.adl_mode2_shaping',
                kind='yaml scalar')
    else:
        CASES['yaml scalar'] += 1
        assert load_config(path).controller.adl_mode2_shaping is value


# ----------------------------------------------------------------------------- meaningless results
@pytest.mark.parametrize('seeds', ['0', '-1', '-100'])
def test_sweep_without_seeds_is_refused(seeds):
    refused(['sweep', '--seeds', seeds], '--seeds', seeds, '[1, inf)', kind='meaningless')


@pytest.mark.parametrize('controller', [c for c in CONTROLLERS if c != 'adl'])
def test_an_estimator_with_a_controller_that_uses_none_is_refused(controller):
    for estimator in ESTIMATOR_NAMES:
        refused(['simulate', '--controller', controller, '--estimator', estimator],
                '--estimator', estimator, controller, kind='meaningless')


def test_argument_errors_are_one_line_too():
    refused(['sweep', '--seeds', 'many'], '--seeds', 'many', kind='argument')
    refused(['simulate', '--controller', 'pid'], '--controller', 'pid', kind='argument')
    refused(['bag', 'info'], 'FILE', kind='argument')
    refused(['compare'], 'FILE.mcap|DIR', kind='argument')


def test_a_maneuver_that_times_out_has_no_residual_not_zero(monkeypatch):
    # Bang-bang needs 1.16 s; stopped at 0.5 s the command has not ended.
    monkeypatch.setattr(maneuver_module, 'MAX_MANEUVER_S', 0.5)
    result = simulate(CFG, 'bang_bang', seed=0)
    CASES['meaningless'] += 1
    assert 'timeout' in result.status.flags
    assert math.isnan(result.metrics.residual_root_moment_n_m)
    assert math.isnan(result.metrics.residual_ratio)
    assert result.metrics.max_root_moment_n_m > 0.0


# ----------------------------------------------------------------------------- entry point
def test_the_installed_entry_point_gives_one_line_and_status_2(bag, tmp_path):
    exe = shutil.which('adl-slew', path=str(Path(sys.executable).parent))
    if exe is None:
        pytest.skip('adl-slew is not installed beside this Python')
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(bag['data'][:len(bag['data']) // 2])
    garbled = tmp_path / 'garbled.yaml'
    garbled.write_text(GARBLED['unclosed'])
    for argv, name in (([exe, 'compare', str(cut)], cut), ([exe, 'estimate', str(cut)], cut),
                       ([exe, 'modes', '--config', str(garbled)], garbled),
                       ([exe, 'bag', 'recover', str(cut), str(tmp_path)], tmp_path)):
        CASES['entry point'] += 1
        done = subprocess.run(argv, capture_output=True, text=True, timeout=300)
        assert done.returncode == 2, done.stderr
        assert len(done.stderr.splitlines()) == 1 and str(name) in done.stderr, done.stderr
        assert 'Traceback' not in done.stderr
