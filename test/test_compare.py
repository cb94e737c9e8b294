"""``adl-slew compare``: Table 2 from bags carries exactly the run's own metrics (offline
bags: the simulation's summary; a graph recording: the live bringup's JSON), percentages of
the bang-bang run of the same plant and seed, the files and figures it promises."""
import csv
import json
import subprocess
import sys

import pytest

pytest.importorskip('mcap_ros2')

from adl_slew.tools import compare  # noqa: E402
from adl_slew.core.params import load_config  # noqa: E402
from adl_slew.core.simulate import simulate  # noqa: E402
from adl_slew.recording.offline import write_offline_bag  # noqa: E402
from conftest import DOMAIN_ID  # noqa: E402

CFG = load_config()
SEED = 1
RUNS = (('bang_bang', 1.0), ('dl', 1.0), ('adl', 1.0), ('bang_bang', 1.3), ('adl', 1.3))


@pytest.fixture(scope='module')
def bags(tmp_path_factory):
    """{(controller, EI scale): (summary, bag)} in one directory."""
    base = tmp_path_factory.mktemp('bags')
    out = {}
    for name, scale in RUNS:
        result = simulate(CFG, name, plant=CFG.plant.with_changes(ei_scale=scale), seed=SEED)
        path = write_offline_bag(base / f'{name}_ei{scale:.2f}.mcap', result, CFG)
        out[(name, scale)] = (result.summary(), path)
    return out


@pytest.fixture(scope='module')
def compared(bags, tmp_path_factory):
    out = tmp_path_factory.mktemp('compare')
    directory = next(iter(bags.values()))[1].parent
    return compare.compare([directory], str(out), stream=open('/dev/null', 'w')), out


def test_rows_carry_the_simulation_summary_and_percentages(bags, compared):
    rows, _ = compared
    assert len(rows) == len(RUNS)
    by_key = {(r['controller'], round(r['ei_scale'], 6)): r for r in rows}
    for key, (summary, path) in bags.items():
        row = by_key[key]
        for name, value in summary.items():
            assert row[name] == value, (key, name)
        bb = bags[('bang_bang', key[1])][0]
        assert row['max_pct_of_bang_bang'] == (100 * summary['max_root_moment_n_m']
                                               / bb['max_root_moment_n_m'])
        assert row['residual_pct_of_bang_bang'] == (
            100 * summary['residual_root_moment_n_m'] / bb['residual_root_moment_n_m'])
        assert row['max_pct_of_allowable'] == (100 * summary['max_root_moment_n_m']
                                               / summary['allowable_root_moment_n_m'])
    adl = by_key[('adl', 1.3)]
    assert adl['omega_1_estimate_error_ratio'] == (adl['omega_1_estimate_rad_s']
                                                   / adl['omega_1_true_rad_s'] - 1)
    assert abs(adl['omega_1_refined_error_ratio']) < 0.02
    assert by_key[('bang_bang', 1.0)]['omega_1_estimate_error_ratio'] is None


def test_without_a_bang_bang_run_the_percentage_is_left_empty(bags):
    rows = compare.table_rows([compare.load_run(bags[('adl', 1.0)][1])])
    assert rows[0]['max_pct_of_bang_bang'] is None
    assert '| - |' in compare.markdown_table(rows)


def test_files_and_figures(compared):
    rows, out = compared
    assert json.loads((out / 'table2.json').read_text()) == json.loads(json.dumps(rows))
    with open(out / 'table2.csv') as stream:
        table = list(csv.DictReader(stream))
    assert len(table) == len(rows)
    assert float(table[0]['max_root_moment_n_m']) == rows[0]['max_root_moment_n_m']
    md = (out / 'table2.md').read_text()
    assert md.startswith('| run | EI x | seed | max [N m] | max %BB |')
    assert 'worst over seeds' in md  # two EI scales: the worst-case tables too
    for name in ('runs.png', 'spectrum.png', 'sweep.png'):
        data = (out / name).read_bytes()
        assert data[:8] == b'\x89PNG\r\n\x1a\n' and len(data) > 20_000, name


def test_graph_round_trip_equals_the_live_run(tmp_path):
    """bringup (lockstep) -> MCAP -> compare gives the live JSON's metrics (~30 s)."""
    pytest.importorskip('rclpy')
    from adl_slew.graph.bringup import ros_environment

    path = tmp_path / 'graph.mcap'
    done = subprocess.run([sys.executable, '-m', 'adl_slew.graph.bringup', '--controller', 'adl',
                           '--mode', 'lockstep', '--record', str(path), '--json'],
                          env=ros_environment(domain_id=DOMAIN_ID), capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    live = json.loads(done.stdout.strip().splitlines()[-1])
    script = f"""
import json, sys
from adl_slew.tools import compare
from adl_slew.recording import offline
rows = compare.table_rows([compare.load_run({str(path)!r})])
est = offline.estimate_recording({str(path)!r})
print(json.dumps({{'row': rows[0], 'est': est, 'rclpy': 'rclpy' in sys.modules}}))
"""
    out = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.splitlines()[-1])
    assert got['rclpy'] is False
    for key, value in live.items():
        if key != 'wall_time_s':
            assert got['row'][key] == value, key
    windows = got['est']['windows']
    assert windows and all(w['equal_to_live'] for w in windows)
    assert windows[0]['omega_1_rad_s'] == live['omega_1_estimate_rad_s']


def test_runs_of_one_label_on_one_plant_and_seed_are_told_apart(bags, tmp_path):
    _, path = bags[('adl', 1.0)]
    twin = tmp_path / 'adl_again.mcap'
    twin.write_bytes(path.read_bytes())
    runs = compare.distinct_labels([compare.load_run(p) for p in (path, twin,
                                                                  bags[('adl', 1.3)][1])])
    labels = [r.label for r in runs]
    assert labels[0] != labels[1] and path.stem in labels[0] and 'adl_again' in labels[1]
    assert labels[2] == 'adl'  # another plant: the same label is the same set-up


def test_a_directory_is_shown_in_the_papers_order(compared):
    rows, _ = compared
    order = [(r['run'], round(r['ei_scale'], 6)) for r in rows]
    # Files are named adl_*, bang_bang_*, dl_*: the table puts bang-bang first, ADL last.
    assert order == [('bang_bang', 1.0), ('bang_bang', 1.3), ('dl', 1.0), ('adl', 1.0),
                     ('adl', 1.3)]
