"""Rigid hub + Euler-Bernoulli cantilever by assumed modes, eqs (19)-(29) of the paper.

The beam deflection relative to the rotating hub frame is expanded in the clamped-free
eigenfunctions of the beam *with its tip mass* (hub held fixed), eq (23)-(24); Lagrange's
equations give ``M q'' + K q = Q T`` (eq 26) in the coordinates ``[theta, q_1 .. q_n]``.
The generalised eigenproblem of (K, M) gives the system modes of the free hub (eq 27-28):
one rigid mode (omega_0 = 0) and n flexible ones, each a decoupled 2x2 block. The plant is then
propagated exactly under a zero-order-hold torque by the closed-form solution of each block,
so any number of samples is one vectorised step ("exact at 1 kHz" for any rate).

Sign conventions (REP 103): theta is the hub angle about +z (counter-clockwise seen from
above), positive torque accelerates theta positively, and ``root_moment_n_m`` is the bending
moment the hub applies to the beam root, positive when the hub drives the beam towards +theta
(so a positive torque from rest gives a positive moment). It equals ``-EI * d2eta/dxi2`` at the
root, eta being the deflection in the hub frame.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from .numerics import eigh_generalized, find_root, gauss_legendre
from .params import PlantParams

_QUAD_POINTS = 600
# (PlantParams, dt_s) -> per-sample cos, sin, decay and time of the flexible modes.
_BASIS_CACHE: dict = {}


@dataclass(frozen=True)
class ModalModel:
    """System modes of the free hub + beam (eq 27-29), rigid mode first.

    Attributes
    ----------
    omega_rad_s : np.ndarray
        Modal frequencies [rad/s], ``omega_rad_s[0] == 0`` (rigid mode), then ascending.
    damping_ratio : float
        Modal damping ratio of the flexible modes [-].
    input_gain : np.ndarray
        b_r of eq (28b): modal acceleration per unit torque [1/(kg^0.5 m)].
    angle_gain : np.ndarray
        Hub angle per unit modal displacement [rad per modal unit].
    moment_gain : np.ndarray
        Root bending moment per unit modal displacement (row C of eq 29) [N m per modal unit].
    rigid_inertia_kg_m2 : float
        Total inertia about the slew axis (hub + beam + tip) [kg m^2].
    clamped_omega_rad_s : np.ndarray
        Frequencies of the assumed (hub-clamped) beam modes [rad/s].
    """

    omega_rad_s: np.ndarray
    damping_ratio: float
    input_gain: np.ndarray
    angle_gain: np.ndarray
    moment_gain: np.ndarray
    rigid_inertia_kg_m2: float
    clamped_omega_rad_s: np.ndarray

    @property
    def flexible_omega_rad_s(self) -> np.ndarray:
        """Flexible modal frequencies [rad/s], ascending, rigid mode left out."""
        return self.omega_rad_s[1:]

    @property
    def static_moment_gain_n_m_per_n_m(self) -> np.ndarray:
        """Static root moment of each flexible mode per unit constant torque [N m / N m].

        From rest under a constant torque T the undamped root moment is
        ``T * sum_r mu_r (1 - cos(omega_r t))`` with ``mu_r`` these values.
        """
        flex = slice(1, None)
        return self.moment_gain[flex] * self.input_gain[flex] / self.omega_rad_s[flex] ** 2

    def step_moment_n_m(self, t_s: np.ndarray, torque_n_m: float = 1.0,
                        omega_scale: float = 1.0) -> np.ndarray:
        """Undamped root moment from rest under a constant torque applied at t = 0 [N m].

        ``omega_scale`` scales every flexible frequency (an EI scale s gives sqrt(s)); the
        modal amplitudes do not change with EI, which is what makes the model ratio usable.
        """
        t = np.asarray(t_s, dtype=float)[..., None]
        omega = self.omega_rad_s[1:] * omega_scale
        return torque_n_m * ((1.0 - np.cos(omega * t)) @ self.static_moment_gain_n_m_per_n_m)


def _clamped_det(u: float, mu: float, j: float) -> float:
    """Frequency determinant of the clamped beam with tip mass/inertia, divided by cosh(u).

    With X = a (cosh - cos) + b (sinh - sin) and the tip conditions
    EI X'' = J_t w^2 X', EI X''' = -m_t w^2 X, expanding the 2x2 determinant gives
    1 + ch c + M (c sh - s ch) - J (sh c + s ch) + J M (1 - ch c) with M = mu u, J = j u^3;
    dividing by cosh keeps it free of overflow and of cancellation for high modes.
    """
    sech = 1.0 / np.cosh(u)
    th = np.tanh(u)
    c, s = np.cos(u), np.sin(u)
    m_u = mu * u
    j_u = j * u ** 3
    return sech + c + m_u * (c * th - s) - j_u * (th * c + s) + j_u * m_u * (sech - c)


def _clamped_roots(n: int, mu: float, j: float) -> np.ndarray:
    """First n roots u = beta*l of the clamped-free beam with tip mass/inertia."""
    roots = []
    grid = np.linspace(1e-3, (n + 2) * np.pi, 400 * (n + 2))
    values = _clamped_det(grid, mu, j)  # only their signs matter: each root is refined below
    for a, b, fa, fb in zip(grid[:-1], grid[1:], values[:-1], values[1:]):
        if fa == 0.0 or fa * fb < 0.0:
            roots.append(find_root(lambda u: _clamped_det(u, mu, j), a, b, xtol=1e-14,
                                   rtol=1e-15))
            if len(roots) == n:
                break
    if len(roots) < n:
        raise RuntimeError(f'found only {len(roots)} clamped beam roots of {n}')
    return np.array(roots)


def _mode_shape(u: float, mu: float, j: float, x_over_l: np.ndarray):
    """Unnormalised clamped mode shape, root curvature and tip values, without cancellation.

    X = cosh - cos - sigma (sinh - sin) written as
    e^{bx} (1 - sigma)/2 + e^{-bx} (1 + sigma)/2 - cos(bx) + sigma sin(bx), with 1 - sigma
    computed in closed form so that high modes keep full precision.
    """
    em = np.exp(-u)
    s, c = np.sin(u), np.cos(u)
    den = (np.sinh(u) + s) - j * u ** 3 * (np.cosh(u) - c)
    one_minus_sigma = (-em + s - c - j * u ** 3 * (em - c - s)) / den
    sigma = 1.0 - one_minus_sigma
    z = u * x_over_l
    ep = one_minus_sigma * np.exp(z) / 2.0
    en = (1.0 + sigma) * np.exp(-z) / 2.0
    shape = ep + en - np.cos(z) + sigma * np.sin(z)
    ep_t = one_minus_sigma * np.exp(u) / 2.0
    en_t = (1.0 + sigma) * em / 2.0
    root_curvature = 2.0 * u ** 2  # X''(0) = 2 beta^2, here per (x/l)^2
    tip_value = float(ep_t + en_t - c + sigma * s)
    tip_slope = float(u * (ep_t - en_t + s + sigma * c))
    return shape, root_curvature, tip_value, tip_slope


@functools.lru_cache(maxsize=4)
def _gauss_legendre(points: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [-1, 1], once per process (not once per plant)."""
    nodes, weights = gauss_legendre(points)
    nodes.setflags(write=False)
    weights.setflags(write=False)
    return nodes, weights


@functools.lru_cache(maxsize=64)
def modal_model(plant: PlantParams) -> ModalModel:
    """Assemble and diagonalise the assumed-modes model of ``plant`` (eq 25-28).

    Parameters
    ----------
    plant : PlantParams
        Geometry, stiffness, inertias and the number of assumed modes.

    Returns
    -------
    ModalModel
        The free-hub system modes with input, angle and root-moment gains.
    """
    ell = plant.beam_length_m
    rho = plant.mass_per_length_kg_m
    ei = plant.flexural_rigidity_n_m2
    radius = plant.hub_radius_m
    n = plant.n_modes
    mu = plant.tip_mass_kg / (rho * ell)
    j = plant.tip_inertia_kg_m2 / (rho * ell ** 3)
    roots = _clamped_roots(n, mu, j)
    beta = roots / ell
    clamped_omega = beta ** 2 * np.sqrt(ei / rho)

    nodes, weights = _gauss_legendre(_QUAD_POINTS)
    x_over_l = (nodes + 1.0) / 2.0
    dx = weights * ell / 2.0
    x = x_over_l * ell
    arm = radius + x  # distance from the slew axis [m]

    mass = np.zeros((n + 1, n + 1))
    stiff = np.zeros((n + 1, n + 1))
    moment_row = np.zeros(n + 1)
    tip_arm = radius + ell
    mass[0, 0] = (plant.hub_inertia_kg_m2 + rho * np.sum(dx * arm ** 2)
                  + plant.tip_mass_kg * tip_arm ** 2 + plant.tip_inertia_kg_m2)
    for i, u in enumerate(roots):
        shape, curv0, tip_value, tip_slope = _mode_shape(u, mu, j, x_over_l)
        tip_slope_m = tip_slope / ell
        # Normalise with the mass inner product of the clamped problem (eq 24b with tip mass).
        norm = np.sqrt(rho * np.sum(dx * shape ** 2) + plant.tip_mass_kg * tip_value ** 2
                       + plant.tip_inertia_kg_m2 * tip_slope_m ** 2)
        mass[0, i + 1] = mass[i + 1, 0] = (
            rho * np.sum(dx * arm * shape) + plant.tip_mass_kg * tip_arm * tip_value
            + plant.tip_inertia_kg_m2 * tip_slope_m) / norm
        mass[i + 1, i + 1] = 1.0
        stiff[i + 1, i + 1] = clamped_omega[i] ** 2
        # Root moment on the beam, positive when the hub drives it towards +theta: -EI eta''.
        moment_row[i + 1] = -ei * (curv0 / ell ** 2) / norm
    eigval, vectors = eigh_generalized(stiff, mass)
    # The rigid mode: K e_0 = 0, so its eigenvalue is 0 and its vector the hub rotation
    # e_0 / sqrt(M_00) exactly (the solver returns both to round-off: a rigid rotation
    # would bend the root by ~1e-15 N m).
    eigval[0] = 0.0
    vectors[:, 0] = 0.0
    vectors[0, 0] = 1.0 / np.sqrt(mass[0, 0])
    omega = np.sqrt(np.clip(eigval, 0.0, None))
    signs = np.where(vectors[0] < 0.0, -1.0, 1.0)  # make each mode's hub gain positive
    vectors = vectors * signs
    return ModalModel(omega_rad_s=omega, damping_ratio=plant.damping_ratio,
                      input_gain=vectors[0].copy(), angle_gain=vectors[0].copy(),
                      moment_gain=moment_row @ vectors,
                      rigid_inertia_kg_m2=float(mass[0, 0]),
                      clamped_omega_rad_s=clamped_omega)


@dataclass(frozen=True)
class PlantOutput:
    """Plant outputs at consecutive samples (the physical truth, before any sensor)."""

    hub_angle_rad: np.ndarray
    hub_rate_rad_s: np.ndarray
    root_moment_n_m: np.ndarray


class Plant:
    """Exact zero-order-hold simulation of the modal model, any number of samples at a time.

    The state is ``[eta_r, eta_r']`` per mode. ``advance(torque, n)`` holds the (saturated)
    torque for n samples and returns the outputs at the n samples *before* each update (the
    current sample first), which is what a DAQ reads at the start of each sample period.
    """

    def __init__(self, params: PlantParams, dt_s: float):
        self.params = params
        self.model = modal_model(params)
        self.dt_s = float(dt_s)
        self.state = np.zeros((2, self.model.omega_rad_s.size))
        m = self.model
        w = m.omega_rad_s[1:]
        # The flexible modes' constants of trajectory(), computed once (the same values).
        self._flexible = (w, w * np.sqrt(1.0 - m.damping_ratio ** 2), w ** 2,
                          m.damping_ratio * w, m.input_gain[1:])
        self._basis_arrays = None

    def reset(self) -> None:
        """Return to rest at theta = 0."""
        self.state = np.zeros_like(self.state)

    def saturate(self, torque_n_m: float) -> float:
        """Clip a torque command to the motor limit [N m]."""
        limit = self.params.max_torque_n_m
        return float(min(max(torque_n_m, -limit), limit))

    def outputs(self, states: np.ndarray) -> PlantOutput:
        """Hub angle, rate and root moment for states of shape (2, m, modes) or (2, modes)."""
        m = self.model
        return PlantOutput(hub_angle_rad=states[0] @ m.angle_gain,
                           hub_rate_rad_s=states[1] @ m.angle_gain,
                           root_moment_n_m=states[0] @ m.moment_gain)

    def _basis(self, n_samples: int):
        """cos, sin and decay of every flexible mode at t = k dt, and t and t**2, k = 0..n.

        The sample grid is the same for every call, so the transcendental functions are
        evaluated once per plant and sample period (shared by all instances) and sliced.
        """
        cached = self._basis_arrays
        if cached is None or cached[0].shape[0] <= n_samples:
            key = (self.params, self.dt_s)
            cached = _BASIS_CACHE.get(key)
            if cached is None or cached[0].shape[0] <= n_samples:
                size = max(n_samples + 1, 4096 if cached is None else 2 * cached[0].shape[0])
                m = self.model
                t = np.arange(size, dtype=float)[:, None] * self.dt_s
                w = m.omega_rad_s[1:]
                wd = w * np.sqrt(1.0 - m.damping_ratio ** 2)
                cached = (np.cos(wd * t), np.sin(wd * t), np.exp(-m.damping_ratio * w * t),
                          t[:, 0], t[:, 0] ** 2)
                if len(_BASIS_CACHE) >= 64:
                    _BASIS_CACHE.clear()
                _BASIS_CACHE[key] = cached
            self._basis_arrays = cached  # this plant's, without hashing its params again
        n = n_samples + 1
        return tuple(array[:n] for array in cached)

    def trajectory(self, torque_n_m: float, n_samples: int) -> np.ndarray:
        """States at samples 0..n (shape (2, n+1, modes)) under a held torque; no mutation."""
        u = self.saturate(torque_n_m)
        cos, sin, decay, t, t_squared = self._basis(n_samples)
        disp0, vel0 = self.state[0], self.state[1]
        w, wd, w_squared, zeta_w, b = self._flexible
        out = np.empty((2, n_samples + 1, w.size + 1))
        # Rigid mode: constant acceleration.
        acc = self.model.input_gain[0] * u
        out[0, :, 0] = disp0[0] + vel0[0] * t + 0.5 * acc * t_squared
        out[1, :, 0] = vel0[0] + acc * t
        # Flexible modes: closed-form damped oscillation about the static deflection, written
        # straight into the output (the same operations, without the temporaries' copies).
        static = b * u / w_squared
        e0 = disp0[1:] - static
        v0 = vel0[1:]
        displacement = e0 * cos
        displacement += (v0 + zeta_w * e0) / wd * sin
        velocity = v0 * cos
        velocity -= (w_squared * e0 + zeta_w * v0) / wd * sin
        if self.model.damping_ratio != 0.0:  # undamped the decay is exactly 1: its products
            displacement *= decay            # would change nothing
            velocity *= decay
        np.add(static, displacement, out=out[0, :, 1:])
        out[1, :, 1:] = velocity
        return out

    def advance(self, torque_n_m: float, n_samples: int = 1) -> PlantOutput:
        """Hold ``torque_n_m`` for ``n_samples``; return the outputs at those samples' starts."""
        states = self.trajectory(torque_n_m, n_samples)
        self.state = states[:, -1].copy()
        return self.outputs(states[:, :-1])
