"""Fault injection, input guards, the limit monitor and the output path check: the ROS-free
pieces (adl_slew.core.injection, adl_slew.core.guards, adl_slew.recording.outputs)."""
import dataclasses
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


def _crest(peak, seed, noise=0.0316, n=400, dt=1e-3, omega=7.27):
    """One first-mode crest of ``peak`` (the slow peak an ADL run meets: 7.27 rad/s, +-0.2 s
    around it) with gauge noise (Table 1's: 3.2 % of the allowable moment a sample)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    return peak * np.cos(omega * (t - n * dt / 2)) + rng.normal(0.0, noise, n)


def test_limit_monitor_long_mean_flags_slow_crests_the_short_one_misses():
    from adl_slew.core.guards import LimitMonitor

    def flagged(peak, **kwargs):
        return sum(LimitMonitor(1.0, 0.0316, **kwargs).observe(_crest(peak, seed))
                   for seed in range(200))

    # Measured with these seeds: short mean only 0.32, both means 0.97 at 1.03 x.
    assert flagged(1.03, long_window=0) <= 100 and flagged(1.03) >= 180
    assert flagged(1.05) == 200
    # No false alarm at or below the level.
    assert flagged(1.0) == 0 and flagged(0.99) == 0
    with pytest.raises(ValueError, match='long_window'):
        LimitMonitor(1.0, 0.0316, long_window=-1)
    with pytest.raises(ValueError, match='window'):
        LimitMonitor(1.0, 0.0316, window=0)


def test_limit_monitor_long_mean_is_the_same_in_any_chunking():
    from adl_slew.core.guards import LimitMonitor

    x = np.concatenate([_crest(0.9, 1), _crest(1.03, 2), _crest(0.95, 3)])
    whole = LimitMonitor(1.0, 0.0316)
    assert whole.long_threshold_n_m == pytest.approx(1.0 + 4 * 0.0316 / 41 ** 0.5)
    assert whole.observe(x) and 400 + 100 < whole.exceeded_at < 800 - 100  # on the crest
    assert whole.peak_ratio < whole.threshold_n_m  # found by the long mean only
    assert whole.long_peak_ratio > whole.long_threshold_n_m
    for size in (1, 7, 40, 41, 42, 400):  # 1: the controller node, sample by sample
        pieces = LimitMonitor(1.0, 0.0316)
        found = [pieces.observe(x[i:i + size]) for i in range(0, x.size, size)]
        assert sum(found) == 1 and pieces.exceeded_at == whole.exceeded_at, size
        assert pieces.long_peak_ratio == whole.long_peak_ratio, size
        assert pieces.peak_ratio == whole.peak_ratio, size


def test_runs_over_the_limit_are_flagged_offline():
    from adl_slew.core.params import load_config
    from adl_slew.core.simulate import simulate

    cfg = load_config()
    # Bang-bang (3.2 x) carries limit_exceeded only: an exceeded limit says more.
    assert {'limit_exceeded', 'limit_unverified'} & set(
        simulate(cfg, 'bang_bang').status.flags) == {'limit_exceeded'}
    # The nominal ADL run (0.94 x) neither.
    nominal = simulate(cfg, 'adl')
    assert nominal.metrics.max_root_moment_ratio < 0.95
    assert not {'limit_exceeded', 'limit_unverified'} & set(nominal.status.flags)
    # Hub inertia x 0.8 (gain +21 %): our ADL's worst runs go 3-4 % over the allowable
    # level, where the mean of five is no proof but the mean of 41 is.
    plant = cfg.plant.with_changes(hub_inertia_scale=0.8)
    runs = [simulate(cfg, 'adl', plant=plant, seed=seed) for seed in (13, 15, 19)]
    assert max(r.metrics.max_root_moment_ratio for r in runs) > 1.03
    for r in runs:
        assert r.metrics.max_root_moment_ratio <= 1.03 or 'limit_exceeded' in r.status.flags
    # Seed 2 goes 0.9 % over, within the gauge noise: not silently (limit_unverified).
    slight = simulate(cfg, 'adl', plant=plant, seed=2)
    assert 1.0 < slight.metrics.max_root_moment_ratio < 1.02
    assert {'limit_exceeded', 'limit_unverified'} & set(slight.status.flags) == {
        'limit_unverified'}


def _monitor(**kwargs):
    """A limit monitor of allowable 1 with Table 1's noise and crest ratio (7.27 rad/s, 1 kHz)."""
    from adl_slew.core.guards import LimitMonitor

    return LimitMonitor(1.0, 0.0316, **dict(dict(omega_rad_s=7.27, dt_s=1e-3), **kwargs))


def test_limit_monitor_unverified_level_of_table_1():
    from adl_slew.core.guards import LimitMonitor, mean_crest_ratio
    from adl_slew.core.maneuver import ManeuverSession, noise_std_n_m
    from adl_slew.core.params import load_config
    from adl_slew.core.plant import modal_model

    cfg = load_config()
    omega = float(modal_model(cfg.plant).flexible_omega_rad_s[0])
    assert omega == pytest.approx(7.27, abs=0.01)
    # The crest ratio is the mean of 41 samples of a cosine centred on its crest.
    crest = np.mean(np.cos(omega * cfg.maneuver.dt_s * np.arange(-20, 21)))
    monitor = ManeuverSession(cfg, 'adl').limit
    assert monitor.crest_ratio == pytest.approx(crest, rel=1e-12)
    allowable = cfg.controller.allowable_root_moment_n_m
    sigma_long = noise_std_n_m(cfg) / math.sqrt(41)
    assert monitor.unverified_threshold_n_m == pytest.approx(
        allowable * crest - 2.0 * sigma_long, rel=1e-12)
    assert monitor.unverified_threshold_n_m / allowable == pytest.approx(0.9864, abs=1e-4)
    # Below the level of limit_exceeded, whose numbers are unchanged.
    assert monitor.long_threshold_n_m / allowable == pytest.approx(1.0197, abs=1e-4)
    # Without a mode the ratio is 1; a window of a period or more sees no crest.
    assert LimitMonitor(1.0, 0.0316).unverified_threshold_n_m == pytest.approx(
        1.0 - 2.0 * 0.0316 / math.sqrt(41))
    assert mean_crest_ratio(41, 2 * math.pi / 0.041, 1e-3) == 0.0
    assert mean_crest_ratio(1, 7.27, 1e-3) == 1.0
    assert _monitor(long_window=0).unverified_threshold_n_m == math.inf


def test_limit_monitor_unverified_within_the_noise_of_the_level():
    def flags(peak):
        out = []
        for seed in range(200):
            monitor = _monitor()
            monitor.observe(_crest(peak, seed))
            out.append((monitor.exceeded, monitor.unverified))
        return out

    # Measured with these seeds: 1.005 x is limit_unverified in 200 runs, limit_exceeded in
    # none; a crest at the level is flagged (either) in 199 (>= 97.7 % by design).
    assert flags(1.005) == [(False, True)] * 200
    assert sum(exceeded or unverified for exceeded, unverified in flags(1.0)) >= 196
    assert flags(0.94) == [(False, False)] * 200  # ADL's nominal peak: 10 sigma below
    # A larger margin lowers the level.
    monitor = _monitor(verify_sigmas=4.0)
    assert monitor.unverified_threshold_n_m == pytest.approx(
        _monitor().unverified_threshold_n_m - 2.0 * 0.0316 / math.sqrt(41))


@pytest.mark.parametrize('kwargs, name', [
    ({'verify_sigmas': -1.0}, 'verify_sigmas'), ({'verify_sigmas': math.nan}, 'verify_sigmas'),
    ({'omega_rad_s': 0.0}, 'omega_rad_s'), ({'omega_rad_s': -7.27}, 'omega_rad_s'),
    ({'dt_s': None}, 'dt_s'), ({'dt_s': 0.0}, 'dt_s'), ({'dt_s': '1e-3'}, 'dt_s')])
def test_limit_monitor_refuses_bad_unverified_arguments(kwargs, name):
    with pytest.raises(ValueError, match=f'^{name} = .*allowed range'):
        _monitor(**kwargs)


def test_limit_monitor_unverified_is_the_same_in_any_chunking():
    # A crest within the noise of the level between two well within it.
    x = np.concatenate([_crest(0.9, 1), _crest(1.005, 2), _crest(0.95, 3)])
    whole = _monitor()
    assert not whole.observe(x) and not whole.exceeded
    assert whole.unverified and 400 + 100 < whole.unverified_at < 800 - 100  # on the crest
    # The first window of 41 above the level ends at unverified_at, and only there.
    sums = np.concatenate([[0.0], np.cumsum(x)])
    mean = np.abs(sums[41:] - sums[:-41]) / 41
    assert np.flatnonzero(mean > whole.unverified_threshold_n_m)[0] + 40 == whole.unverified_at
    for size in (1, 7, 40, 41, 42, 400):  # 1: the controller node, sample by sample
        pieces = _monitor()
        for i in range(0, x.size, size):
            pieces.observe(x[i:i + size])
            # Noted at the very sample, in any chunking.
            assert pieces.unverified == (i + size > whole.unverified_at), (size, i)
        assert pieces.unverified_at == whole.unverified_at, size
        assert pieces.long_peak_ratio == whole.long_peak_ratio, size
    # The node's feed from the first sample on (the tail not full yet: the chunked path).
    single = _monitor()
    for value in x:
        single.observe(np.array([value]))
    assert single.unverified_at == whole.unverified_at and not single.exceeded


# ----------------------------------------------------------------------------- residual
def _residual_signal(seed, amplitudes=(0.03, 0.01, 0.005), scales=(0.9, 1.1, 1.05), n=2000):
    """Three modes at ``scales`` x Table 1's (7.27, 42.75, 119.6 rad/s), allowable 1, with
    Table 1's gauge noise (3.16 % a sample) and a static offset."""
    t = np.arange(n) * 1e-3
    rng = np.random.default_rng(seed)
    x = 0.002 + rng.normal(0.0, 0.0316, n)
    for a, s, w, phase in zip(amplitudes, scales, (7.27, 42.75, 119.6), (0.3, 1.2, 2.0)):
        x += a * np.cos(s * w * t + phase)
    return x


def _residual_monitor(tolerance=0.05, window=3000):
    from adl_slew.core.guards import ResidualMonitor

    return ResidualMonitor(1.0, tolerance, (7.27, 42.75, 119.6), 1e-3, window)


def test_residual_monitor_reads_each_mode_at_its_own_frequency():
    from adl_slew.core.guards import RESIDUAL_FIT_S

    x = _residual_signal(4)
    check = _residual_monitor()
    check.observe(x)
    assert check.samples == int(RESIDUAL_FIT_S * 1e3) and check.complete
    a1, a2, a3 = check.amplitudes_n_m
    # Off the model's frequencies by 5-10 %, noise 0.1 % an amplitude: within 0.3 %.
    assert abs(a1 - 0.03) < 0.003 and abs(a2 - 0.01) < 0.003 and abs(a3 - 0.005) < 0.003
    assert abs(check.residual_ratio - 0.045) < 0.005
    assert not check.exceeded
    tight = _residual_monitor(tolerance=0.04)
    tight.observe(x)
    assert tight.exceeded
    # Noise alone: the three bands read under 1 % together.
    quiet = _residual_monitor()
    quiet.observe(_residual_signal(5, amplitudes=(0.0, 0.0, 0.0)))
    assert quiet.residual_ratio < 0.01


def test_residual_monitor_is_the_same_in_any_chunking_and_waits_for_its_stretch():
    # Longer than the stretch: the samples past it are left out, in every chunking.
    x = _residual_signal(6, amplitudes=(0.06, 0.0, 0.0), n=2600)
    x[2000:] += 1.0
    whole = _residual_monitor()
    whole.observe(x[:1999])
    assert not whole.complete and whole.residual_ratio is None and not whole.exceeded
    whole.observe(x[1999:])
    pieces = _residual_monitor()
    for k in range(0, x.size, 37):
        pieces.observe(x[k:k + 37])
    assert pieces.amplitudes_n_m == whole.amplitudes_n_m and whole.exceeded
    assert abs(whole.residual_ratio - 0.06) < 0.01
    # A residual window shorter than the stretch: judged over all of it.
    short = _residual_monitor(window=500)
    short.observe(x)
    assert short.samples == 500 and short.complete and short.exceeded


def test_residual_monitor_fails_closed_on_a_non_finite_sample():
    x = _residual_signal(7, amplitudes=(0.0, 0.0, 0.0))
    x[10] = math.nan
    check = _residual_monitor()
    check.observe(x)
    assert check.exceeded


@pytest.mark.parametrize('kwargs, name', [
    (dict(tolerance_ratio=0.0), 'tolerance_ratio'),
    (dict(tolerance_ratio=11.0), 'tolerance_ratio'),
    (dict(dt_s=0.0), 'dt_s'), (dict(window=-1), 'window'),
    (dict(omega_rad_s=(7.27, -1.0)), 'omega_rad_s'), (dict(allowable_n_m=0.0), 'allowable_n_m')])
def test_residual_monitor_refuses_bad_arguments(kwargs, name):
    from adl_slew.core.guards import ResidualMonitor

    args = dict(allowable_n_m=1.0, tolerance_ratio=0.05, omega_rad_s=(7.27,), dt_s=1e-3,
                window=3000)
    with pytest.raises(ValueError, match=name):
        ResidualMonitor(**dict(args, **kwargs))


def test_residual_over_the_tolerance_is_flagged_offline():
    from adl_slew.core.params import load_config
    from adl_slew.core.simulate import simulate

    cfg = load_config()
    assert cfg.controller.residual_tolerance_ratio == 0.05
    nominal = simulate(cfg, 'adl')
    assert nominal.metrics.residual_ratio < 0.03
    assert 'residual_exceeded' not in nominal.status.flags
    # 2 % damping: our ADL's residual is ~9 % (README, "Plants that are not the model"),
    # the same flags sample by sample as in chunks.
    damped = cfg.plant.with_changes(damping_ratio=0.02)
    chunked = simulate(cfg, 'adl', plant=damped)
    assert chunked.metrics.residual_ratio > 0.08
    assert 'residual_exceeded' in chunked.status.flags
    assert simulate(cfg, 'adl', plant=damped, max_chunk_samples=1).status.flags == (
        chunked.status.flags)
    # ZV on the model leaves 5.8 %; with a tolerance of 7 % it passes.
    assert 'residual_exceeded' in simulate(cfg, 'zv').status.flags
    loose = dataclasses.replace(cfg, controller=dataclasses.replace(
        cfg.controller, residual_tolerance_ratio=0.07))
    assert 'residual_exceeded' not in simulate(loose, 'zv').status.flags


def test_tracker_refuses_the_future_and_jumps_and_restarts_after_long_gaps():
    ms = 1_000_000
    now = 1_800_000_000 * 1000 * ms  # a wall clock, ~2027
    tr = StreamTracker(1000.0, max_future_s=0.5, max_gap_s=0.1)
    assert tr.max_gap_samples == 100
    assert tr.accept(now, now) == 0
    assert tr.accept(now + 1000 * ms, now) is None     # 1 s ahead: refused, not a new last
    assert tr.accept(now + ms, now + ms) == 0          # so the real stream goes on
    assert tr.accept(now + 101 * ms, now + 101 * ms) == 99   # 99 lost: may be filled
    assert not tr.long_gap(99) and not tr.long_gap(100) and tr.long_gap(101)
    # One sample far from the stream (within the future limit): held back, moves nothing.
    assert tr.accept(now + 400 * ms, now + 102 * ms) is None
    assert tr.accept(now + 102 * ms, now + 102 * ms) == 0
    # An outage of 101 samples: the first one after it is held, the next one restarts.
    assert tr.accept(now + 204 * ms, now + 204 * ms) is None
    missing = tr.accept(now + 206 * ms, now + 206 * ms)
    assert missing == 103 and tr.long_gap(missing)
    assert tr.accept(now + 207 * ms, now + 207 * ms) == 0
    # A stream restarted far back (a restarted simulator): the same, backwards.
    assert tr.accept(now, now + 208 * ms) is None
    assert tr.long_gap(tr.accept(now + ms, now + 208 * ms))
    assert tr.accept(now + 2 * ms, now + 208 * ms) == 0
    assert tr.counts == {'older': 0, 'gaps': 1, 'missing': 99, 'stale': 0,
                         'rate_mismatch': 0, 'future': 1, 'jumps': 3, 'long_gaps': 2}
    assert tr.max_lead_ns == 298 * ms and tr.clock_offset_ns is None


@pytest.mark.parametrize('first_ns', [0, -2 ** 31 * 10 ** 9, 2 ** 31 * 10 ** 9 - 1])
def test_tracker_a_stamp_decades_away_costs_nothing_and_is_told(first_ns):
    """A first stamp 0, negative or at the end of the stamp range: the real stream restarts
    after it with a long gap (which no caller fills); the offset from the receiver's clock
    is noted."""
    ms = 1_000_000
    now = 1_800_000_000 * 1000 * ms
    tr = StreamTracker(1000.0, max_gap_s=0.1)
    assert tr.accept(first_ns, now) == 0
    assert tr.clock_offset_ns == first_ns - now
    assert tr.accept(now, now) is None
    missing = tr.accept(now + ms, now + ms)
    assert tr.long_gap(missing) and tr.counts['long_gaps'] == 1
    assert tr.counts['missing'] == 0 and tr.counts['jumps'] == 1
    assert tr.accept(now + 2 * ms, now + 2 * ms) == 0
    with pytest.raises(ValueError, match='max_gap_s'):
        StreamTracker(1000.0, max_gap_s=-1.0)
