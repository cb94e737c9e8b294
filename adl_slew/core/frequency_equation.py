"""Exact natural frequencies of the slewing hub + cantilever, from the PDE (Section III).

This module is the independent truth against which the assumed-modes model (eqs 23-28) is
tested: it solves the boundary-value problem of eqs (19)-(22) exactly, without modes.

Model and derivation
--------------------
A rigid hub of inertia I_r and radius L turns by theta(t) in a plane; a uniform
Euler-Bernoulli beam (length l, rigidity EI, mass per length rho) is clamped to its rim and may
carry a point mass m_t with rotary inertia J_t at its tip.  Let x in [0, l] run from the root
(xi = L + x in the paper) and w(x, t) = (L + x) theta + eta be the inertial transverse
displacement (small angles).  The clamp gives w(0) = L theta, w'(0) = theta; w'' = eta''.

Energies (eq 19, plus the tip body) and the work of the torque T::

    K = I_r theta_t^2 / 2 + int rho w_t^2 / 2 dx + m_t w_t(l)^2 / 2 + J_t w_t'(l)^2 / 2
    U = int EI w''^2 / 2 dx,        dW = T dtheta

Hamilton's principle, after integrating int EI w'' dw'' dx by parts twice, with
dw(0) = L dtheta and dw'(0) = dtheta::

    0 = int (-rho w_tt - EI w'''') dw dx
        + [EI w''(0) - L EI w'''(0) - I_r theta_tt + T] dtheta
        - [EI w''(l) + J_t w_tt'(l)] dw'(l) + [EI w'''(l) - m_t w_tt(l)] dw(l)

so that EI w'''' + rho w_tt = 0 (eq 21), I_r theta_tt = T + EI w''(0) - L EI w'''(0) (eq 20
after using eq 21), EI w''(l) = -J_t w_tt'(l) and EI w'''(l) = m_t w_tt(l) (eq 22b for a bare
tip).  For free vibration w = X(x) e^{i omega t}, theta = Theta e^{i omega t},
b^4 = rho omega^2 / EI and s = b l::

    X(0) = L Theta,  X'(0) = Theta,  EI X''(0) - L EI X'''(0) + I_r omega^2 Theta = 0,
    EI X''(l) = J_t omega^2 X'(l),  EI X'''(l) = -m_t omega^2 X(l).

X is a combination of four solutions of X'''' = b^4 X, so these are five homogeneous equations
in five unknowns; the natural frequencies are the roots s of the 5x5 determinant.  Holding
the hub (``clamped_frequencies``) replaces the hub equation by Theta = 0.  In units of the
beam (lambda = L / l, mu = I_r / (rho l^3), m = m_t / (rho l), j = J_t / (rho l^3)) the rows,
with the unknowns being the four amplitudes and l Theta, are::

    X(0) - lambda (l Theta) = 0                         (X^(k) in units of b^k)
    s X'(0) - (l Theta) = 0
    X''(0) - lambda s X'''(0) + mu s^2 (l Theta) = 0    (divided by s^2)
    X''(l) - j s^3 X'(l) = 0
    X'''(l) + m s X(l) = 0

Numerics
--------
cosh/sinh grow like e^s, so dividing their columns by cosh(s) leaves two nearly parallel
columns at high modes.  Above ``_S_SWITCH`` the basis is e^{b(x - l)}, e^{-bx}, cos bx, sin bx
instead: every entry is bounded by one and the change of basis has a non-zero determinant
-e^s / 2, so the roots are unchanged and no pole is introduced.  At small s those functions
become nearly equal, so below ``_S_SWITCH`` the Krylov-Duncan functions S, T, U, V (values
1, z, z^2/2, z^3/6 to leading order, summed as power series) are used.  Each row is divided
by its largest entry (a positive factor, which keeps the sign of the determinant).  Roots are
bracketed by sign changes on a fine grid in s within one basis and refined by Brent's method
(``numerics.find_root``); each root is accepted only if the smallest singular value of the
normalised matrix is ~0, which rejects a sign change that is not a root.  The rigid mode
(s = 0) is never bracketed because the grid starts at ``_S_MIN``; this misses a first mode
only for a tip mass above ~1e12 beam masses (s_1 ~ (3 rho l / m_t)^(1/4) < ``_S_MIN``).
"""
from __future__ import annotations

import math
from numbers import Integral

import numpy as np

from adl_slew.core.numerics import find_root
from adl_slew.core.params import PlantParams

_S_MIN = 1e-3
_S_SWITCH = 2.0
_N_SMALL_GRID = 1000
_GRID_STEP = math.pi / 128.0
_SIGMA_TOL = 1e-8
_KRYLOV_TERMS = 9


def _krylov_values(s: np.ndarray) -> np.ndarray:
    """S, T, U, V(s) = sum_k s^(4k + r) / (4k + r)! for r = 0..3, shape (N, 4)."""
    values = np.zeros((s.size, 4))
    for r in range(4):
        for k in range(_KRYLOV_TERMS):
            power = 4 * k + r
            values[:, r] += s ** power / math.factorial(power)
    return values


def _boundary_derivatives(s: np.ndarray, krylov: bool) -> tuple[np.ndarray, np.ndarray]:
    """Derivatives d^k phi_j / dz^k (z = b x) of the basis at the root and the tip.

    Returns two arrays of shape (N, 4, 4) indexed [point, order k, basis function j].
    """
    n_s = s.size
    if krylov:
        # S' = V, T' = S, U' = T, V' = U, so order k of function r is Krylov function
        # (r - k) mod 4; at z = 0 the matrix of derivatives is the identity.
        root = np.broadcast_to(np.eye(4), (n_s, 4, 4)).copy()
        values = _krylov_values(s)
        tip = np.empty((n_s, 4, 4))
        for k in range(4):
            for r in range(4):
                tip[:, k, r] = values[:, (r - k) % 4]
        return root, tip

    def exponential_basis(z: np.ndarray, decay_up: np.ndarray) -> np.ndarray:
        out = np.empty((n_s, 4, 4))
        sign = np.array([1.0, -1.0, 1.0, -1.0])
        cos, sin = np.cos(z), np.sin(z)
        out[:, :, 0] = decay_up[:, None]                  # e^{z - s}
        out[:, :, 1] = np.exp(-z)[:, None] * sign         # e^{-z}
        out[:, :, 2] = np.stack([cos, -sin, -cos, sin], axis=1)
        out[:, :, 3] = np.stack([sin, cos, -sin, -cos], axis=1)
        return out

    zero = np.zeros(n_s)
    return exponential_basis(zero, np.exp(-s)), exponential_basis(s, np.ones(n_s))


def _frequency_matrices(s: np.ndarray, plant: PlantParams, clamped: bool,
                        krylov: bool) -> np.ndarray:
    """Row-normalised 5x5 boundary matrices at the dimensionless frequencies ``s``."""
    l_m = plant.beam_length_m
    rho = plant.mass_per_length_kg_m
    lam = plant.hub_radius_m / l_m
    mu = plant.hub_inertia_kg_m2 / (rho * l_m ** 3)
    m_tip = plant.tip_mass_kg / (rho * l_m)
    j_tip = plant.tip_inertia_kg_m2 / (rho * l_m ** 3)
    root, tip = _boundary_derivatives(s, krylov)
    ones = np.ones_like(s)
    matrix = np.zeros((s.size, 5, 5))
    matrix[:, 0, :4] = root[:, 0]
    matrix[:, 0, 4] = -lam
    matrix[:, 1, :4] = s[:, None] * root[:, 1]
    matrix[:, 1, 4] = -ones
    if clamped:
        matrix[:, 2, 4] = ones
    else:
        matrix[:, 2, :4] = root[:, 2] - lam * s[:, None] * root[:, 3]
        matrix[:, 2, 4] = mu * s ** 2
    matrix[:, 3, :4] = tip[:, 2] - j_tip * s[:, None] ** 3 * tip[:, 1]
    matrix[:, 4, :4] = tip[:, 3] + m_tip * s[:, None] * tip[:, 0]
    return matrix / np.abs(matrix).max(axis=2, keepdims=True)


def _roots_in(grid: np.ndarray, plant: PlantParams, clamped: bool, krylov: bool
              ) -> list[float]:
    """Verified roots s of the frequency determinant on ``grid``, using one basis."""
    def det(points):
        return np.linalg.det(_frequency_matrices(np.atleast_1d(points), plant, clamped, krylov))

    values = det(grid)
    candidates = list(grid[values == 0.0])
    for i in np.flatnonzero(values[:-1] * values[1:] < 0.0):
        candidates.append(find_root(lambda x: det(x)[0], grid[i], grid[i + 1], xtol=1e-15,
                                    rtol=4.0 * np.finfo(float).eps))
    roots = []
    for root in sorted(candidates):
        sigma = np.linalg.svd(_frequency_matrices(np.array([root]), plant, clamped, krylov),
                              compute_uv=False)[0]
        if sigma[-1] <= _SIGMA_TOL * sigma[0]:
            roots.append(float(root))
    return roots


def _dimensionless_roots(plant: PlantParams, n: int, clamped: bool) -> np.ndarray:
    """First ``n`` roots s = b l > 0 of the frequency determinant, ascending."""
    if isinstance(n, bool) or not isinstance(n, Integral) or n < 1:
        raise ValueError(f'n = {n!r} is not allowed; n must be an integer >= 1')
    small = np.geomspace(_S_MIN, _S_SWITCH, _N_SMALL_GRID)
    roots = _roots_in(small, plant, clamped, krylov=True)
    low = _S_SWITCH
    span = (n + 2) * math.pi
    while len(roots) < n:
        grid = np.arange(low, low + span + _GRID_STEP, _GRID_STEP)
        # A root on a shared end point (the switch or a chunk boundary) is found twice.
        roots += [r for r in _roots_in(grid, plant, clamped, krylov=False)
                  if not roots or r > roots[-1] * (1.0 + 1e-12)]
        low = grid[-1]
    return np.array(roots[:n])


def _omega_from_s(plant: PlantParams, s: np.ndarray) -> np.ndarray:
    """omega = (b l)^2 sqrt(EI / (rho l^4)) [rad/s]."""
    return s ** 2 * math.sqrt(plant.flexural_rigidity_n_m2 / plant.mass_per_length_kg_m) \
        / plant.beam_length_m ** 2


def free_hub_frequencies(plant: PlantParams, n: int) -> np.ndarray:
    """Natural frequencies of the free hub + beam system (eqs 20-22, exact).

    Parameters
    ----------
    plant : PlantParams
        Beam, hub and tip-body parameters; torque, damping and ``n_modes`` are not used.
    n : int
        Number of frequencies wanted, >= 1.

    Returns
    -------
    omega_rad_s : numpy.ndarray
        The first ``n`` non-zero natural frequencies [rad/s], ascending; the rigid-body mode
        (omega = 0) is excluded.

    Raises
    ------
    ValueError
        If ``n`` is not an integer >= 1.
    """
    return _omega_from_s(plant, _dimensionless_roots(plant, n, clamped=False))


def clamped_frequencies(plant: PlantParams, n: int) -> np.ndarray:
    """Natural frequencies of the beam with the hub held fixed (cantilever with tip body).

    Parameters
    ----------
    plant : PlantParams
        Beam and tip-body parameters; the hub inertia and radius do not matter.
    n : int
        Number of frequencies wanted, >= 1.

    Returns
    -------
    omega_rad_s : numpy.ndarray
        The first ``n`` natural frequencies [rad/s], ascending.

    Raises
    ------
    ValueError
        If ``n`` is not an integer >= 1.
    """
    return _omega_from_s(plant, _dimensionless_roots(plant, n, clamped=True))
