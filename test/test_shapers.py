"""Tests of the input shapers and their grid application against analytic truths."""
import dataclasses
import itertools
import math

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from adl_slew.core.shapers import (SHAPERS, OnlineShaper, Shaper, convolve_on_grid, ei, identity,
                                   residual_vibration, sampled_kernel, shaper_delays_samples, zv,
                                   zvd)

DT_S = 1e-3
OMEGA_RAD_S = 7.3  # its half period, 0.43034 s, is not a whole number of 1 ms samples
VTOL = 0.05


def ei_zero_ratios(vtol_ratio: float) -> tuple[float, float]:
    """omega / omega_0 where the undamped EI has V = 0: cos(pi r) = -(1 - V) / (1 + V)."""
    r = math.acos(-(1.0 - vtol_ratio) / (1.0 + vtol_ratio)) / math.pi
    return r, 2.0 - r


def designs(omega_rad_s: float = OMEGA_RAD_S, zeta: float = 0.0) -> dict[str, Shaper]:
    return {name: design(omega_rad_s, zeta) for name, design in SHAPERS.items()}


def as_shaper(kernel: np.ndarray, dt_s: float) -> Shaper:
    """The sampled kernel seen as impulses at whole samples, which is what the held command is."""
    return Shaper(tuple(kernel), tuple(np.arange(kernel.size) * dt_s))


def step_residual(command: np.ndarray, omega_rad_s: float, dt_s: float) -> float:
    """Residual amplitude of x'' + w^2 x = w^2 u, from rest, u held over each sample (exact ZOH).

    With u constant the deviation x - u oscillates freely, which gives the exact step; the
    residual is measured about the last input, which must be the settled value.
    """
    c, s = math.cos(omega_rad_s * dt_s), math.sin(omega_rad_s * dt_s)
    x = v = 0.0
    for u in command:
        x, v = u + c * (x - u) + s / omega_rad_s * v, -omega_rad_s * s * (x - u) + c * v
    return math.hypot(x - command[-1], v / omega_rad_s)


# --- designs -------------------------------------------------------------------------------

@pytest.mark.parametrize('zeta', [0.0, 0.01, 0.05, 0.2])
@pytest.mark.parametrize('name', sorted(SHAPERS))
def test_amplitudes_sum_to_one_and_times_start_at_zero(name, zeta):
    shaper = SHAPERS[name](OMEGA_RAD_S, zeta)
    assert math.fsum(shaper.amplitudes) == pytest.approx(1.0, abs=1e-15)  # eq (4)
    assert all(a > 0.0 for a in shaper.amplitudes)
    assert shaper.times_s[0] == 0.0
    assert list(shaper.times_s) == sorted(shaper.times_s)


def test_identity_is_a_single_unit_impulse():
    assert identity() == Shaper((1.0,), (0.0,))
    assert identity().duration_s == 0.0


def test_known_undamped_zv_and_zvd():
    period_s = 2.0 * math.pi / OMEGA_RAD_S
    shaper = zv(OMEGA_RAD_S)
    assert shaper.amplitudes == pytest.approx((0.5, 0.5), abs=1e-15)
    assert shaper.times_s == pytest.approx((0.0, period_s / 2.0), rel=1e-15)
    shaper = zvd(OMEGA_RAD_S)
    assert shaper.amplitudes == pytest.approx((0.25, 0.5, 0.25), abs=1e-15)
    assert shaper.times_s == pytest.approx((0.0, period_s / 2.0, period_s), rel=1e-15)
    assert shaper.duration_s == pytest.approx(period_s, rel=1e-15)


def test_known_damped_zv_and_zvd():
    zeta = 0.05
    omega_d = OMEGA_RAD_S * math.sqrt(1.0 - zeta ** 2)
    k = math.exp(-zeta * math.pi / math.sqrt(1.0 - zeta ** 2))
    shaper = zv(OMEGA_RAD_S, zeta)
    assert shaper.times_s == pytest.approx((0.0, math.pi / omega_d), rel=1e-15)
    assert shaper.amplitudes[1] / shaper.amplitudes[0] == pytest.approx(k, rel=1e-14)
    shaper = zvd(OMEGA_RAD_S, zeta)
    assert shaper.times_s == pytest.approx((0.0, math.pi / omega_d, 2.0 * math.pi / omega_d),
                                           rel=1e-15)
    a1, a2, a3 = shaper.amplitudes
    assert (a2 / a1, a3 / a1) == pytest.approx((2.0 * k, k * k), rel=1e-14)


def test_undamped_ei_closed_form():
    shaper = ei(OMEGA_RAD_S, vtol_ratio=VTOL)
    assert shaper.amplitudes == pytest.approx((0.2625, 0.475, 0.2625), abs=1e-15)
    assert shaper.times_s == pytest.approx(zvd(OMEGA_RAD_S).times_s, rel=1e-15)
    assert ei(OMEGA_RAD_S, vtol_ratio=0.0) == zvd(OMEGA_RAD_S)


def test_shaper_is_frozen_and_stores_tuples_of_float():
    shaper = Shaper(np.array([0.5, 0.5]), [0, 1])
    assert shaper.amplitudes == (0.5, 0.5) and shaper.times_s == (0.0, 1.0)
    assert all(type(t) is float for t in shaper.times_s)
    assert hash(shaper) == hash(Shaper((0.5, 0.5), (0.0, 1.0)))
    with pytest.raises(dataclasses.FrozenInstanceError):
        shaper.times_s = (0.0, 2.0)


# --- residual vibration, eq (1)-(2) --------------------------------------------------------

@pytest.mark.parametrize('zeta', [0.0, 0.3])
def test_single_unit_impulse_gives_one(zeta):
    assert residual_vibration(identity(), OMEGA_RAD_S, zeta) == pytest.approx(1.0, abs=1e-15)
    late = Shaper((1.0,), (12.3,))  # eq (1) normalises to the last impulse, wherever it is
    assert residual_vibration(late, OMEGA_RAD_S, zeta) == pytest.approx(1.0, rel=1e-14)


def test_undamped_zv_residual_is_cosine_of_frequency_error():
    shaper = zv(OMEGA_RAD_S)
    for ratio in (0.3, 0.9, 1.2, 2.0, 3.7):
        expected = abs(math.cos(math.pi * ratio / 2.0))
        assert residual_vibration(shaper, ratio * OMEGA_RAD_S) == pytest.approx(
            expected, abs=1e-14)


@pytest.mark.parametrize('zeta', [0.0, 0.05])
@pytest.mark.parametrize('omega_rad_s', [OMEGA_RAD_S, 0.61, 250.0])
@pytest.mark.parametrize('design', [zv, zvd])
def test_zv_zvd_zero_vibration_at_design(design, omega_rad_s, zeta):
    assert residual_vibration(design(omega_rad_s, zeta), omega_rad_s, zeta) < 1e-12


@pytest.mark.parametrize('zeta', [0.0, 0.05])
def test_zvd_derivative_of_residual_vanishes_at_design(zeta):
    shaper = zvd(OMEGA_RAD_S, zeta)
    # The derivative constraint itself: d/domega of the complex sum of eq (2) is zero.
    s = OMEGA_RAD_S * complex(zeta, math.sqrt(1.0 - zeta ** 2))
    derivative = sum(a * t * np.exp(s * t) for a, t in zip(shaper.amplitudes, shaper.times_s))
    assert abs(derivative) < 1e-12 * shaper.duration_s
    # Hence V grows quadratically away from the design: its slope there is zero, unlike ZV's.
    for h in (1e-3, 1e-4):
        for sign in (-1.0, 1.0):
            omega_rad_s = OMEGA_RAD_S * (1.0 + sign * h)
            assert residual_vibration(shaper, omega_rad_s, zeta) / h < 3.0 * h
            assert residual_vibration(zv(OMEGA_RAD_S, zeta), omega_rad_s, zeta) / h > 1.0


@pytest.mark.parametrize('vtol_ratio', [0.01, VTOL, 0.15, 0.5])
def test_undamped_ei_meets_its_definition(vtol_ratio):
    shaper = ei(OMEGA_RAD_S, vtol_ratio=vtol_ratio)
    assert residual_vibration(shaper, OMEGA_RAD_S) == pytest.approx(vtol_ratio, abs=1e-12)
    for ratio in ei_zero_ratios(vtol_ratio):
        assert residual_vibration(shaper, ratio * OMEGA_RAD_S) < 1e-12
    for ratio in (0.999, 1.001):  # a local maximum at the design frequency
        assert residual_vibration(shaper, ratio * OMEGA_RAD_S) < vtol_ratio
    low, high = ei_zero_ratios(vtol_ratio)
    for ratio in np.linspace(low, high, 101):  # and below vtol all the way between the zeros
        assert residual_vibration(shaper, ratio * OMEGA_RAD_S) <= vtol_ratio + 1e-12


def test_ei_is_more_insensitive_than_zvd():
    low, high = ei_zero_ratios(VTOL)
    for ratio in (low, high):
        v_ei = residual_vibration(ei(OMEGA_RAD_S), ratio * OMEGA_RAD_S)
        v_zvd = residual_vibration(zvd(OMEGA_RAD_S), ratio * OMEGA_RAD_S)
        assert v_ei < v_zvd


@pytest.mark.parametrize('zeta', [0.01, 0.05, 0.2])
def test_damped_ei_fit_approximates_its_definition(zeta):
    shaper = ei(OMEGA_RAD_S, zeta, VTOL)
    assert residual_vibration(shaper, OMEGA_RAD_S, zeta) == pytest.approx(VTOL, rel=0.04)
    # The two zeros move with damping; the fit puts near-zeros of V close to 0.86 and 1.14.
    for guess in ei_zero_ratios(VTOL):
        found = minimize_scalar(lambda r: residual_vibration(shaper, r * OMEGA_RAD_S, zeta),
                                bounds=(guess - 0.07, guess + 0.07), method='bounded',
                                options={'xatol': 1e-9})
        assert found.fun < 1e-3
        assert abs(found.x - guess) < 0.06


# --- sampled kernel and convolution --------------------------------------------------------

def test_kernel_splits_an_impulse_linearly_between_neighbouring_samples():
    # 0.5625 s = 2.25 samples of 0.25 s, exact in binary: 3/4 of the impulse at delay 2.
    shaper = Shaper((0.5, 0.5), (0.0, 0.5625))
    assert shaper_delays_samples(shaper, 0.25) == pytest.approx([0.0, 2.25], abs=0.0)
    assert np.array_equal(sampled_kernel(shaper, 0.25), [0.5, 0.0, 0.375, 0.125])


def test_kernel_of_a_whole_sample_delay_has_no_extra_tap():
    shaper = Shaper((0.5, 0.5), (0.0, 0.7))  # 0.7 / 1e-3 gives 699.9999999999999, not 700
    kernel = sampled_kernel(shaper, DT_S)
    assert kernel.size == 701
    assert np.flatnonzero(kernel).tolist() == [0, 700]
    assert np.array_equal(sampled_kernel(identity(), DT_S), [1.0])


@pytest.mark.parametrize('name', sorted(SHAPERS))
def test_kernel_keeps_sum_and_sign_of_amplitudes(name):
    kernel = sampled_kernel(SHAPERS[name](OMEGA_RAD_S), DT_S)
    assert math.fsum(kernel) == pytest.approx(1.0, abs=1e-15)
    assert np.all(kernel >= 0.0)


@pytest.mark.parametrize('name', sorted(SHAPERS))
def test_convolve_on_grid_is_the_full_discrete_convolution(name):
    shaper = SHAPERS[name](OMEGA_RAD_S)
    command = np.random.default_rng(1).uniform(-2.0, 2.0, 1500)
    shaped = convolve_on_grid(command, shaper, DT_S)
    max_delay_samples = shaper.duration_s / DT_S
    split = max_delay_samples != math.floor(max_delay_samples)
    assert shaped.size == command.size + math.floor(max_delay_samples) + split
    np.testing.assert_allclose(shaped, np.convolve(command, sampled_kernel(shaper, DT_S)),
                               rtol=0.0, atol=1e-14)


def test_linear_split_beats_nearest_sample_rounding():
    for shaper in (zv(OMEGA_RAD_S), zvd(OMEGA_RAD_S)):
        split = residual_vibration(as_shaper(sampled_kernel(shaper, DT_S), DT_S), OMEGA_RAD_S)
        nearest_s = tuple(round(t / DT_S) * DT_S for t in shaper.times_s)
        nearest = residual_vibration(Shaper(shaper.amplitudes, nearest_s), OMEGA_RAD_S)
        assert split < nearest / 100.0


@pytest.mark.parametrize('name', sorted(SHAPERS))
def test_convolve_on_grid_never_exceeds_the_command(name):
    rng = np.random.default_rng(2)
    for omega_rad_s in (OMEGA_RAD_S, 31.4159, 123.4):
        shaper = SHAPERS[name](omega_rad_s, 0.05)
        for command in (rng.uniform(-1.7, 1.7, 700), np.full(700, 1.7), np.full(700, -0.3),
                        np.where(np.arange(700) < 350, 0.9, -0.9)):
            shaped = convolve_on_grid(command, shaper, DT_S)
            assert np.max(np.abs(shaped)) <= np.max(np.abs(command))


@pytest.mark.parametrize('name', sorted(SHAPERS))
def test_simulated_oscillator_residual_after_shaped_step(name):
    shaper = SHAPERS[name](OMEGA_RAD_S)
    kernel = sampled_kernel(shaper, DT_S)
    n = kernel.size + 400
    shaped = convolve_on_grid(np.ones(n), shaper, DT_S)[:n]  # a step held on for ever
    assert shaped[-1] == pytest.approx(1.0, abs=1e-15)
    unshaped = step_residual(np.ones(n), OMEGA_RAD_S, DT_S)
    assert unshaped == pytest.approx(1.0, abs=1e-9)
    ratio = step_residual(shaped, OMEGA_RAD_S, DT_S) / unshaped
    # The held shaped command is the held step convolved with impulses at the taps.
    predicted = residual_vibration(as_shaper(kernel, DT_S), OMEGA_RAD_S)
    assert ratio == pytest.approx(predicted, abs=1e-9)
    if name == 'ei':
        # V = vtol at the design frequency by definition; the grid moves it by ~1e-6.
        assert ratio == pytest.approx(VTOL, abs=1e-4)
    else:
        assert ratio < 1e-3


# --- online shaping ------------------------------------------------------------------------

def chunks(n: int, sizes: list[int]) -> list[slice]:
    """Consecutive slices covering range(n), their sizes taken cyclically from ``sizes``."""
    bounds, start = [], 0
    for size in itertools.cycle(sizes):
        bounds.append(slice(start, min(start + size, n)))
        start += size
        if start >= n:
            return bounds


@pytest.mark.parametrize('name', sorted(SHAPERS))
def test_online_shaper_matches_convolve_on_grid_for_any_chunking(name):
    shaper = SHAPERS[name](OMEGA_RAD_S, 0.05)
    kernel = sampled_kernel(shaper, DT_S)
    rng = np.random.default_rng(3)
    command = rng.uniform(-1.0, 1.0, 2 * kernel.size + 37)
    expected = convolve_on_grid(command, shaper, DT_S)[:command.size]
    partitions = [[1], [2], [7], [kernel.size - 1], [kernel.size],
                  [kernel.size + 3], [command.size], [0, 5, 0, 900, 1, 0, 300],
                  list(rng.integers(0, 60, 200))]
    for sizes in partitions:
        online = OnlineShaper(kernel)
        got = np.concatenate([online.apply(command[part])
                              for part in chunks(command.size, sizes)])
        assert np.array_equal(got, expected), sizes[:8]


def test_online_shaper_reset_forgets_the_past():
    online = OnlineShaper(sampled_kernel(zvd(OMEGA_RAD_S), DT_S))
    first = online.apply(np.ones(300))
    online.apply(np.full(1000, -0.4))
    online.reset()
    assert np.array_equal(online.apply(np.ones(300)), first)


def test_online_shaper_keeps_a_private_read_only_kernel():
    taps = np.array([0.25, 0.5, 0.25])
    online = OnlineShaper(taps)
    taps[0] = 9.0
    assert np.array_equal(online.kernel, [0.25, 0.5, 0.25])
    with pytest.raises(ValueError):
        online.kernel[0] = 1.0


# --- bad inputs ----------------------------------------------------------------------------

@pytest.mark.parametrize('call, name', [
    (lambda: zv(0.0), 'omega_rad_s'),
    (lambda: zv(-7.3), 'omega_rad_s'),
    (lambda: zvd(math.nan), 'omega_rad_s'),
    (lambda: ei(math.inf), 'omega_rad_s'),
    (lambda: ei('fast'), 'omega_rad_s'),
    (lambda: zv(OMEGA_RAD_S, 1.0), 'zeta'),
    (lambda: zvd(OMEGA_RAD_S, -0.01), 'zeta'),
    (lambda: ei(OMEGA_RAD_S, 0.26), 'zeta'),
    (lambda: ei(OMEGA_RAD_S, 0.0, 1.0), 'vtol_ratio'),
    (lambda: ei(OMEGA_RAD_S, 0.0, -0.05), 'vtol_ratio'),
    (lambda: ei(OMEGA_RAD_S, 0.05, 0.2), 'vtol_ratio'),
    (lambda: Shaper((), ()), 'amplitudes'),
    (lambda: Shaper(1.0, 0.0), 'amplitudes'),
    (lambda: Shaper((0.5, 0.5), (0.0,)), 'times_s'),
    (lambda: Shaper((math.nan,), (0.0,)), 'amplitudes[0]'),
    (lambda: Shaper((1.0,), (math.inf,)), 'times_s[0]'),
    (lambda: Shaper((1.0,), (-0.1,)), 'times_s[0]'),
    (lambda: Shaper((0.5, 0.5), (0.2, 0.1)), 'times_s[1]'),
    (lambda: residual_vibration(identity(), 0.0), 'omega_rad_s'),
    (lambda: residual_vibration(identity(), OMEGA_RAD_S, 1.5), 'zeta'),
    (lambda: sampled_kernel(identity(), 0.0), 'dt_s'),
    (lambda: shaper_delays_samples(identity(), -1e-3), 'dt_s'),
    (lambda: convolve_on_grid(np.ones(3), identity(), math.nan), 'dt_s'),
    (lambda: convolve_on_grid(np.ones((3, 2)), identity(), DT_S), 'command'),
    (lambda: convolve_on_grid([1.0, math.nan], identity(), DT_S), 'command'),
    (lambda: OnlineShaper([]), 'kernel'),
    (lambda: OnlineShaper([[0.5, 0.5]]), 'kernel'),
    (lambda: OnlineShaper([1.0]).apply(np.ones((1, 1))), 'values'),
    (lambda: OnlineShaper([1.0]).apply([math.inf]), 'values'),
])
def test_bad_inputs_raise_naming_the_parameter(call, name):
    with pytest.raises(ValueError, match='allowed') as error:
        call()
    assert str(error.value).startswith(name)
