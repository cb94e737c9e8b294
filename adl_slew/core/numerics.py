"""Small numerical routines on numpy alone: a bounded minimiser, a root finder, and the
generalised symmetric eigenproblem.

Why not scipy: ``scipy.optimize`` and ``scipy.linalg`` cost about 0.5-1 s to import, more than
a whole offline maneuver, and every node process, every ``adl-slew`` command and every sweep
worker imported them for three calls (``minimize_scalar``, ``brentq``, ``eigh``). These are
the textbook algorithms those calls implement, with the same stopping rules, so that the
results agree with scipy's to the tolerance asked for (``test/test_numerics.py`` compares
them on the package's own calls and on edge cases).

``minimize_bounded``
    Brent's minimiser on an interval (golden-section search with parabolic interpolation;
    R. P. Brent, *Algorithms for Minimization without Derivatives*, 1973, ch. 5), as
    ``scipy.optimize.minimize_scalar(method='bounded')``: stops when the bracket around the
    best point is within ``2 (sqrt(eps) |x| + xatol / 3)``.
``find_root``
    Brent's root finder (inverse quadratic interpolation, secant and bisection on a sign
    change; Brent 1973, ch. 4), as ``scipy.optimize.brentq``: stops when the bracket is
    shorter than ``xtol + rtol |x|``.
``eigh_generalized``
    ``K v = lambda M v`` for symmetric K and symmetric positive definite M by the Cholesky
    factor of M, as ``scipy.linalg.eigh(K, M)``: ascending eigenvalues, eigenvectors
    normalised to ``v^T M v = 1`` (signs are arbitrary, as in LAPACK).
``gauss_legendre``
    Gauss-Legendre nodes and weights by Newton's method on the Legendre recurrence, as
    ``numpy.polynomial.legendre.leggauss``, whose eigenproblem of the companion matrix takes
    40-60 ms for the plant's 600 points on one BLAS thread and 120-370 ms with two threads
    on a busy machine, against ~15 ms here, and whose weights are less accurate (up to 2e-10
    relative at 600 points, against ~1e-15).
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

_SQRT_EPS = math.sqrt(np.finfo(float).eps)
_EPS = np.finfo(float).eps
# Golden-section fraction (3 - sqrt 5) / 2 of Brent's minimiser.
_GOLDEN = 0.5 * (3.0 - math.sqrt(5.0))


def minimize_bounded(func: Callable[[float], float], low: float, high: float,
                     xatol: float = 1e-5, max_evaluations: int = 500) -> tuple[float, float]:
    """Minimise a scalar function on ``[low, high]`` by Brent's method.

    Parameters
    ----------
    func : callable
        ``func(x) -> float``; evaluated only strictly inside the interval.
    low, high : float
        The interval, ``low < high``.
    xatol : float
        Absolute tolerance on x; the search stops when the bracket around the best point is
        within ``2 (sqrt(eps) |x| + xatol / 3)`` of it, the rule of
        ``scipy.optimize.minimize_scalar(method='bounded', options={'xatol': xatol})``.
    max_evaluations : int
        Largest number of function evaluations.

    Returns
    -------
    x : float
        The best point found (a local minimum for a unimodal function).
    fx : float
        ``func(x)``.

    Raises
    ------
    ValueError
        If the interval is empty or not finite, or ``xatol`` is negative.
    """
    low, high = float(low), float(high)
    if not (math.isfinite(low) and math.isfinite(high) and low < high):
        raise ValueError(f'bounds ({low!r}, {high!r}) must be finite with low < high')
    if not xatol >= 0.0:
        raise ValueError(f'xatol = {xatol!r} is out of range; allowed range [0, inf)')
    a, b = low, high
    # x: best point so far, w: second best, v: the previous w.
    x = w = v = a + _GOLDEN * (b - a)
    fx = fw = fv = float(func(x))
    step = 0.0      # the step taken last
    previous = 0.0  # the step before it: a parabolic step must be shorter than half of it
    evaluations = 1
    while evaluations < max_evaluations:
        middle = 0.5 * (a + b)
        tol = _SQRT_EPS * abs(x) + xatol / 3.0
        if abs(x - middle) <= 2.0 * tol - 0.5 * (b - a):
            break
        parabolic = False
        if abs(previous) > tol:
            # The vertex of the parabola through (v, fv), (w, fw), (x, fx), as x + p / q.
            r = (x - w) * (fx - fv)
            q = (x - v) * (fx - fw)
            p = (x - v) * q - (x - w) * r
            q = 2.0 * (q - r)
            if q > 0.0:
                p = -p
            else:
                q = -q
            # Accept it only inside the bracket and if it moves less than half the step
            # before last (otherwise the parabola is not converging).
            if abs(p) < abs(0.5 * q * previous) and q * (a - x) < p < q * (b - x):
                previous, step = step, p / q
                parabolic = True
                if (x + step - a) < 2.0 * tol or (b - x - step) < 2.0 * tol:
                    step = tol if middle >= x else -tol
        if not parabolic:
            previous = (b - x) if x < middle else (a - x)
            step = _GOLDEN * previous
        # Never evaluate closer than tol to x.
        u = x + (step if abs(step) >= tol else math.copysign(tol, step) if step else tol)
        fu = float(func(u))
        evaluations += 1
        if fu <= fx:
            if u < x:
                b = x
            else:
                a = x
            v, fv, w, fw, x, fx = w, fw, x, fx, u, fu
        else:
            if u < x:
                a = u
            else:
                b = u
            if fu <= fw or w == x:
                v, fv, w, fw = w, fw, u, fu
            elif fu <= fv or v == x or v == w:
                v, fv = u, fu
    return x, fx


def find_root(func: Callable[[float], float], low: float, high: float,
              xtol: float = 2e-12, rtol: float = 4.0 * _EPS, max_iterations: int = 100
              ) -> float:
    """A root of ``func`` in ``[low, high]``, where it changes sign, by Brent's method.

    Parameters
    ----------
    func : callable
        ``func(x) -> float``, continuous, with ``func(low)`` and ``func(high)`` of opposite
        signs (or one of them zero).
    low, high : float
        The bracket.
    xtol, rtol : float
        Stops when the bracket around the root is shorter than ``xtol + rtol |x|``, the
        rule of ``scipy.optimize.brentq``; ``rtol`` >= 4 eps.
    max_iterations : int
        Largest number of iterations.

    Returns
    -------
    float
        The root (an end point where ``func`` is exactly zero).

    Raises
    ------
    ValueError
        If ``func`` has the same sign at both ends, a tolerance is out of range, or the
        iterations run out.
    """
    if not xtol > 0.0:
        raise ValueError(f'xtol = {xtol!r} is out of range; allowed range (0, inf)')
    if not rtol >= 4.0 * _EPS:
        raise ValueError(f'rtol = {rtol!r} is out of range; allowed range [{4.0 * _EPS}, inf)')
    a, b = float(low), float(high)
    fa, fb = float(func(a)), float(func(b))
    if fa == 0.0:
        return a
    if fb == 0.0:
        return b
    if (fa > 0.0) == (fb > 0.0):
        raise ValueError(f'func({a!r}) = {fa!r} and func({b!r}) = {fb!r} have the same sign; '
                         'the bracket must hold a sign change')
    # b: the best estimate, c: the other end of the bracket (func(b), func(c) of opposite
    # signs), a: the previous b.
    c, fc = a, fa
    step = previous = b - a
    for _ in range(max_iterations):
        if abs(fc) < abs(fb):
            # Keep b the end with the smaller residual.
            a, b, c = b, c, b
            fa, fb, fc = fb, fc, fb
        tol = 0.5 * (xtol + rtol * abs(b))
        half = 0.5 * (c - b)
        if fb == 0.0 or abs(half) < tol:
            return b
        if abs(previous) >= tol and abs(fa) > abs(fb):
            s = fb / fa
            if a == c:
                # Secant through a and b.
                p = 2.0 * half * s
                q = 1.0 - s
            else:
                # Inverse quadratic interpolation through a, b and c.
                q_ac, r_bc = fa / fc, fb / fc
                p = s * (2.0 * half * q_ac * (q_ac - r_bc) - (b - a) * (r_bc - 1.0))
                q = (q_ac - 1.0) * (r_bc - 1.0) * (s - 1.0)
            if p > 0.0:
                q = -q
            else:
                p = -p
            # Interpolate only if the point falls well inside the bracket and the steps
            # shrink fast enough; otherwise bisect.
            if 2.0 * p < min(3.0 * half * q - abs(tol * q), abs(previous * q)):
                previous, step = step, p / q
            else:
                previous = step = half
        else:
            previous = step = half
        a, fa = b, fb
        b += step if abs(step) > tol else math.copysign(tol, half)
        fb = float(func(b))
        if (fb > 0.0) == (fc > 0.0):
            # The sign change is now between a and b.
            c, fc = a, fa
            step = previous = b - a
    raise ValueError(f'no convergence in {max_iterations} iterations on [{low!r}, {high!r}]')


def eigh_generalized(stiffness: np.ndarray, mass: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues and vectors of ``K v = lambda M v``, K symmetric, M symmetric positive
    definite.

    With the Cholesky factor ``M = L L^T`` the problem is the standard symmetric one
    ``(L^-1 K L^-T) y = lambda y``, ``v = L^-T y``; orthonormal ``y`` give ``V^T M V = I``.

    Parameters
    ----------
    stiffness : numpy.ndarray, shape (n, n)
        K (only its symmetric part is used).
    mass : numpy.ndarray, shape (n, n)
        M.

    Returns
    -------
    eigenvalues : numpy.ndarray, shape (n,)
        Ascending.
    vectors : numpy.ndarray, shape (n, n)
        Column i belongs to eigenvalue i; ``vectors.T @ mass @ vectors`` is the identity.

    Raises
    ------
    numpy.linalg.LinAlgError
        If M is not positive definite.
    """
    k = np.asarray(stiffness, dtype=float)
    lower = np.linalg.cholesky(np.asarray(mass, dtype=float))
    # The explicit inverse of L, applied on both sides: solving L X = K and then L Y = X^T
    # instead loses up to three digits on the lowest eigenvalue of a graded pencil (stiffness
    # over eight decades with a light hub: 1e-9 against 1e-14 relative on omega_1).
    inverse = np.linalg.solve(lower, np.eye(lower.shape[0]))
    standard = inverse @ (0.5 * (k + k.T)) @ inverse.T
    eigenvalues, y = np.linalg.eigh(0.5 * (standard + standard.T))
    return eigenvalues, inverse.T @ y


def gauss_legendre(points: int) -> tuple[np.ndarray, np.ndarray]:
    """Nodes and weights of the ``points``-point Gauss-Legendre rule on [-1, 1].

    The nodes are the roots of the Legendre polynomial P_n, found by Newton's method from
    ``cos(pi (i - 1/4) / (n + 1/2))`` with P_n and P_n' from the three-term recurrence; the
    weights are ``2 / ((1 - x^2) P_n'(x)^2)``. Both are made exactly symmetric about 0.

    Parameters
    ----------
    points : int
        Number of nodes n >= 1.

    Returns
    -------
    nodes : numpy.ndarray, shape (n,)
        Ascending.
    weights : numpy.ndarray, shape (n,)
        They sum to 2 (to rounding); the rule integrates polynomials of degree 2n - 1 exactly.

    Raises
    ------
    ValueError
        If ``points`` is not an integer >= 1.
    """
    if isinstance(points, bool) or not isinstance(points, (int, np.integer)) or points < 1:
        raise ValueError(f'points = {points!r} is out of range; allowed range [1, inf)')
    n = int(points)

    def legendre(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """P_n(x) and P_n'(x)."""
        before, value = np.ones_like(x), x.copy()
        for k in range(2, n + 1):
            before, value = value, ((2 * k - 1) * x * value - (k - 1) * before) / k
        if n == 1:
            before = np.ones_like(x)
        return value, n * (x * value - before) / (x * x - 1.0)

    x = np.cos(np.pi * (np.arange(1, n + 1) - 0.25) / (n + 0.5))
    for _ in range(100):
        value, slope = legendre(x)
        step = value / slope
        x = x - step
        # Quadratic convergence: once a step is at the rounding level, x is final.
        if np.abs(step).max() <= _EPS:
            break
    _, slope = legendre(x)
    weights = 2.0 / ((1.0 - x * x) * slope * slope)
    x, weights = x[::-1], weights[::-1]
    return 0.5 * (x - x[::-1]), 0.5 * (weights + weights[::-1])
