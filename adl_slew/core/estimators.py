"""Modal frequency estimators on the t* window (Sec II.C steps 1-3 and Sec IV of the paper).

Both estimators see the same data: the torque held from the onset of the slew and the root
moment measured from that onset up to t*, the first sample where the moment reaches 40 % of
the allowable value (step 1). Both return omega_1 and omega_2 linked by the model's ratio
omega_2 / omega_1 (step 3).

``etfe``
    The paper's method (step 2, Sec IV): the empirical transfer function estimate
    ``|G| = |Y / U|`` of the window zero-padded to ``etfe_n_fft`` points; its largest value in
    the search band around the model's omega_2 is taken as omega_2. With a constant torque the
    window is a rectangle whose spectrum ``U`` is zero at ``2 pi m / (N dt)``; for a window as
    short as t* the first zero lies in the search band, ``|Y / U|`` is largest at the FFT bin
    nearest to it (nearest to the second zero on the softest plants), and the pick follows
    t*, not the resonance (``input_zero_rad_s`` in the diagnostics). For Table 1 the trigger
    fixes omega_1 t* at about 0.90 rad, so 2 pi / (N dt) is about 1.18 omega_2, and the
    1024-point bins are 6.14 rad/s (14 % of omega_2) apart: the ETFE is some 20 % high, in
    bin-sized steps (``scripts/plot_etfe.py``, ``docs/etfe_window_artifact.png``).
``model_fit``
    Weighted least squares of the window against the modal model with omega_1 (and the static
    gain) as the only unknowns. It uses the whole transient, not only its spectrum, and reaches
    the Cramer-Rao bound of :func:`crb_omega_1` (``scripts/bench_estimators.py``).

What ``model_fit`` and :func:`crb_omega_1` take as known, and why
------------------------------------------------------------------
The root moment from rest under a zero-order-hold torque ``u`` is (eq 27-29)

    y(t) = g * sum_r s_r * z(t; rho_r * omega_1),

where ``z(t; w)`` is the response of ``q'' + 2 zeta w q' + w**2 q = w**2 u`` (unit static
gain), ``rho_r = omega_r / omega_1`` are the model's frequency ratios, ``s_r = mu_r / sum(mu)``
the model's modal shares of the static root moment (``mu_r`` of
``ModalModel.static_moment_gain_n_m_per_n_m``) and ``g`` the static root moment per unit
torque [N m / N m].

* ``rho_r`` and ``s_r`` are known: an error in the bending stiffness EI, the parameter the
  paper adapts to, scales the stiffness matrix K by s and leaves the mass matrix M alone, so
  the mode shapes are unchanged and every flexible frequency scales by sqrt(s). The
  root-moment row C scales by s and the static modal response by 1/s, so each ``mu_r`` is
  unchanged. This is the assumption of step 3 of the paper ("the beam dynamics are
  approximately known"), used here for all modes instead of only for omega_2 / omega_1.
* ``g = sum(mu)`` depends on the mass properties (beam density and length, hub inertia and
  radius, tip mass) and the gauge calibration, not on EI: a constant torque gives the hub the
  rigid-body acceleration T / I and the beam carries its own inertia load, whatever its
  stiffness. It is therefore known from the model up to those errors, which enter as a
  Gaussian prior of relative standard deviation ``gain_prior_ratio`` (0: exact; large: free).
* The torque sequence, the sample period and the modal damping ratio (the model's, 0 for
  Table 1) are known, the structure is at rest at sample 0 (the slew starts from rest), and
  the measurement noise is white and Gaussian with the known standard deviation
  ``noise_std_n_m`` (from the gauge at rest; add the ADC quantisation variance ``lsb**2 / 12``
  to it if it matters, at 12 bits and Table 1 gains it does not).

If the plant departs from the model in another way (a different tip mass, non-uniform
stiffness), ``rho_r`` and ``s_r`` are off and both estimators are biased, as is the paper's.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .numerics import minimize_bounded
from .params import EstimatorParams, check_choice, check_range
from .plant import ModalModel

MIN_WINDOW_SAMPLES = 8
# The coarse grid of model_fit steps omega_1 so that the phase at the end of the window of
# every mode carrying more than _GRID_SHARE of the static moment moves by at most
# _GRID_PHASE_RAD from one point to the next, so that no minimum of the cost hides between
# grid points.
_GRID_SHARE = 0.01
_GRID_PHASE_RAD = math.pi / 4.0
_GRID_MIN_POINTS = 32
# Up to this many torque steps the response is superposed directly, beyond by FFT.
_DIRECT_MAX_STEPS = 16
# Grid kernels depend on the model, the sample period and the grid only, not on the data:
# (structure, dt, grid, length) -> kernels, kept for the last few, none above 4 MB (a
# 600-sample window's are 0.2 MB).
_GRID_KERNELS: dict = {}
_GRID_KERNELS_SIZE = 16
_GRID_KERNELS_MAX_BYTES = 4 << 20
_GRID_KERNELS_BUCKET = 128
# Refinement tolerance relative to the model's omega_1 [-]; far below any noise level.
_REFINE_XTOL_RATIO = 1e-10
# Gauss-Newton tolerance of the free fit, relative; far below its noise (~0.2 % and ~1 %).
_FREE_XTOL_RATIO = 1e-7
# A reported ratio omega_2 / omega_1 this far from the model's means the free fit was taken.
_RATIO_REPORT_TOL = 1e-7


def _vector(name: str, value) -> np.ndarray:
    """Read-only 1-D float copy of ``value``, refusing short or non-finite data by name."""
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f'{name} is not a numeric array') from None
    if array.ndim != 1:
        raise ValueError(f'{name} must be 1-D; got shape {array.shape}')
    if array.size < MIN_WINDOW_SAMPLES:
        raise ValueError(f'{name} has {array.size} samples; allowed range '
                         f'[{MIN_WINDOW_SAMPLES}, inf)')
    bad = np.flatnonzero(~np.isfinite(array))
    if bad.size:
        raise ValueError(f'{name}[{bad[0]}] = {array[bad[0]]!r} is not finite; '
                         'allowed range (-inf, inf)')
    array.setflags(write=False)
    return array


@dataclass(frozen=True)
class EstimationWindow:
    """Data from the torque onset up to t* (step 1 of Sec II.C).

    Parameters
    ----------
    torque_n_m : array_like, shape (N,)
        Torque ``u_k`` applied over ``[k dt, (k + 1) dt)`` (zero-order hold) [N m].
    moment_n_m : array_like, shape (N,)
        Root bending moment ``y_k`` measured at ``k dt``; ``y_0`` is at the torque onset, when
        the structure is still at rest [N m].
    dt_s : float
        Sample period [s].
    noise_std_n_m : float
        Standard deviation of the white measurement noise on ``moment_n_m`` [N m].

    Raises
    ------
    ValueError
        If an array is not 1-D, shorter than 8 samples or not finite, the lengths differ, or
        ``dt_s`` or ``noise_std_n_m`` is out of range (the message names the field).
    """

    torque_n_m: np.ndarray
    moment_n_m: np.ndarray
    dt_s: float
    noise_std_n_m: float

    def __post_init__(self):
        torque = _vector('window.torque_n_m', self.torque_n_m)
        moment = _vector('window.moment_n_m', self.moment_n_m)
        if torque.size != moment.size:
            raise ValueError(f'window.torque_n_m has {torque.size} samples but '
                             f'window.moment_n_m has {moment.size}; they must be equal')
        check_range('window.dt_s', self.dt_s, 0.0, None, low_open=True)
        check_range('window.noise_std_n_m', self.noise_std_n_m, 0.0, None)
        object.__setattr__(self, 'torque_n_m', torque)
        object.__setattr__(self, 'moment_n_m', moment)
        object.__setattr__(self, 'dt_s', float(self.dt_s))
        object.__setattr__(self, 'noise_std_n_m', float(self.noise_std_n_m))

    @property
    def n_samples(self) -> int:
        """Number of samples N [-]."""
        return int(self.moment_n_m.size)

    @property
    def duration_s(self) -> float:
        """Length ``N dt`` of the rectangular data window [s]."""
        return self.n_samples * self.dt_s


@dataclass(frozen=True)
class FrequencyEstimate:
    """Result of a frequency estimator.

    Parameters
    ----------
    estimator : str
        Name of the estimator (a key of ``ESTIMATORS``).
    omega_1_rad_s : float
        Estimated first flexible modal frequency [rad/s].
    omega_2_rad_s : float
        Estimated second flexible modal frequency [rad/s].
    static_gain_n_m_per_n_m : float or None
        Estimated static root moment per unit torque [N m / N m]; None if not estimated.
    n_samples : int
        Number of samples used [-].
    diagnostics : dict
        Estimator-specific intermediate results (see each estimator).
    """

    estimator: str
    omega_1_rad_s: float
    omega_2_rad_s: float
    static_gain_n_m_per_n_m: float | None
    n_samples: int
    diagnostics: dict = field(default_factory=dict)

    def __post_init__(self):
        check_range('estimate.omega_1_rad_s', self.omega_1_rad_s, 0.0, None, low_open=True)
        check_range('estimate.omega_2_rad_s', self.omega_2_rad_s, 0.0, None, low_open=True)
        if self.static_gain_n_m_per_n_m is not None:
            check_range('estimate.static_gain_n_m_per_n_m', self.static_gain_n_m_per_n_m)


@dataclass(frozen=True)
class _Structure:
    """What the model fixes: frequency ratios, modal shares, damping and the static gain."""

    omega_1_rad_s: float
    ratios: np.ndarray
    shares: np.ndarray
    damping_ratio: float
    gain_n_m_per_n_m: float

    @property
    def omega_2_ratio(self) -> float:
        """Model ratio omega_2 / omega_1 used in step 3 [-]."""
        return float(self.ratios[1])

    @property
    def key(self) -> tuple:
        """What the responses depend on, hashable."""
        return self.ratios.tobytes(), self.shares.tobytes(), self.damping_ratio


def _structure(model: ModalModel) -> _Structure:
    omega = np.asarray(model.flexible_omega_rad_s, dtype=float)
    if omega.size < 2:
        raise ValueError(f'model has {omega.size} flexible mode(s); the estimators need the '
                         'ratio omega_2 / omega_1, i.e. at least 2')
    mu = np.asarray(model.static_moment_gain_n_m_per_n_m, dtype=float)
    gain = float(mu.sum())
    if not gain > 0.0:
        raise ValueError(f'model static moment gain sum(mu) = {gain!r} must be positive')
    return _Structure(omega_1_rad_s=float(omega[0]), ratios=omega / omega[0], shares=mu / gain,
                      damping_ratio=float(model.damping_ratio), gain_n_m_per_n_m=gain)


def _torque_steps(name: str, torque_n_m: np.ndarray) -> np.ndarray:
    """Torque increments ``u_k - u_{k-1}`` with ``u_{-1} = 0`` (rest before the onset) [N m]."""
    if not np.any(torque_n_m != 0.0):
        raise ValueError(f'{name} is all zero: there is no excitation, hence no information '
                         'on the frequency')
    return np.diff(torque_n_m, prepend=0.0)


def _window_steps(window: EstimationWindow) -> np.ndarray:
    """Torque increments of a window that holds both an excitation and a response [N m]."""
    steps = _torque_steps('window.torque_n_m', window.torque_n_m)
    if not np.any(window.moment_n_m != 0.0):
        raise ValueError('window.moment_n_m is all zero: the window holds no response to '
                         'estimate a frequency from (is the gauge connected?)')
    return steps


def _kernels(omega_1_rad_s: np.ndarray, n_samples: int, dt_s: float, structure: _Structure,
             derivative: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
    """Unit-gain step response ``sum_r s_r z_r(k dt)`` and optionally its derivative in
    omega_1, shape (M, N) each (see :func:`_response`)."""
    t = np.arange(n_samples) * dt_s
    zeta = structure.damping_ratio
    root = math.sqrt(1.0 - zeta ** 2)
    wt = omega_1_rad_s[:, None, None] * structure.ratios * t[:, None]  # (M, N, R)
    cos = np.cos(root * wt)
    if zeta == 0.0:  # Table 1: skip what is identically 0 or 1 (the same values, exactly)
        kernel = (1.0 - cos) @ structure.shares
        if not derivative:
            return kernel, None
        return kernel, ((t[:, None] * structure.ratios) * np.sin(wt)) @ structure.shares
    decay = np.exp(-zeta * wt)
    sin = np.sin(root * wt)
    kernel = (1.0 - decay * (cos + zeta / root * sin)) @ structure.shares
    if not derivative:
        return kernel, None
    return kernel, ((t[:, None] * structure.ratios / root) * decay * sin) @ structure.shares


def _response(omega_1_rad_s: np.ndarray, steps: np.ndarray, dt_s: float,
              structure: _Structure, derivative: bool = False
              ) -> tuple[np.ndarray, np.ndarray | None]:
    """Unit-gain root moment ``z`` and optionally ``dz / d omega_1`` on the samples.

    Each mode's step response ``1 - e^(-zeta w t) (cos(w_d t) + zeta / sqrt(1 - zeta^2)
    sin(w_d t))`` depends on ``w t`` only, so its derivative in ``w`` is ``t / w`` times the
    impulse response. Superposing the steps of the held torque gives the exact zero-order-hold
    response.

    Parameters
    ----------
    omega_1_rad_s : numpy.ndarray, shape (M,)
        Trial first modal frequencies [rad/s].
    steps : numpy.ndarray, shape (N,)
        Torque increments ``u_k - u_(k-1)`` [N m].
    dt_s : float
        Sample period [s].
    structure : _Structure
        Model ratios, shares and damping.
    derivative : bool
        Whether to compute ``dz``.

    Returns
    -------
    z : numpy.ndarray, shape (M, N)
        ``sum_r s_r z_r`` [N m per unit gain].
    dz : numpy.ndarray, shape (M, N) or None
        Its derivative in omega_1 [N m s per unit gain].
    """
    kernel, d_kernel = _kernels(omega_1_rad_s, steps.size, dt_s, structure, derivative)
    return (_superpose(kernel, steps),
            None if d_kernel is None else _superpose(d_kernel, steps))


def _grid_kernels(grid: np.ndarray, n_samples: int, dt_s: float, structure: _Structure
                  ) -> np.ndarray:
    """:func:`_kernels` on model_fit's grid, transposed (shape (N, M), C order), from a cache
    (they do not depend on the data).

    The kernels are computed for the window's length rounded up to ``_GRID_KERNELS_BUCKET``
    samples, which the key holds, and cut: a product's last bits may depend on the shape of
    the arrays (BLAS blocking), so a window always gets the values of the same shape,
    whatever ran before (the rows of a sweep are the same on every backend). They are kept
    one column per grid point, so that the window's first N samples are one contiguous
    block for :func:`_superpose_columns`.
    """
    length = -(-n_samples // _GRID_KERNELS_BUCKET) * _GRID_KERNELS_BUCKET
    key = (structure.key, dt_s, float(grid[0]), float(grid[-1]), grid.size, length)
    cached = _GRID_KERNELS.get(key)
    if cached is None:
        cached = np.ascontiguousarray(_kernels(grid, length, dt_s, structure)[0].T)
        cached.setflags(write=False)
        if cached.nbytes <= _GRID_KERNELS_MAX_BYTES:
            while len(_GRID_KERNELS) >= _GRID_KERNELS_SIZE:
                del _GRID_KERNELS[next(iter(_GRID_KERNELS))]
            _GRID_KERNELS[key] = cached
    return cached[:n_samples]


def _superpose(kernels: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """``sum_j steps_j kernel_(k-j)`` for each row: the held torque as a sum of steps.

    ``kernels`` has shape (M, N); the result is C-ordered, shape (M, N).
    """
    jumps = np.flatnonzero(steps)
    if jumps.size > _DIRECT_MAX_STEPS or kernels.shape[0] > 1:
        return _superpose_columns(np.ascontiguousarray(kernels.T), steps, jumps)
    # One row and few steps (a constant or bang-bang torque): shifted copies are exact and
    # cheaper than an FFT or a BLAS product, whose thread pool adds millisecond outliers on
    # small arrays.
    out = np.zeros_like(kernels)
    for j in jumps.tolist():
        out[:, j:] += steps[j] * kernels[:, :steps.size - j]
    return out


def _superpose_columns(columns: np.ndarray, steps: np.ndarray,
                       jumps: np.ndarray | None = None) -> np.ndarray:
    """:func:`_superpose` of the kernels ``columns.T``: ``columns`` has shape (N, M), C order
    (one kernel per column); the result has shape (M, N), C order.

    With few steps each shifted copy is then one contiguous block, whatever M: the same
    products and sums, in the same order, as row by row, at a fraction of the cost.
    """
    if jumps is None:
        jumps = np.flatnonzero(steps)
    n = steps.size
    if jumps.size > _DIRECT_MAX_STEPS:
        # numpy's FFT rather than scipy.signal, whose import costs more than a maneuver.
        kernels = np.ascontiguousarray(columns.T)
        size = 1 << int(2 * n - 1).bit_length()
        product = np.fft.rfft(kernels, size, axis=-1) * np.fft.rfft(steps, size)
        return np.fft.irfft(product, size, axis=-1)[:, :n]
    out = np.zeros(columns.shape)
    if jumps.size:
        scaled = np.empty(columns.shape)
        for j in jumps.tolist():
            np.multiply(columns[:n - j], steps[j], out=scaled[:n - j])
            np.add(out[j:], scaled[:n - j], out=out[j:])
    return np.ascontiguousarray(out.T)


def _gain_weight(noise_std_n_m: float, gain_prior_ratio: float, gain_n_m_per_n_m: float
                 ) -> float:
    """Weight ``sigma^2 / (p g0)^2`` of the gain prior in the least-squares cost [N^2 m^2]."""
    if gain_prior_ratio == 0.0:
        return math.inf
    return (noise_std_n_m / (gain_prior_ratio * gain_n_m_per_n_m)) ** 2


def _profile(z: np.ndarray, moment: np.ndarray, weight: float, gain_0: float
             ) -> tuple[np.ndarray, np.ndarray]:
    """Variable projection: best gain and cost for each row of ``z``.

    The cost ``|y - g z|^2 + weight (g - g0)^2`` is ``sigma^2`` times the negative log
    posterior; for fixed omega_1 it is quadratic in ``g``, minimised in closed form.
    """
    if math.isinf(weight):
        gain = np.full(z.shape[0], gain_0)
        prior = 0.0
    else:
        gain = (z @ moment + weight * gain_0) / (np.einsum('ij,ij->i', z, z) + weight)
        prior = weight * (gain - gain_0) ** 2
    residual = moment - gain[:, None] * z
    return gain, np.einsum('ij,ij->i', residual, residual) + prior


def _omega_1_std(z: np.ndarray, dz: np.ndarray, gain: float, noise_std_n_m: float,
                 weight: float) -> float:
    """``sqrt`` of the (omega_1, omega_1) element of the inverse Fisher matrix [rad/s].

    The Fisher matrix of ``(omega_1, g)`` for white Gaussian noise is ``J^T J / sigma^2`` with
    ``J = [g dz, z]``, plus ``1 / (p g0)^2`` on the gain (the prior's information); the
    Schur complement eliminates the gain.
    """
    if noise_std_n_m == 0.0:
        return 0.0
    a = gain * dz
    info = a @ a
    if not math.isinf(weight):
        info -= (a @ z) ** 2 / (z @ z + weight)
    return math.inf if info <= 0.0 else noise_std_n_m / math.sqrt(info)


def etfe(window: EstimationWindow, model: ModalModel, params: EstimatorParams
         ) -> FrequencyEstimate:
    """The paper's ETFE: peak of ``|Y / U|`` near the model's omega_2 (Sec II.C step 2, Sec IV).

    Parameters
    ----------
    window : EstimationWindow
        Torque and moment up to t*.
    model : ModalModel
        The model; gives the search band and the ratio omega_2 / omega_1 (step 3).
    params : EstimatorParams
        ``etfe_n_fft`` (zero-padded FFT length, 1024 in the paper) and the search band
        ``[search_min_ratio, search_max_ratio]`` x model omega_2.

    Returns
    -------
    FrequencyEstimate
        ``omega_2_rad_s`` is the bin ``2 pi k / (n_fft dt)`` of largest ``|G|`` in the band,
        ``omega_1_rad_s = omega_2_rad_s / (model omega_2 / omega_1)``; no gain. Diagnostics:
        ``frequency_rad_s`` (bins), ``magnitude`` (``|G|`` [N m / N m]), ``input_magnitude``
        (``|U|`` [N m]), ``pick_rad_s``, ``pick_index`` and ``input_zero_rad_s``
        (``2 pi / (N dt)``, the first zero of the spectrum of a constant torque held over the
        window).

    Raises
    ------
    ValueError
        If the window is longer than ``etfe_n_fft``, holds no torque or no moment, or no bin
        other than DC falls in the search band.
    """
    structure = _structure(model)
    n_fft = params.etfe_n_fft
    if window.n_samples > n_fft:
        raise ValueError(f'estimator.etfe_n_fft = {n_fft} is shorter than the window of '
                         f'{window.n_samples} samples; allowed range [{window.n_samples}, inf)')
    _window_steps(window)
    y_f = np.fft.rfft(window.moment_n_m, n_fft)
    u_f = np.fft.rfft(window.torque_n_m, n_fft)
    frequency = 2.0 * np.pi * np.arange(y_f.size) / (n_fft * window.dt_s)
    with np.errstate(divide='ignore', invalid='ignore'):
        magnitude = np.abs(y_f) / np.abs(u_f)
    omega_2_model = structure.omega_1_rad_s * structure.omega_2_ratio
    in_band = ((frequency > 0.0) & (frequency >= params.search_min_ratio * omega_2_model)
               & (frequency <= params.search_max_ratio * omega_2_model))
    band = np.flatnonzero(in_band)
    if band.size == 0:
        raise ValueError(f'estimator.etfe_n_fft = {n_fft}: no FFT bin other than DC lies in '
                         f'the search band around omega_2 = {omega_2_model:.4g} rad/s')
    # 0 / 0 (nan) cannot be a peak; x / 0 (inf) is one, as the paper's FFT would report.
    pick_index = int(band[np.argmax(np.nan_to_num(magnitude[band], nan=-np.inf))])
    omega_2 = float(frequency[pick_index])
    diagnostics = {'frequency_rad_s': frequency, 'magnitude': magnitude,
                   'input_magnitude': np.abs(u_f), 'pick_rad_s': omega_2,
                   'pick_index': pick_index,
                   'input_zero_rad_s': 2.0 * np.pi / window.duration_s}
    return FrequencyEstimate('etfe', omega_2 / structure.omega_2_ratio, omega_2, None,
                             window.n_samples, diagnostics)


def model_fit(window: EstimationWindow, model: ModalModel, params: EstimatorParams
              ) -> FrequencyEstimate:
    """Least-squares fit of the modal model to the window: omega_1 and the static gain.

    Minimises ``|y - g z(omega_1)|^2 + sigma^2 (g - g0)^2 / (p g0)^2`` (the negative log
    posterior for white Gaussian noise of std ``sigma`` and a Gaussian prior of relative std
    ``p = params.gain_prior_ratio`` on ``g`` around the model's ``g0``); see the module
    docstring for the model ``z``. The gain is eliminated in closed form (variable
    projection); omega_1 is located on a grid over the search band and refined by a bounded
    Brent search between the grid neighbours of the best point.

    Parameters
    ----------
    window : EstimationWindow
        Torque (any sequence, held) and moment from rest up to t*.
    model : ModalModel
        The model; gives the frequency ratios, modal shares, damping, static gain and band.
    params : EstimatorParams
        ``gain_prior_ratio`` and the search band ``[search_min_ratio, search_max_ratio]`` x
        model omega_1.

    Returns
    -------
    FrequencyEstimate
        omega_1, ``omega_2 = omega_1 x`` model ratio, and the static gain. Diagnostics:
        ``omega_1_std_rad_s`` (posterior std from the Fisher information at the estimate
        [rad/s]), ``gain_ratio`` (estimated / model gain [-]), ``residual_rms_n_m``,
        ``chi2_per_sample`` (residual mean square / sigma^2, about 1 for a good fit [-], nan
        without noise), ``at_search_bound`` (True if omega_1 sits on an edge of the band, the
        estimate is then unreliable), ``search_band_rad_s`` and ``grid_points``.

    Raises
    ------
    ValueError
        If the torque or the moment is all zero.
    """
    structure = _structure(model)
    steps = _window_steps(window)
    moment = window.moment_n_m
    sigma = window.noise_std_n_m
    gain_0 = structure.gain_n_m_per_n_m
    weight = _gain_weight(sigma, params.gain_prior_ratio, gain_0)
    low = params.search_min_ratio * structure.omega_1_rad_s
    high = params.search_max_ratio * structure.omega_1_rad_s
    significant = structure.ratios[structure.shares >= _GRID_SHARE]
    ratio_max = significant.max() if significant.size else structure.ratios[0]
    step_rad_s = _GRID_PHASE_RAD / (ratio_max * window.duration_s)
    n_grid = max(_GRID_MIN_POINTS, int(math.ceil((high - low) / step_rad_s)) + 1)
    grid = np.linspace(low, high, n_grid)
    z_grid = _superpose_columns(_grid_kernels(grid, steps.size, window.dt_s, structure), steps)
    _, cost_grid = _profile(z_grid, moment, weight, gain_0)
    best = int(np.argmin(cost_grid))

    def cost(omega_1_rad_s: float) -> float:
        z, _ = _response(np.array([omega_1_rad_s]), steps, window.dt_s, structure)
        return float(_profile(z, moment, weight, gain_0)[1][0])

    bracket = (grid[max(best - 1, 0)], grid[min(best + 1, n_grid - 1)])
    xatol = _REFINE_XTOL_RATIO * structure.omega_1_rad_s
    x_min, cost_min = minimize_bounded(cost, *bracket, xatol=xatol)
    omega_1 = float(x_min) if cost_min <= cost_grid[best] else float(grid[best])
    z, dz = _response(np.array([omega_1]), steps, window.dt_s, structure, derivative=True)
    gain = float(_profile(z, moment, weight, gain_0)[0][0])
    residual = moment - gain * z[0]
    diagnostics = {
        'omega_1_std_rad_s': _omega_1_std(z[0], dz[0], gain, sigma, weight),
        'gain_ratio': gain / gain_0,
        'residual_rms_n_m': float(np.sqrt(np.mean(residual ** 2))),
        'chi2_per_sample': (float(np.mean(residual ** 2)) / sigma ** 2 if sigma > 0.0
                            else math.nan),
        'at_search_bound': bool(min(omega_1 - low, high - omega_1) <= 10.0 * xatol),
        'search_band_rad_s': (low, high),
        'grid_points': n_grid,
    }
    bound = FrequencyEstimate('model_fit', omega_1, omega_1 * structure.omega_2_ratio, gain,
                              window.n_samples, diagnostics)
    if 0 < params.free_fit_min_samples <= window.n_samples:
        return _consistency_checked(bound, window, steps, structure, params,
                                    float(np.sum(residual ** 2)) + _prior_cost(gain, gain_0,
                                                                               weight))
    return bound


def _prior_cost(gain: float, gain_0: float, weight: float) -> float:
    return 0.0 if math.isinf(weight) else weight * (gain - gain_0) ** 2


def _with_ratio(structure: _Structure, ratio_2: float) -> _Structure:
    """``structure`` with omega_2 / omega_1 = ``ratio_2`` (the other ratios kept)."""
    ratios = structure.ratios.copy()
    ratios[1] = ratio_2
    return dataclasses.replace(structure, ratios=ratios)


def _mode_responses(omega_1_rad_s: float, steps: np.ndarray, dt_s: float,
                    structure: _Structure) -> tuple[np.ndarray, np.ndarray]:
    """Unit step responses of each mode under the held torque and their derivatives in the
    mode's own frequency, shape (R, N) each (see :func:`_response`)."""
    t = (np.arange(steps.size) * dt_s)[:, None]
    zeta = structure.damping_ratio
    n_modes = structure.ratios.size
    wt = t * (omega_1_rad_s * structure.ratios)  # (N, R): one mode per column
    kernels = np.empty((steps.size, 2 * n_modes))
    if zeta != 0.0:
        root = math.sqrt(1.0 - zeta ** 2)
        decay = np.exp(-zeta * wt) if zeta > 0.0 else 1.0
        cos, sin = np.cos(root * wt), np.sin(root * wt)
        kernels[:, :n_modes] = 1.0 - decay * (cos + zeta / root * sin)
        kernels[:, n_modes:] = t / root * decay * sin
    else:  # the same values: the decay and the root are exactly 1, the sine term 0
        np.subtract(1.0, np.cos(wt), out=kernels[:, :n_modes])
        np.multiply(t, np.sin(wt), out=kernels[:, n_modes:])
    both = _superpose_columns(kernels, steps)
    return both[:n_modes], both[n_modes:]


def _free_fit(omega_1_rad_s: float, ratio_2: float, gain: float, moment: np.ndarray,
              steps: np.ndarray, dt_s: float, structure: _Structure, max_iter: int = 30):
    """Gauss-Newton least squares of (omega_1, omega_2 / omega_1, gain), no prior.

    Returns ``((omega_1, ratio_2), gain, jacobian (N, 3), cost)``, the Jacobian of the fitted
    response at the solution (analytic: each mode's response depends on its w t only).
    """
    x = np.array([omega_1_rad_s, ratio_2, gain])

    def evaluate(x):
        trial = _with_ratio(structure, x[1])
        k, d = _mode_responses(x[0], steps, dt_s, trial)
        z = structure.shares @ k
        jac = np.stack([x[2] * ((structure.shares * trial.ratios) @ d),
                        x[2] * structure.shares[1] * x[0] * d[1], z], axis=1)
        r = moment - x[2] * z
        return r, jac, float(r @ r)

    r, jac, cost = evaluate(x)
    damping = 1e-3  # Levenberg-Marquardt: omega_1 and the gain are strongly correlated
    for _ in range(max_iter):
        normal = jac.T @ jac
        step = np.linalg.solve(normal + damping * np.diag(np.diag(normal)), jac.T @ r)
        trial_x = x + step
        trial = evaluate(trial_x)
        if trial[2] > cost:
            damping *= 10.0
            if damping > 1e6:
                break
            continue
        damping = max(damping / 10.0, 1e-9)
        # Converged when the step or the cost decrease is negligible against the noise.
        converged = ((abs(step[0]) <= _FREE_XTOL_RATIO * x[0]
                      and abs(step[1]) <= _FREE_XTOL_RATIO * x[1])
                     or cost - trial[2] <= 1e-9 * cost)
        x, (r, jac, cost) = trial_x, trial
        if converged:
            break
    return x[:2], float(x[2]), jac, cost


def _consistency_checked(bound: FrequencyEstimate, window: EstimationWindow, steps: np.ndarray,
                         structure: _Structure, params: EstimatorParams, cost_bound: float
                         ) -> FrequencyEstimate:
    """The model-bound estimate, or the free fit when the data disagree with the model.

    The free fit leaves the static gain without its prior and the ratio omega_2 / omega_1
    unknown (the other ratios and the modal shares stay the model's: they move by less than
    0.3 % for the mismatches of a lab, a tip payload, hub inertia or beam mass, while the gain
    moves by up to 30 % and the ratio by up to 4 %). Its cost is at most the bound fit's; the
    drop, in units of the noise variance, is a chi-square with 2 degrees of freedom when the
    model is right. Above ``params.mismatch_chi2`` the free fit is returned, its ratio differing
    from the model's (:func:`model_mismatch` reads that), with the diagnostics
    ``model_mismatch``, ``chi2_drop``, ``gain_std_ratio`` and ``omega_2_ratio_std``.
    """
    sigma = window.noise_std_n_m
    moment = window.moment_n_m
    x, gain, jac, cost_free = _free_fit(bound.omega_1_rad_s, structure.omega_2_ratio,
                                        float(bound.static_gain_n_m_per_n_m), moment, steps,
                                        window.dt_s, structure)
    drop = (cost_bound - cost_free) / sigma ** 2 if sigma > 0.0 else math.inf
    with np.errstate(all='ignore'):
        cov = sigma ** 2 * np.linalg.pinv(jac.T @ jac)
    std = np.sqrt(np.abs(np.diag(cov)))
    diagnostics = dict(bound.diagnostics)
    diagnostics.update({'chi2_drop': float(drop), 'model_mismatch': bool(
        drop > params.mismatch_chi2 and abs(x[1] / structure.omega_2_ratio - 1.0)
        > _RATIO_REPORT_TOL), 'free_omega_1_rad_s': float(x[0]),
        'free_omega_2_ratio': float(x[1]), 'free_gain_ratio': gain / structure.gain_n_m_per_n_m,
        'gain_std_ratio': float(std[2] / structure.gain_n_m_per_n_m),
        'omega_2_ratio_std': float(std[1])})
    if not diagnostics['model_mismatch']:
        return dataclasses.replace(bound, diagnostics=diagnostics)
    diagnostics.update({'omega_1_std_rad_s': float(std[0]), 'gain_ratio': diagnostics[
        'free_gain_ratio'], 'residual_rms_n_m': math.sqrt(cost_free / moment.size)})
    return FrequencyEstimate('model_fit', float(x[0]), float(x[0] * x[1]), float(gain),
                             window.n_samples, diagnostics)


def model_mismatch(estimate: FrequencyEstimate, model: ModalModel) -> bool:
    """Whether ``estimate`` says the plant is not the model (its ratio is not the model's).

    ``model_fit`` reports the model's ratio omega_2 / omega_1 (to rounding) unless its
    consistency check found the data at odds with the model; the estimate's scalar fields,
    which are all the node graph carries, thus hold the verdict.
    """
    omega = model.flexible_omega_rad_s
    if omega.size < 2:
        return False
    ratio = estimate.omega_2_rad_s / estimate.omega_1_rad_s
    return abs(ratio / float(omega[1] / omega[0]) - 1.0) > _RATIO_REPORT_TOL


ESTIMATORS: dict[str, Callable[[EstimationWindow, ModalModel, EstimatorParams],
                               FrequencyEstimate]] = {'etfe': etfe, 'model_fit': model_fit}


#: The estimator names, in registry order.
ESTIMATOR_NAMES = tuple(ESTIMATORS)


def check_estimator(name: str, what: str = 'estimator.name') -> None:
    """Refuse an estimator name that is not in :data:`ESTIMATORS`, naming ``what``."""
    check_choice(what, name, ESTIMATORS)


def estimate(name: str | None, window: EstimationWindow, model: ModalModel,
             params: EstimatorParams) -> FrequencyEstimate:
    """Run the estimator ``name`` (``params.name`` if None) from ``ESTIMATORS``.

    Raises
    ------
    ValueError
        If the name is not a key of ``ESTIMATORS`` (the message lists them), or the estimator
        refuses the window.
    """
    name = params.name if name is None else name
    check_choice('estimator.name', name, ESTIMATORS)
    return ESTIMATORS[name](window, model, params)


def crb_omega_1(window_or_length: EstimationWindow | int, omega_1_rad_s: float,
                model: ModalModel, noise_std_n_m: float | None = None,
                torque_n_m: float | np.ndarray | None = None, dt_s: float | None = None,
                gain_prior_ratio: float | None = None,
                static_gain_n_m_per_n_m: float | None = None) -> float:
    """Cramer-Rao bound on the standard deviation of omega_1 from a window [rad/s].

    Same assumptions as :func:`model_fit` (see the module docstring): unknowns omega_1 and the
    static gain ``g``, white Gaussian noise, and a Gaussian prior of relative std
    ``gain_prior_ratio`` on ``g`` counted as Bayesian information ``1 / (p g0)^2``. The
    Fisher matrix is evaluated at ``omega_1_rad_s`` and the true gain.

    Parameters
    ----------
    window_or_length : EstimationWindow or int
        A window (its torque, dt and noise are used) or a number of samples N >= 8.
    omega_1_rad_s : float
        True first modal frequency [rad/s].
    model : ModalModel
        The model (ratios, shares, damping, model gain ``g0``).
    noise_std_n_m : float, optional
        Noise std [N m]; required with a length, overrides the window's otherwise.
    torque_n_m : float or array_like, optional
        Torque held from the onset, a constant or one value per sample [N m]; required with a
        length.
    dt_s : float, optional
        Sample period [s]; required with a length.
    gain_prior_ratio : float, optional
        Relative std of the gain prior (0: gain known) [-]; default
        ``EstimatorParams().gain_prior_ratio``.
    static_gain_n_m_per_n_m : float, optional
        True static gain [N m / N m]; default the model's ``sum(mu)``.

    Returns
    -------
    float
        The bound [rad/s]; 0 without noise.
    """
    if isinstance(window_or_length, EstimationWindow):
        window = window_or_length
        torque, dt_s = window.torque_n_m, window.dt_s
        noise_std_n_m = window.noise_std_n_m if noise_std_n_m is None else noise_std_n_m
    else:
        length = window_or_length
        if isinstance(length, bool) or not isinstance(length, (int, np.integer)):
            raise ValueError(f'window_or_length = {length!r} is neither an EstimationWindow '
                             f'nor an integer; allowed range [{MIN_WINDOW_SAMPLES}, inf)')
        for name, value in (('noise_std_n_m', noise_std_n_m), ('torque_n_m', torque_n_m),
                            ('dt_s', dt_s)):
            if value is None:
                raise ValueError(f'{name} is required when window_or_length is a length')
        check_range('window_or_length', length, MIN_WINDOW_SAMPLES, None)
        torque = _vector('torque_n_m', np.broadcast_to(np.asarray(torque_n_m, dtype=float),
                                                       (int(length),)))
    check_range('dt_s', dt_s, 0.0, None, low_open=True)
    check_range('noise_std_n_m', noise_std_n_m, 0.0, None)
    check_range('omega_1_rad_s', omega_1_rad_s, 0.0, None, low_open=True)
    prior = EstimatorParams().gain_prior_ratio if gain_prior_ratio is None else gain_prior_ratio
    check_range('gain_prior_ratio', prior, 0.0, None)
    structure = _structure(model)
    gain = structure.gain_n_m_per_n_m if static_gain_n_m_per_n_m is None \
        else static_gain_n_m_per_n_m
    check_range('static_gain_n_m_per_n_m', gain, 0.0, None, low_open=True)
    steps = _torque_steps('torque_n_m', torque)
    z, dz = _response(np.array([float(omega_1_rad_s)]), steps, float(dt_s), structure,
                      derivative=True)
    weight = _gain_weight(float(noise_std_n_m), prior, structure.gain_n_m_per_n_m)
    return _omega_1_std(z[0], dz[0], gain, float(noise_std_n_m), weight)
