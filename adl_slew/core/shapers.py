"""Input shapers (section II.A of the paper, eqs 1-4) and their application on a sample grid.

Each shaper design is a tiny pure function of the mode it cancels, returning a frozen
:class:`Shaper` (impulse amplitudes and times); :data:`SHAPERS` is the table of them, in the
spirit of Klipper's ``klippy/extras/shaper_defs.py``. :func:`residual_vibration` is eq (1)-(2).

A sampled controller cannot place impulses between samples, so :func:`sampled_kernel` turns a
shaper into the FIR kernel that both :func:`convolve_on_grid` (a whole command at once) and
:class:`OnlineShaper` (one sample or chunk at a time, inside a controller) apply, through the
same code, so that offline and online shaping give bit-identical numbers.
"""
from __future__ import annotations

import math
import types
from dataclasses import dataclass
from typing import Callable, Mapping

import numpy as np

from adl_slew.core.params import check_range

# A delay closer than this to a whole number of samples is taken as whole: times computed as
# e.g. 0.7 s / 1e-3 s come out as 699.9999999999999, and splitting that would add a useless
# ~1e-14 tap (and one sample of length) to the kernel.
_SNAP_TOL_SAMPLES = 1e-9

# A kernel whose taps are non-negative and sum to one within this is treated as a convex
# combination (see OnlineShaper); rounding of the designs' amplitudes stays far below it.
_CONVEX_SUM_TOL = 1e-12

# Range over which the damped EI curve fit was checked against the EI definition (see ei()).
_EI_FIT_MAX_ZETA = 0.25
_EI_FIT_MAX_VTOL = 0.15


@dataclass(frozen=True)
class Shaper:
    """A sequence of impulses: amplitudes ``A_i`` at times ``t_i`` (eq 1-4).

    Parameters
    ----------
    amplitudes : tuple of float
        Impulse amplitudes A_i [-]; the designs here sum to one (eq 4).
    times_s : tuple of float
        Impulse times t_i [s], non-decreasing and >= 0; the designs start at t_1 = 0.

    Raises
    ------
    ValueError
        If the sequences are empty or of different lengths, an entry is not finite, a time is
        negative or a time is earlier than the one before it.
    """

    amplitudes: tuple[float, ...]
    times_s: tuple[float, ...]

    def __post_init__(self):
        amplitudes = _as_float_tuple('amplitudes', self.amplitudes)
        times_s = _as_float_tuple('times_s', self.times_s)
        if not amplitudes:
            raise ValueError('amplitudes = () is empty; allowed length >= 1')
        if len(times_s) != len(amplitudes):
            raise ValueError(f'times_s = {self.times_s!r} has {len(times_s)} entries but '
                             f'amplitudes has {len(amplitudes)}; allowed: the same length')
        previous_s = 0.0
        for i, time_s in enumerate(times_s):
            check_range(f'times_s[{i}]', time_s, previous_s, None)
            previous_s = time_s
        # Stored as tuples of float so that a Shaper built from lists or numpy arrays is
        # still immutable and hashable like the designs.
        object.__setattr__(self, 'amplitudes', amplitudes)
        object.__setattr__(self, 'times_s', times_s)

    @property
    def duration_s(self) -> float:
        """Time of the last impulse [s]: how much longer the shaped command lasts."""
        return self.times_s[-1]


def _as_float_tuple(name: str, values) -> tuple[float, ...]:
    try:
        items = tuple(values)
    except TypeError:
        raise ValueError(f'{name} = {values!r} is not a sequence; allowed: a sequence of '
                         'finite numbers') from None
    for i, item in enumerate(items):
        check_range(f'{name}[{i}]', item)  # refuses non-numbers before float() sees them
    return tuple(float(item) for item in items)


def _check_mode(omega_rad_s: float, zeta: float) -> None:
    check_range('omega_rad_s', omega_rad_s, 0.0, None, low_open=True)
    check_range('zeta', zeta, 0.0, 1.0, high_open=True)


def _damped_period_s(omega_rad_s: float, zeta: float) -> float:
    """Damped period 2 pi / omega_d [s], omega_d = omega sqrt(1 - zeta^2) as in eq (2)."""
    return 2.0 * math.pi / (omega_rad_s * math.sqrt(1.0 - zeta * zeta))


def _half_cycle_decay(zeta: float) -> float:
    """K = exp(-zeta pi / sqrt(1 - zeta^2)): amplitude decay of the mode over half a cycle."""
    return math.exp(-zeta * math.pi / math.sqrt(1.0 - zeta * zeta))


def identity() -> Shaper:
    """Return the unshaped command: a single unit impulse at t = 0."""
    return Shaper((1.0,), (0.0,))


def zv(omega_rad_s: float, zeta: float = 0.0) -> Shaper:
    """Zero-vibration shaper: two impulses half a damped period apart (eqs 3-4 with n = 2).

    Parameters
    ----------
    omega_rad_s : float
        Natural frequency of the mode to cancel [rad/s], > 0.
    zeta : float
        Damping ratio of that mode [-], in [0, 1).

    Returns
    -------
    Shaper
        ``A = (1, K) / (1 + K)`` at ``t = (0, T_d / 2)``, with ``K = exp(-zeta pi /
        sqrt(1 - zeta^2))`` and ``T_d = 2 pi / omega_d``; undamped: (1/2, 1/2).

    Raises
    ------
    ValueError
        If ``omega_rad_s`` or ``zeta`` is out of range.
    """
    _check_mode(omega_rad_s, zeta)
    k = _half_cycle_decay(zeta)
    period_s = _damped_period_s(omega_rad_s, zeta)
    return Shaper((1.0 / (1.0 + k), k / (1.0 + k)), (0.0, 0.5 * period_s))


def zvd(omega_rad_s: float, zeta: float = 0.0) -> Shaper:
    """Zero-vibration-and-derivative shaper: V and dV/domega vanish at the design frequency.

    Parameters
    ----------
    omega_rad_s : float
        Natural frequency of the mode to cancel [rad/s], > 0.
    zeta : float
        Damping ratio of that mode [-], in [0, 1).

    Returns
    -------
    Shaper
        ``A = (1, 2K, K^2) / (1 + K)^2`` at ``t = (0, T_d / 2, T_d)`` (K and T_d as in
        :func:`zv`); undamped: (1/4, 1/2, 1/4).

    Raises
    ------
    ValueError
        If ``omega_rad_s`` or ``zeta`` is out of range.
    """
    _check_mode(omega_rad_s, zeta)
    k = _half_cycle_decay(zeta)
    period_s = _damped_period_s(omega_rad_s, zeta)
    norm = (1.0 + k) ** 2
    return Shaper((1.0 / norm, 2.0 * k / norm, k * k / norm), (0.0, 0.5 * period_s, period_s))


def ei(omega_rad_s: float, zeta: float = 0.0, vtol_ratio: float = 0.05) -> Shaper:
    """Extra-insensitive shaper (Singhose): three impulses, V = vtol at the design frequency.

    The EI shaper lets the residual vibration (eq 1) rise to ``vtol_ratio`` at the design
    frequency, where V has a local maximum, so as to make it vanish at two frequencies on
    either side; V stays below ``vtol_ratio`` over a much wider band than ZVD's, at the same
    duration.

    Undamped (``zeta == 0``) the closed form is used, which meets that definition exactly:
    ``A = ((1 + V) / 4, (1 - V) / 2, (1 + V) / 4)`` at ``t = (0, T / 2, T)``, for which
    ``V(omega) = |(1 + V) cos(pi omega / omega_0) + (1 - V)| / 2``, zero at
    ``omega / omega_0 = r`` and ``2 - r`` with ``r = arccos(-(1 - V) / (1 + V)) / pi``
    (0.860 and 1.140 for V = 0.05).

    Damped (``zeta > 0``) the usual polynomial approximation in zeta and V of Singhose's
    numerically optimised EI shapers is used (the fit in Klipper's ``get_ei_shaper``):
    ``A_1, A_3`` quadratic in zeta, ``A_2 = 1 - A_1 - A_3``, ``t_2`` cubic in zeta times T_d,
    ``t_3 = T_d``. Checked here against the definition for 0 < zeta <= 0.25 and V <= 0.15: V at
    the design frequency within 0.009 of ``vtol_ratio`` and two zeros, each below 0.011 (for
    V = 0.05 and zeta <= 0.2: V within 2.5 % and zeros below 5e-4). Outside that range (where
    the second zero starts to disappear) the fit is refused. It does not reduce to the closed
    form as zeta -> 0: amplitudes differ by < 5e-3 for V <= 0.15.

    Parameters
    ----------
    omega_rad_s : float
        Natural frequency of the mode to cancel [rad/s], > 0.
    zeta : float
        Damping ratio of that mode [-]: 0 (closed form) or in (0, 0.25] (fit).
    vtol_ratio : float
        Residual vibration tolerated at the design frequency, V_tol [-]: in [0, 1) when
        ``zeta == 0`` (0 gives ZVD), in [0, 0.15] when ``zeta > 0``.

    Returns
    -------
    Shaper
        Three impulses summing to one, the last one damped period T_d after the first.

    Raises
    ------
    ValueError
        If ``omega_rad_s``, ``zeta`` or ``vtol_ratio`` is out of range.
    """
    _check_mode(omega_rad_s, zeta)
    period_s = _damped_period_s(omega_rad_s, zeta)
    v = vtol_ratio
    if zeta == 0.0:
        check_range('vtol_ratio', v, 0.0, 1.0, high_open=True)
        a_side = 0.25 * (1.0 + v)
        return Shaper((a_side, 1.0 - 2.0 * a_side, a_side), (0.0, 0.5 * period_s, period_s))
    check_range('zeta', zeta, 0.0, _EI_FIT_MAX_ZETA)
    check_range('vtol_ratio', v, 0.0, _EI_FIT_MAX_VTOL)
    z = zeta
    a1 = (0.24968 + 0.24961 * v) + ((0.80008 + 1.23328 * v) + (0.49599 + 3.17316 * v) * z) * z
    a3 = (0.25149 + 0.21474 * v) + ((-0.83249 + 1.41498 * v) + (0.85181 - 4.90094 * v) * z) * z
    t2_ratio = 0.4999 + (((0.46159 + 8.57843 * v) * v)
                         + (((4.26169 - 108.644 * v) * v)
                            + ((1.75601 + 336.989 * v) * v) * z) * z) * z
    return Shaper((a1, 1.0 - a1 - a3, a3), (0.0, t2_ratio * period_s, period_s))


SHAPERS: Mapping[str, Callable[..., Shaper]] = types.MappingProxyType(
    {'zv': zv, 'zvd': zvd, 'ei': ei})
"""Shaper designs by name; each is called as ``design(omega_rad_s, zeta)``."""


def residual_vibration(shaper: Shaper, omega_rad_s: float, zeta: float = 0.0) -> float:
    """Nondimensional residual vibration V(omega, zeta) of eq (1)-(2).

    The amplitude of the vibration left after the last impulse, relative to that left by a
    single unit impulse; a single unit impulse (at any time) gives 1.

    Parameters
    ----------
    shaper : Shaper
        The impulse sequence.
    omega_rad_s : float
        Natural frequency of the mode [rad/s], > 0.
    zeta : float
        Damping ratio of the mode [-], in [0, 1).

    Returns
    -------
    float
        V >= 0 [-].

    Raises
    ------
    ValueError
        If ``omega_rad_s`` or ``zeta`` is out of range.
    """
    _check_mode(omega_rad_s, zeta)
    amplitudes = np.asarray(shaper.amplitudes)
    times_s = np.asarray(shaper.times_s)
    omega_d = omega_rad_s * math.sqrt(1.0 - zeta * zeta)
    # exp(-zeta w t_n) exp(zeta w t_i) of eq (1)-(2) taken as one factor, which cannot
    # overflow for long sequences or high frequencies as exp(zeta w t_i) alone can.
    weights = amplitudes * np.exp(-zeta * omega_rad_s * (shaper.duration_s - times_s))
    c = float(np.sum(weights * np.cos(omega_d * times_s)))
    s = float(np.sum(weights * np.sin(omega_d * times_s)))
    return math.hypot(c, s)


def shaper_delays_samples(shaper: Shaper, dt_s: float) -> np.ndarray:
    """Impulse times in samples, ``t_i / dt_s``, snapped to whole numbers within 1e-9.

    Parameters
    ----------
    shaper : Shaper
        The impulse sequence.
    dt_s : float
        Sample period [s], > 0.

    Returns
    -------
    np.ndarray
        Fractional delays [samples], one per impulse.

    Raises
    ------
    ValueError
        If ``dt_s`` is out of range.
    """
    check_range('dt_s', dt_s, 0.0, None, low_open=True)
    delays = np.asarray(shaper.times_s) / dt_s
    whole = np.round(delays)
    return np.where(np.abs(delays - whole) <= _SNAP_TOL_SAMPLES, whole, delays)


def sampled_kernel(shaper: Shaper, dt_s: float) -> np.ndarray:
    """FIR kernel that applies ``shaper`` to a command sampled every ``dt_s``.

    An impulse at time ``t = (m + f) dt_s`` (m whole, 0 <= f < 1) puts ``(1 - f) A`` on tap m
    and ``f A`` on tap m + 1 (linear split, i.e. a first-order fractional delay). Its phase
    error at frequency omega is O((omega dt_s)^2) instead of the O(omega dt_s) of rounding to
    the nearest sample, so the zero of eq (1) at the design frequency survives the grid: at
    1 kHz and omega = 7.3 rad/s the residual of ZV drops from 1.3e-3 to 3e-6. Taps are
    non-negative and sum to one whenever the amplitudes are.

    Parameters
    ----------
    shaper : Shaper
        The impulse sequence.
    dt_s : float
        Sample period [s], > 0.

    Returns
    -------
    np.ndarray
        Taps [-], ``h[j]`` multiplying the command j samples earlier; length
        ``floor(max delay) + 1``, plus one if the last impulse is split.

    Raises
    ------
    ValueError
        If ``dt_s`` is out of range.
    """
    delays = shaper_delays_samples(shaper, dt_s)
    whole = np.floor(delays).astype(np.int64)
    frac = delays - whole
    amplitudes = np.asarray(shaper.amplitudes)
    kernel = np.zeros(int(np.max(whole + (frac > 0.0))) + 1)
    np.add.at(kernel, whole, (1.0 - frac) * amplitudes)
    split = frac > 0.0
    np.add.at(kernel, whole[split] + 1, frac[split] * amplitudes[split])
    return kernel


def convolve_on_grid(command, shaper: Shaper, dt_s: float) -> np.ndarray:
    """Convolve a sampled piecewise-constant command with ``shaper`` (Fig. 1 of the paper).

    ``command[k]`` is the value held over ``[k dt_s, (k + 1) dt_s)``. Impulse times are put on
    the grid by linear split between the two neighbouring samples: an impulse at
    ``t = (m + f) dt_s`` contributes ``(1 - f) A`` at a delay of m samples and ``f A`` at m + 1
    (see :func:`sampled_kernel`), which keeps the zero-vibration property far better than
    rounding to the nearest sample. The result, held the same way, is exactly the continuous
    convolution of the held command with impulses at the kernel's taps. With non-negative
    amplitudes summing to one every output is a convex combination of commands, so
    ``max |output| <= max |command|`` holds exactly (see :class:`OnlineShaper`).

    Parameters
    ----------
    command : array_like
        Command samples, 1-D, finite [any unit].
    shaper : Shaper
        The impulse sequence.
    dt_s : float
        Sample period [s], > 0.

    Returns
    -------
    np.ndarray
        Shaped command [unit of ``command``], of length ``len(command) + len(kernel) - 1``,
        i.e. plus the largest delay in samples (plus one if the last impulse is split); its
        first ``len(command)`` samples are what :class:`OnlineShaper` gives online.

    Raises
    ------
    ValueError
        If ``command`` is not 1-D and finite, or ``dt_s`` is out of range.
    """
    command = _as_samples('command', command)
    online = OnlineShaper(sampled_kernel(shaper, dt_s))
    # Feeding zeros after the command yields the tail of the full convolution, through the
    # very same arithmetic the online shaper uses, hence bit-identical to it.
    return online.apply(np.concatenate([command, np.zeros(online.kernel.size - 1)]))


def _as_samples(name: str, values) -> np.ndarray:
    array = np.asarray(values, dtype=float)
    if array.ndim != 1:
        raise ValueError(f'{name} has shape {array.shape}; allowed: a 1-D array')
    if not np.all(np.isfinite(array)):
        bad = float(array[~np.isfinite(array)][0])
        raise ValueError(f'{name} contains {bad!r}; allowed range (-inf, inf), finite')
    return array


class OnlineShaper:
    """Causal FIR shaping of a command arriving one sample or one chunk at a time.

    ``apply`` keeps the last ``len(kernel) - 1`` inputs, so feeding a command in chunks of any
    sizes gives exactly (bit for bit) the first samples of :func:`convolve_on_grid`.

    When the kernel's taps are non-negative and sum to one (to 1e-12) each output is clipped
    to the range of the inputs it combines. That only removes floating-point rounding (a few
    ulp), but makes ``|output| <= max |input|`` exact, so a command at the torque limit stays
    within it after shaping.

    Parameters
    ----------
    kernel : array_like
        FIR taps [-], 1-D, non-empty, finite, e.g. from :func:`sampled_kernel`.

    Raises
    ------
    ValueError
        If ``kernel`` is empty, not 1-D or not finite.
    """

    def __init__(self, kernel):
        # A private copy, made read-only below, so the caller's array is left untouched.
        kernel = _as_samples('kernel', kernel).copy()
        if kernel.size == 0:
            raise ValueError('kernel = [] is empty; allowed length >= 1')
        self._kernel = kernel
        self._kernel.setflags(write=False)
        # Zero taps (most of a long kernel) contribute nothing: skip them.
        self._taps = [(int(j), float(kernel[j])) for j in np.flatnonzero(kernel)]
        self._convex = bool(np.all(kernel >= 0.0)
                            and abs(float(np.sum(kernel)) - 1.0) <= _CONVEX_SUM_TOL)
        self._history = np.zeros(kernel.size - 1)

    @property
    def kernel(self) -> np.ndarray:
        """The FIR taps [-] (read-only)."""
        return self._kernel

    def reset(self) -> None:
        """Forget past inputs, as if the command had been zero until now."""
        self._history = np.zeros(self._kernel.size - 1)

    def apply(self, values) -> np.ndarray:
        """Shape the next ``len(values)`` command samples.

        Parameters
        ----------
        values : array_like
            Next command samples, 1-D, finite (may be empty) [any unit].

        Returns
        -------
        np.ndarray
            Shaped samples, same length [unit of ``values``].

        Raises
        ------
        ValueError
            If ``values`` is not 1-D and finite.
        """
        values = _as_samples('values', values)
        n_hist = self._history.size
        window = np.concatenate([self._history, values])
        n_out = values.size
        out = np.zeros(n_out)
        low = high = None
        for delay, tap in self._taps:
            past = window[n_hist - delay:n_hist - delay + n_out]
            out += tap * past
            if self._convex:
                low = past if low is None else np.minimum(low, past)
                high = past if high is None else np.maximum(high, past)
        if self._convex:
            np.clip(out, low, high, out=out)
        self._history = window[window.size - n_hist:].copy()
        return out
