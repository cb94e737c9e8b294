"""The sweep: --vary parsing and refusals, rows identical on every backend (serial, process
pool, a Dask LocalCluster on loopback) and in the serial order, results written as they
arrive and resumed after an interruption, the progress line, the worst-case report."""
import dataclasses
import io
import json
import pickle
import re
import subprocess
import sys

import pytest

from adl_slew.core.params import PlantParams, default_config_path, load_config
from adl_slew.core.simulate import simulate, table_row
from adl_slew.tools import backends, cli
from adl_slew.tools.backends import DaskBackend, PoolBackend, SerialBackend, make_backend
from adl_slew.tools.plant_grid import grid_points, parse_values, parse_vary, plant_parameters
from adl_slew.tools.progress import ProgressBar, format_duration, format_progress
from adl_slew.tools.runs import default_runs
from adl_slew.tools.sweep import (EI_SCALES, SweepSpec, bag_name, run_sweep, sweep,
                                  sweep_bag_name)
from adl_slew.tools.sweep_file import RESULTS_NAME, ResultsFile, read_results
from adl_slew.tools.sweep_report import print_sweep, worst_by

CFG = load_config()
RUNS = [r for r in default_runs(CFG) if r[0] in ('zv', 'adl')]
#: The small sweep the backends must agree on: 1 seed, 2 EI scales, 2 controllers.
SPEC = SweepSpec(cfg=CFG, controllers=tuple(RUNS), seeds=(0,), vary={'ei_scale': (0.8, 1.2)})
SMALL_OPTIONS = {'--seeds': '1', '--vary': 'ei_scale=0.8,1.2', '--runs': 'zv,adl',
                 '--workers': '1'}
SMALL = [word for item in SMALL_OPTIONS.items() for word in item]


def _text(rows) -> str:
    """Rows as the results file holds them (NaN-safe comparison, float for float)."""
    return json.dumps(rows)


@pytest.fixture(scope='module')
def serial_rows():
    return run_sweep(SPEC)


# --- --vary ------------------------------------------------------------------------------

def test_vary_names_are_the_keywords_of_plant_with_changes():
    names = plant_parameters()
    assert {'ei_scale', 'tip_mass_kg'} <= set(names)
    assert all(kind in (float, int) for kind in names.values())


def test_a_new_with_changes_keyword_can_be_swept_without_a_change(monkeypatch):
    def with_changes(self, ei_scale: float = 1.0, damping_ratio: float | None = None,
                     n_modes: int | None = None):
        changes = {'flexural_rigidity_n_m2': self.flexural_rigidity_n_m2 * ei_scale}
        if damping_ratio is not None:
            changes['damping_ratio'] = damping_ratio
        if n_modes is not None:
            changes['n_modes'] = n_modes
        return dataclasses.replace(self, **changes)
    monkeypatch.setattr(PlantParams, 'with_changes', with_changes)
    assert plant_parameters() == {'ei_scale': float, 'damping_ratio': float, 'n_modes': int}
    assert parse_vary(['damping_ratio=0:0.02:0.01', 'n_modes=4,6']) == {
        'damping_ratio': (0.0, 0.01, 0.02), 'n_modes': (4, 6)}
    with pytest.raises(ValueError, match=r'--vary damping_ratio=0\.9: plant\.damping_ratio'):
        parse_vary(['damping_ratio=0.9'])
    with pytest.raises(ValueError, match=r"--vary n_modes: value '4\.5' is not an integer"):
        parse_vary(['n_modes=4.5'])


def test_values_as_a_list_or_a_decimal_range():
    assert parse_values('ei_scale', '0.8, 1,1.25') == (0.8, 1.0, 1.25)
    assert parse_values('ei_scale', '0.6:1.4:0.1') == EI_SCALES
    assert parse_values('tip_mass_kg', '0:0.01:0.004') == (0.0, 0.004, 0.008)
    assert parse_values('tip_mass_kg', '0.005:0.005:0.001') == (0.005,)


def test_several_vary_give_the_grid_product_first_outermost():
    vary = parse_vary(['tip_mass_kg=0,0.005', 'ei_scale=0.8,1,1.2'])
    assert list(vary) == ['tip_mass_kg', 'ei_scale']
    assert grid_points(vary) == [{'tip_mass_kg': m, 'ei_scale': e}
                                 for m in (0.0, 0.005) for e in (0.8, 1.0, 1.2)]


@pytest.mark.parametrize('spec, words', [
    ('stiffness=1', ['--vary stiffness', 'unknown', 'ei_scale', 'tip_mass_kg']),
    ('ei_scale', ['NAME=VALUES', 'ei_scale, tip_mass_kg']),
    ('ei_scale=', ['--vary ei_scale', 'no values']),
    ('ei_scale=0.8,x', ["'x'", 'not a number', 'start:stop:step']),
    ('ei_scale=nan', ["'nan'", 'not a number']),
    ('ei_scale=1.2:0.8:0.1', ['1.2:0.8:0.1', 'step > 0']),
    ('ei_scale=0.8:1.2', ['0.8:1.2', 'not start:stop:step']),
    ('ei_scale=0.8:1.2:0', ['step > 0']),
    ('ei_scale=1,1.0', ['1.0', 'given twice']),
    ('ei_scale=0,1', ['--vary ei_scale=0.0', 'plant_ei_scale', 'allowed range (0.0, 100.0]']),
    ('tip_mass_kg=-0.001', ['--vary tip_mass_kg=-0.001', 'allowed range [0.0']),
])
def test_bad_vary_is_refused_by_name_with_exit_2_and_one_line(spec, words, capsys):
    assert cli.main(['sweep', '--vary', spec]) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and err.startswith('adl-slew: error: ')
    for word in words:
        assert word in err, (word, err)


def test_same_name_twice_and_other_bad_options_are_refused(capsys):
    for argv, word in ((['--vary', 'ei_scale=1', '--vary', 'ei_scale=2'], 'given twice'),
                       (['--runs', 'zv,lqr'], "unknown run 'lqr'"),
                       (['--seeds', '0'], '--seeds = 0'),
                       (['--workers', '0'], '--workers = 0'),
                       (['--resume'], '--resume needs --out'),
                       (['--workers', '2', '--scheduler', 'tcp://127.0.0.1:1'],
                        'allowed one of them')):
        assert cli.main(['sweep'] + argv) == 2
        err = capsys.readouterr().err
        assert err.count('\n') == 1 and word in err, (argv, err)


def test_default_sweep_is_the_ei_sweep_with_the_rows_of_direct_simulations(tmp_path):
    assert cli.main(['sweep', '--seeds', '1', '--runs', 'bang_bang', '--workers', '1',
                     '--out', str(tmp_path)]) == 0
    header, rows, _ = read_results(tmp_path / RESULTS_NAME)
    assert header['vary'] == {'ei_scale': list(EI_SCALES)}
    assert [r['ei_scale'] for r in rows] == list(EI_SCALES)
    # A row is what the sweep always gave: table_row against bang-bang on the same plant
    # and seed, with the run's label and the EI scale.
    runs = [r for r in default_runs(CFG) if r[0] in ('bang_bang', 'dl')]
    for row in sweep(CFG, runs, [2], scales=(0.7,)):
        plant = CFG.plant.with_changes(ei_scale=0.7)
        bb = simulate(CFG, 'bang_bang', plant=plant, seed=2)
        expected = table_row(simulate(CFG, row['run'], plant=plant, seed=2), bb)
        expected.update({'run': row['run'], 'ei_scale': 0.7})
        assert _text(row) == _text(expected)


# --- backends ------------------------------------------------------------------------------

class ReversedBackend(SerialBackend):
    """Finishes the tasks in the reverse order (as a pool may)."""

    def imap_unordered(self, fn, items):
        for item in reversed(list(items)):
            yield fn(item)


def test_rows_come_in_the_serial_order_whatever_order_tasks_finish(serial_rows):
    assert [(r['ei_scale'], r['run']) for r in serial_rows] == [
        (0.8, 'zv'), (0.8, 'adl'), (1.2, 'zv'), (1.2, 'adl')]
    arrived = []
    rows = run_sweep(SPEC, ReversedBackend(), on_rows=arrived.extend)
    assert [i for i, _ in arrived] == [2, 3, 0, 1]
    assert _text(rows) == _text(serial_rows)


def test_process_pool_gives_the_serial_rows(serial_rows):
    rows = run_sweep(SPEC, PoolBackend(2))
    assert _text(rows) == _text(serial_rows)


def test_backend_choice():
    assert isinstance(make_backend(1), SerialBackend)
    pool = make_backend(3)
    assert isinstance(pool, PoolBackend) and pool.workers == 3
    assert make_backend().workers == backends.local_cores()


@pytest.fixture(scope='module')
def cluster():
    """Two worker processes on loopback only, no dashboard."""
    distributed = pytest.importorskip('distributed')
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host='127.0.0.1', dashboard_address=None) as local:
        assert local.scheduler_address.startswith('tcp://127.0.0.1:')
        yield local


def test_local_cluster_gives_the_serial_rows(cluster, serial_rows):
    backend = DaskBackend(cluster.scheduler_address)
    try:
        assert backend.workers == 2
        rows = run_sweep(SPEC, backend)
    finally:
        backend.close()
    assert _text(rows) == _text(serial_rows)


def test_dask_tasks_carry_several_sweep_tasks_in_a_large_sweep_only():
    assert backends.dask_batch_size(100, 2) == backends.DASK_BATCH_MAX == 4
    assert backends.dask_batch_size(16, 2) == 2
    assert backends.dask_batch_size(7, 2) == 1
    assert backends.dask_batch_size(0, 2) == 1
    assert backends.run_batch(lambda x: 2 * x, [1, 2, 3]) == [2, 4, 6]


def test_local_cluster_in_batches_gives_the_serial_rows(cluster, monkeypatch):
    spec = SweepSpec(cfg=CFG, controllers=tuple(RUNS)[:2], seeds=(0, 1, 2),
                     vary={'ei_scale': (0.8, 1.2)})
    monkeypatch.setattr(backends, 'DASK_BATCHES_PER_WORKER', 1)
    assert backends.dask_batch_size(len(spec.tasks()), 2) == 3  # two Dask tasks of three
    backend = DaskBackend(cluster.scheduler_address)
    try:
        rows = run_sweep(spec, backend)
    finally:
        backend.close()
    assert _text(rows) == _text(run_sweep(spec, SerialBackend()))


def test_sweep_command_on_the_cluster_writes_the_serial_rows(cluster, serial_rows,
                                                             tmp_path, capsys):
    argv = ['sweep'] + SMALL[:-2] + ['--scheduler', cluster.scheduler_address,
                                     '--out', str(tmp_path)]
    assert cli.main(argv) == 0
    assert 'backend dask (2 worker(s))' in capsys.readouterr().out
    _, rows, _ = read_results(tmp_path / RESULTS_NAME)
    assert _text(sorted(rows, key=SPEC.run_index)) == _text(serial_rows)


def test_unreachable_scheduler_is_refused_by_name(monkeypatch):
    pytest.importorskip('distributed')
    monkeypatch.setattr(backends, 'CONNECT_TIMEOUT_S', 1.0)
    with pytest.raises(ValueError, match=r"--scheduler 'tcp://127\.0\.0\.1:9': no Dask"):
        DaskBackend('tcp://127.0.0.1:9')


def test_record_on_the_pool_writes_each_run_where_the_serial_sweep_would(tmp_path):
    pytest.importorskip('mcap_ros2')
    from adl_slew.recording.mcap_files import read_run_info

    spec = dataclasses.replace(SPEC, vary={'ei_scale': (0.8,)}, record=str(tmp_path))
    rows = run_sweep(spec, PoolBackend(2))
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        sweep_bag_name(label, 0.8, 0) for label, *_ in RUNS)
    for row in rows:
        assert row['bag'] == str(tmp_path / sweep_bag_name(row['run'], 0.8, 0))
        info = read_run_info(row['bag'])
        assert (info.controller, info.seed) == (row['run'], 0)
        assert info.plant == CFG.plant.with_changes(ei_scale=0.8)


def test_spec_sent_with_each_task_does_not_grow_with_the_sweep():
    spec = dataclasses.replace(SPEC, seeds=tuple(range(200)))
    size = len(pickle.dumps(spec))
    assert spec.run_index({'ei_scale': 1.2, 'seed': 199, 'run': 'adl'}) == spec.total_runs - 1
    assert len(pickle.dumps(spec)) == size
    again = pickle.loads(pickle.dumps(spec))
    assert again == spec and again.run_index({'ei_scale': 0.8, 'seed': 1, 'run': 'zv'}) == 2


def test_bag_names():
    assert bag_name('adl', {'ei_scale': 0.8}, 3) == sweep_bag_name('adl', 0.8, 3)
    assert bag_name('adl', {'tip_mass_kg': 0.005, 'ei_scale': 1.1}, 0) == \
        'adl_tip_mass_kg0.005_ei_scale1.1_seed0.mcap'


# --- results file and resume ----------------------------------------------------------------

#: The sweep of the results-file tests (cheap runs: bang-bang is the task's reference).
FILE_OPTIONS = {'--seeds': '1', '--vary': 'ei_scale=0.8,1.2', '--runs': 'bang_bang,zv',
                '--workers': '1'}
FILE_SPEC = SweepSpec(cfg=CFG, controllers=tuple(r for r in default_runs(CFG)
                                                 if r[0] in ('bang_bang', 'zv')),
                      seeds=(0,), vary={'ei_scale': (0.8, 1.2)})


def _run(out, *extra, **options):
    options = dict(FILE_OPTIONS, **options)
    argv = [word for item in options.items() for word in item]
    return cli.main(['sweep'] + argv + ['--out', str(out)] + list(extra))


@pytest.fixture(scope='module')
def finished(tmp_path_factory):
    """The output directory of the uninterrupted sweep."""
    out = tmp_path_factory.mktemp('finished')
    assert _run(out) == 0
    return out


def _copy(finished, tmp_path, png=True):
    """The finished sweep's outputs in ``tmp_path``; returns the results file there."""
    for name in (RESULTS_NAME, 'sweep.png') if png else (RESULTS_NAME,):
        (tmp_path / name).write_bytes((finished / name).read_bytes())
    return tmp_path / RESULTS_NAME


def _rows(finished):
    return read_results(finished / RESULTS_NAME)[1]


def test_results_file_is_a_header_then_one_row_per_run(finished):
    header, rows, _ = read_results(finished / RESULTS_NAME)
    assert header == json.loads(json.dumps(FILE_SPEC.header()))
    assert _text(rows) == _text(run_sweep(FILE_SPEC))
    assert [(r['ei_scale'], r['run']) for r in rows] == [
        (0.8, 'bang_bang'), (0.8, 'zv'), (1.2, 'bang_bang'), (1.2, 'zv')]
    assert (finished / 'sweep.png').stat().st_size > 0


@pytest.mark.parametrize('keep_rows, cut_bytes', [(0, 0), (1, 0), (3, 25)])
def test_resume_after_an_interruption_gives_the_uninterrupted_rows(finished, tmp_path,
                                                                   keep_rows, cut_bytes):
    path = _copy(finished, tmp_path)
    lines = path.read_bytes().splitlines(keepends=True)
    # The file as an interrupted sweep leaves it: the header, the rows finished so far and
    # (cut_bytes) the start of a row being written.
    path.write_bytes(b''.join(lines[:1 + keep_rows]) + lines[1 + keep_rows][:cut_bytes])
    assert _run(tmp_path, '--resume') == 0
    header, rows, end = read_results(path)
    assert end == path.stat().st_size
    assert _text(rows[:keep_rows]) == _text(_rows(finished)[:keep_rows])
    assert _text(sorted(rows, key=FILE_SPEC.run_index)) == _text(_rows(finished))


def test_interrupted_command_keeps_the_finished_runs_and_resume_finishes(finished, tmp_path,
                                                                         monkeypatch, capsys):
    class Interrupted(SerialBackend):
        def imap_unordered(self, fn, items):
            items = list(items)
            yield fn(items[0])
            raise KeyboardInterrupt
    monkeypatch.setattr(backends, 'make_backend', lambda *a: Interrupted())
    assert _run(tmp_path) == 130
    err = capsys.readouterr().err
    assert 'interrupted; 2 of 4 runs kept' in err and '--resume' in err
    assert len(read_results(tmp_path / RESULTS_NAME)[1]) == 2
    monkeypatch.undo()
    assert _run(tmp_path, '--resume') == 0
    assert _text(read_results(tmp_path / RESULTS_NAME)[1]) == _text(_rows(finished))


def test_resume_of_a_complete_sweep_runs_nothing(finished, tmp_path, monkeypatch):
    _copy(finished, tmp_path)
    monkeypatch.setattr('adl_slew.tools.sweep.simulate', None)
    assert _run(tmp_path, '--resume') == 0
    assert _text(read_results(tmp_path / RESULTS_NAME)[1]) == _text(_rows(finished))


@pytest.mark.parametrize('option, value, words', [
    ('--seeds', '2', ['seeds = [0] there, [0, 1] here']),
    ('--vary', 'ei_scale=0.8,1.3', ['vary.ei_scale[1] = 1.2 there, 1.3 here']),
    ('--runs', 'zv', ['runs = ']),
    ('--config', 'OTHER', ['config.controller.trigger_fraction = 0.22 there, 0.23 here']),
])
def test_resume_of_another_sweep_is_refused_by_name(finished, tmp_path, option, value, words,
                                                    capsys):
    path = _copy(finished, tmp_path)
    before = path.read_bytes()
    if value == 'OTHER':
        text = default_config_path().read_text()
        assert 'trigger_fraction: 0.22' in text
        value = tmp_path / 'other.yaml'
        value.write_text(text.replace('trigger_fraction: 0.22', 'trigger_fraction: 0.23'))
    assert _run(tmp_path, '--resume', **{option: str(value)}) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'holds another sweep' in err and '--overwrite' in err
    for word in words:
        assert word in err, err
    assert path.read_bytes() == before


def test_existing_outputs_need_resume_or_overwrite(finished, tmp_path, capsys):
    path = _copy(finished, tmp_path)
    before = path.read_bytes()
    assert _run(tmp_path) == 2
    err = capsys.readouterr().err
    assert RESULTS_NAME in err and '--resume' in err and '--overwrite' in err
    path.unlink()
    assert _run(tmp_path) == 2
    assert 'sweep.png' in capsys.readouterr().err
    path.write_text('not a sweep\n')
    assert _run(tmp_path, '--resume') == 2
    assert 'is not a sweep results file' in capsys.readouterr().err
    assert _run(tmp_path, '--resume', '--overwrite') == 2
    assert 'allowed one of them' in capsys.readouterr().err
    assert _run(tmp_path, '--overwrite') == 0
    assert path.read_bytes() == before


def test_existing_recordings_need_overwrite(tmp_path, capsys):
    record = tmp_path / 'bags'
    record.mkdir()
    (record / sweep_bag_name('zv', 1.2, 0)).write_bytes(b'old')
    assert cli.main(['sweep'] + SMALL + ['--record', str(record)]) == 2
    err = capsys.readouterr().err
    assert sweep_bag_name('zv', 1.2, 0) in err and '--overwrite' in err
    assert (record / sweep_bag_name('zv', 1.2, 0)).read_bytes() == b'old'


def test_a_broken_row_in_the_middle_is_refused_with_its_line(finished, tmp_path):
    path = _copy(finished, tmp_path)
    lines = path.read_bytes().splitlines(keepends=True)
    path.write_bytes(lines[0] + lines[1][:30] + b'\n' + b''.join(lines[2:]))
    with pytest.raises(ValueError, match='line 2 is not JSON'):
        ResultsFile(path, FILE_SPEC, resume=True)


# --- progress -------------------------------------------------------------------------------

def test_progress_line_has_counts_rate_and_eta():
    assert format_progress(50, 200, 10.0) == (
        'sweep  50/200 runs  25.0 % [######------------------] 5.00 runs/s  ETA 30 s')
    # Runs of the resumed file count as done but not in the rate.
    assert format_progress(150, 200, 10.0, initial=100).endswith('5.00 runs/s  ETA 10 s')
    assert format_progress(0, 200, 0.0).endswith('- runs/s  ETA -')
    assert format_progress(200, 200, 125.0).endswith(
        '[########################] 1.60 runs/s  done in 2 min 05 s')
    assert [format_duration(s) for s in (0.4, 59, 61, 3599, 7380)] == [
        '0 s', '59 s', '1 min 01 s', '59 min 59 s', '2 h 03 min']


def test_progress_bar_redraws_on_a_terminal_and_writes_lines_into_a_file():
    now = [0.0]
    tty = io.StringIO()
    bar = ProgressBar(tty, tty=True, clock=lambda: now[0])
    for done in range(1, 5):
        now[0] += 0.06
        bar(done, 4)
    assert tty.getvalue().count('\r') == 3  # 1, 3 (0.12 s apart) and the final 4
    assert tty.getvalue().endswith('done in 0 s\x1b[K\n')
    log = io.StringIO()
    bar = ProgressBar(log, tty=False, clock=lambda: now[0])
    for done in range(1, 11):
        now[0] += 1.0
        bar(done, 10)
    lines = log.getvalue().splitlines()
    assert [line.split()[1] for line in lines] == ['1/10', '6/10', '10/10']


def test_sweep_command_progress_on_stderr(tmp_path, capsys):
    assert _run(tmp_path, '--progress') == 0
    lines = capsys.readouterr().err.splitlines()
    pattern = re.compile(r'sweep \d/4 runs +[\d.]+ % \[[#-]{24}\] ([\d.]+|-) runs/s  '
                         r'(ETA .+|done in .+)')
    assert lines and all(pattern.fullmatch(line) for line in lines), lines
    assert lines[0].startswith('sweep 0/4') and lines[-1].startswith('sweep 4/4')


# --- report --------------------------------------------------------------------------------

def test_worst_case_over_seeds_and_the_other_varied_parameters(capsys):
    # Binary fractions, so that the worst cases are exact.
    rows = [{'run': run, 'ei_scale': e, 'tip_mass_kg': m, 'seed': s,
             'max_root_moment_ratio': e + 4 * m + s / 4 + (run == 'adl'), 'residual_ratio': m,
             'maneuver_time_s': 2.0}
            for run in ('dl', 'adl') for e in (0.5, 1.5) for m in (0.0, 0.25)
            for s in (0, 1)]
    assert worst_by(rows, 'ei_scale', 'max_root_moment_ratio') == {
        'dl': {0.5: 1.75, 1.5: 2.75}, 'adl': {0.5: 2.75, 1.5: 3.75}}
    assert worst_by(rows, 'tip_mass_kg', 'max_root_moment_ratio')['dl'] == {
        0.0: 1.75, 0.25: 2.75}
    print_sweep(rows, ['ei_scale', 'tip_mass_kg'])
    out = capsys.readouterr().out
    assert 'max root moment / allowable vs ei_scale (worst seed and every tip_mass_kg)' in out
    assert 'residual / allowable vs tip_mass_kg (worst seed and every ei_scale)' in out
    assert re.search(r'^run +0\.5 +1\.5$', out, re.M)
    assert re.search(r'^adl +2\.750 +3\.750$', out, re.M)


def test_sweep_command_imports_neither_rclpy_nor_dask_unless_asked(tmp_path):
    script = (
        'import json, sys\n'
        'from adl_slew.tools import cli\n'
        f"code = cli.main(['sweep', '--seeds', '1', '--vary', 'ei_scale=1', '--runs', 'zv', "
        f"'--workers', '1', '--out', {str(tmp_path)!r}])\n"
        "print(json.dumps([code, 'rclpy' in sys.modules, 'distributed' in sys.modules]))\n")
    done = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout.splitlines()[-1]) == [0, False, False]
