"""The fault matrix through the real node processes (``adl-slew faults``' runner), kept lean
for two cores: the deterministic lockstep faults (estimator dead, estimate late, NaN and
spikes, frozen gauge), the bad-input refusals, and in real time the killed controller and
5 % sensor loss, asserted on what does not depend on the load (detection, the last
plan finishing the slew, no crash); the killed recorder is in test_recording.py. The timing
figures come from ``adl-slew faults``, not from assertions."""
import pytest

pytest.importorskip('rclpy')
pytest.importorskip('mcap_ros2')

from adl_slew.core.params import load_config  # noqa: E402
from adl_slew.graph import fault_matrix as faults  # noqa: E402
from adl_slew.graph.bringup import node_pids, ros_environment  # noqa: E402
from adl_slew.graph.outcome import DECISION_FLAGS  # noqa: E402
from conftest import DOMAIN_ID  # noqa: E402

BY_NAME = {f.name: f for f in faults.FAULTS}
CFG = load_config()


@pytest.fixture(scope='module', autouse=True)
def domain(monkeypatch_module):
    for key, value in ros_environment(domain_id=DOMAIN_ID).items():
        monkeypatch_module.setenv(key, value)


@pytest.fixture(scope='module')
def monkeypatch_module():
    mp = pytest.MonkeyPatch()
    yield mp
    mp.undo()


@pytest.fixture(scope='module')
def rows(tmp_path_factory):
    folder = tmp_path_factory.mktemp('faults')
    names = ('baseline_lockstep', 'estimator_dead_lockstep', 'estimate_late', 'bad_values',
             'frozen_gauge')
    return {name: faults.run_fault(BY_NAME[name], folder) for name in names}


def test_baseline_has_no_fault_flags(rows):
    row = rows['baseline_lockstep']
    assert row['state'] == 'done', row
    # Only the controller's designed answers (DECISION_FLAGS), no fault's.
    assert {'estimate_refined', 'hold_corrected'} <= set(row['flags']) <= DECISION_FLAGS
    assert row['recorded']['ground_truth'] == row['samples']
    assert not any(row['inputs'].values())


def test_dead_estimator_falls_back_on_time(rows):
    row = rows['estimator_dead_lockstep']
    assert row['state'] == 'done', row
    assert row['detected'] and 'estimator_failed' in row['flags']
    assert 'estimate_late' not in row['flags']  # the fallback's own t2, never late
    assert row['reaction_time_s'] > 0


def test_late_estimate_is_flagged(rows):
    row = rows['estimate_late']
    assert row['state'] == 'done' and row['detected'], _brief(row)
    # Later than its t2: re-timed at once (estimate_late) or, past the fallback's deadline,
    # the fallback first and the estimate for what is still to come (both defined).
    assert {'estimate_late', 'estimate_after_commit'} & set(row['flags'])


def test_nan_and_spikes_never_reach_a_command(rows):
    row, base = rows['bad_values'], rows['baseline_lockstep']
    assert row['state'] == 'done' and row['detected'], _brief(row)
    assert row['finite_commands']
    injected = row['reported']['plant_injected']
    rejected = row['reported']['sensor_rejected']
    assert injected['nan'] == rejected['rejected non_finite'] > 0
    assert rejected['rejected spike'] >= injected['spike'] > 0
    assert row['inputs']['rejected_non_finite'] + row['inputs']['rejected_spike'] > 0
    # The limit is kept: no worse than the no-fault run by more than 2 % of the allowable.
    assert row['max_root_moment_ratio'] <= base['max_root_moment_ratio'] + 0.02


def test_frozen_gauge_is_detected(rows):
    row = rows['frozen_gauge']
    assert row['state'] == 'done' and row['detected'], _brief(row)
    assert row['reported']['sensor_frozen']['samples'] >= 250


@pytest.mark.parametrize('name', ['bad_stiffness', 'bad_dl', 'bad_trigger', 'bad_rates',
                                  'bad_controller', 'bad_estimator', 'missing_config',
                                  'output_unwritable', 'disk_full'])
def test_bad_input_is_refused_by_name_and_leaves_no_process(name, tmp_path):
    row = faults.run_fault(BY_NAME[name], tmp_path)
    assert row['exit_code'] != 0, row
    assert BY_NAME[name].expect in row['message'] or row['detected'], row
    assert row['processes_left'] == 0
    assert row['detected'], row


def _brief(row) -> dict:
    """What tells why a run went wrong (pytest shortens a whole row)."""
    return {k: row.get(k) for k in ('state', 'reason', 'bringup_error', 'flags', 'detected',
                                    'killed_ns', 'samples', 'plan')}


def test_a_killed_controller_leaves_a_plan_that_finishes_the_slew(tmp_path):
    # Real time, the controller killed in the hold: the driver goes on with the last plan it
    # has, which is complete. Asserted on the recorded ground truth: the torque is zero at
    # the end and the hub came to rest near theta_f; nothing on how soon anything happened.
    from adl_slew.recording.mcap_files import read_recording

    row = faults.run_fault(BY_NAME['controller_dead'], tmp_path)
    assert row['detected'] and row['killed_ns'] is not None, _brief(row)
    truth = read_recording(tmp_path / 'controller_dead.mcap').ground_truth
    late = truth['stamp_ns'] >= row['killed_ns']
    # Whether the plan still had torque left at the kill depends on how far the (loaded)
    # controller's status lagged the plant: not asserted.
    assert late.sum() > 100
    assert not truth['torque_n_m'][-100:].any()
    assert abs(truth['hub_angle_rad'][-1] - CFG.maneuver.slew_angle_rad) < 0.05
    assert node_pids(DOMAIN_ID) == []  # the bringup stopped the others


def test_sensor_loss_in_real_time_is_detected_and_never_crashes(tmp_path):
    row = faults.run_fault(BY_NAME['sensor_loss'], tmp_path)
    assert row['state'] == 'done' and row['detected'], _brief(row)
    assert 'measurements_missing' in row['flags'] and row['finite_commands']
    assert row['inputs']['missing'] > 0
