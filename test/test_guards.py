"""Fault injection, input guards, the limit monitor and the output path check: the ROS-free
pieces (adl_slew.core.injection, adl_slew.core.guards, adl_slew.recording.outputs)."""
import math
import shutil
from unittest import mock

import numpy as np
import pytest

from adl_slew.core.injection import DROP, FROZEN, KEEP, NAN, SPIKE, FaultInjector, FaultParams
from adl_slew.core.guards import SampleGuard, StreamTracker, interpolate
from adl_slew.recording.outputs import check_output_path


# ----------------------------------------------------------------------------- injector
def test_injector_is_seeded_and_hits_the_rates():
    params = FaultParams(drop_ratio=0.05, nan_ratio=0.02, spike_ratio=0.03, spike_n_m=0.1,
                         seed=7)
    runs = []
    for _ in range(2):
        inj = FaultInjector(params, 1e-3)
        runs.append([inj.sample(0.0) for _ in range(20000)])
    assert runs[0] == [r for r in runs[1]] or all(
        a[0] == b[0] and (a[1] == b[1] or (math.isnan(a[1]) and math.isnan(b[1])))
        for a, b in zip(*runs))
    kinds = [k for k, _ in runs[0]]
    n = len(kinds)
    for kind, rate in ((DROP, 0.05), (NAN, 0.02), (SPIKE, 0.03)):
        share = kinds.count(kind) / n
        assert abs(share - rate) < 4 * math.sqrt(rate / n), (kind, share)
    spikes = [v for k, v in runs[0] if k == SPIKE]
    assert set(np.round(np.abs(spikes), 12)) == {0.1}
    assert all(math.isnan(v) for k, v in runs[0] if k == NAN)
    assert all(v == 0.0 for k, v in runs[0] if k == KEEP)


def test_injector_noise_and_freeze():
    inj = FaultInjector(FaultParams(noise_n_m=0.01, freeze_start_s=0.1,
                                    freeze_duration_s=0.05, seed=1), 1e-3)
    out = [inj.sample(float(k)) for k in range(300)]
    frozen = [k for k, (kind, _) in enumerate(out) if kind == FROZEN]
    assert frozen == list(range(100, 150))
    assert {v for kind, v in out if kind == FROZEN} == {out[100][1]}
    noise = np.array([v - k for k, (kind, v) in enumerate(out) if kind == KEEP])
    assert 0.007 < noise.std() < 0.013


@pytest.mark.parametrize('field, value', [('drop_ratio', -0.1), ('nan_ratio', 1.5),
                                          ('spike_n_m', -1.0), ('freeze_start_s', -2.0)])
def test_fault_params_refuse_bad_values(field, value):
    with pytest.raises(ValueError, match=f'fault_{field} = '):
        FaultParams(**{field: value})
    with pytest.raises(ValueError, match='allowed range'):
        FaultParams(drop_ratio=0.6, nan_ratio=0.6)


# ----------------------------------------------------------------------------- guard
def test_guard_rejects_non_finite_and_spikes_and_holds():
    guard = SampleGuard([None, 0.005], max_rejects=3)
    assert guard.check((1.0, 0.0)) == ((1.0, 0.0), None)
    assert guard.check((1.1, 0.001)) == ((1.1, 0.001), None)
    assert guard.check((math.nan, 0.001)) == ((1.1, 0.001), 'non_finite')
    assert guard.check((1.2, math.inf)) == ((1.1, 0.001), 'non_finite')
    assert guard.check((1.2, 0.05)) == ((1.1, 0.001), 'spike')
    assert guard.check((1.2, 0.002)) == ((1.2, 0.002), None)
    assert guard.counts == {'non_finite': 2, 'spike': 1}
    # A real step: after max_rejects spikes in a row the new level is taken.
    outs = [guard.check((1.2, 0.02))[1] for _ in range(5)]
    assert outs == ['spike', 'spike', 'spike', None, None]


# ----------------------------------------------------------------------------- tracker
def test_tracker_gaps_older_stale_and_rate():
    tr = StreamTracker(1000.0, max_age_s=0.1)
    ms = 1_000_000
    assert tr.accept(0, 0) == 0
    assert tr.accept(ms, ms) == 0
    assert tr.accept(4 * ms, 4 * ms) == 2      # two lost
    assert tr.accept(4 * ms, 4 * ms) is None   # repeated
    assert tr.accept(3 * ms, 5 * ms) is None   # older (e.g. after a clock jump back)
    assert tr.accept(5 * ms, 500 * ms) is None  # stale
    assert tr.accept(5 * ms + 3 * ms // 10, 6 * ms) == 0  # 1.3 periods: wrong rate
    assert tr.counts == {'older': 2, 'gaps': 1, 'missing': 2, 'stale': 1, 'rate_mismatch': 1}
    fast = StreamTracker(1000.0)
    fast.accept(0)
    assert fast.accept(ms // 2) is None and fast.counts['rate_mismatch'] == 1


def test_interpolate():
    assert interpolate((0.0, 10.0), (3.0, 40.0), 2) == [(1.0, 20.0), (2.0, 30.0)]
    assert interpolate((0.0,), (1.0,), 0) == []


# ----------------------------------------------------------------------------- output path
def test_output_path_checks(tmp_path):
    assert check_output_path(tmp_path / 'a.mcap') == (tmp_path / 'a.mcap').resolve()
    assert not list(tmp_path.iterdir())  # the probe is gone
    with pytest.raises(ValueError, match='does not exist'):
        check_output_path(tmp_path / 'nope' / 'a.mcap')
    with pytest.raises(ValueError, match='is a directory'):
        check_output_path(tmp_path)
    with pytest.raises(ValueError, match='cannot be written|not writable'):
        check_output_path('/proc/adl_slew_test.mcap')
    full = shutil._ntuple_diskusage(total=100, used=100, free=0)
    with mock.patch('adl_slew.recording.outputs.shutil.disk_usage', return_value=full):
        with pytest.raises(ValueError, match='0 bytes free.*1000 needed'):
            check_output_path(tmp_path / 'a.mcap', 1000)


def test_limit_monitor_flags_a_mean_above_the_level_the_same_in_any_chunking():
    from adl_slew.core.guards import LimitMonitor

    rng = np.random.default_rng(4)
    noise = 0.001
    x = 0.9 * np.sin(np.linspace(0.0, 6.0, 3000)) + rng.normal(0.0, noise, 3000)
    x[2000:2010] = 1.2  # ten samples 20 % over the allowable level of 1
    whole = LimitMonitor(1.0, noise)
    assert whole.observe(x)
    assert whole.exceeded_at == 2004  # the first window of five samples all at 1.2
    assert whole.peak_ratio == pytest.approx(1.2)
    pieces = LimitMonitor(1.0, noise)
    found = [pieces.observe(x[i:i + 7]) for i in range(0, x.size, 7)]
    assert sum(found) == 1 and pieces.exceeded_at == whole.exceeded_at
    assert pieces.peak_ratio == whole.peak_ratio
    single = LimitMonitor(1.0, noise)  # sample by sample, as in the controller node
    found = [single.observe(x[i:i + 1]) for i in range(x.size)]
    assert sum(found) == 1 and found[2004] and single.exceeded_at == whole.exceeded_at
    assert single.peak_ratio == whole.peak_ratio
    # Noise alone, just under the level, does not flag (the margin: 4 sigma of the mean of
    # five), though single samples go over it.
    calm = LimitMonitor(1.0, noise)
    near = 0.998 + rng.normal(0.0, noise, 20000)
    assert near.max() > 1.0
    assert not calm.observe(near) and not calm.exceeded
    with pytest.raises(ValueError, match='allowable_n_m'):
        LimitMonitor(0.0, noise)


def test_runs_over_the_limit_are_flagged_offline():
    from adl_slew.core.params import load_config
    from adl_slew.core.simulate import simulate

    cfg = load_config()
    assert 'limit_exceeded' in simulate(cfg, 'bang_bang').status.flags
    assert 'limit_exceeded' not in simulate(cfg, 'adl').status.flags
