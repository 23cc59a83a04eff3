"""Discounted LQR solvers on NumPy arrays (the Rust crate ``trmrl-lqr``).

The discounted problem ``x' = A x + B u`` with stage cost ``x'Qx + u'Ru`` and discount
``gamma`` in ``(0, 1]`` has the value ``V(x) = x'Px`` with ``P`` the solution of the
discounted DARE::

    P = Q + g A'PA - g^2 A'PB (R + g B'PB)^{-1} B'PA

and the optimal control ``u = K x`` with ``K = -g (R + g B'PB)^{-1} B'PA`` (note the sign:
``K`` already contains the minus, as in the paper's DESIGN conventions). With ``gamma=1``
this is SciPy's ``solve_discrete_are(A, B, Q, R)``.

Inputs are converted to float64 arrays; a wrong shape, a non-finite entry, an ``R`` that
is not positive definite or a ``gamma`` outside ``(0, 1]`` raises :class:`ValueError`; a
system that no controller stabilizes raises :class:`NotStabilizableError`, a diverging
Lyapunov sum :class:`UnstableError` (both subclasses of :class:`ValueError`). The solvers
release the GIL while they compute.
"""

from __future__ import annotations

import numpy as np

from . import _native
from ._native import NoConvergenceError, NotStabilizableError, UnstableError

__all__ = [
    "solve_dare",
    "solve_dare_warm",
    "solve_lyapunov",
    "is_stabilizable",
    "spectral_radius",
    "NotStabilizableError",
    "UnstableError",
    "NoConvergenceError",
]


def _matrix(x, name: str) -> np.ndarray:
    try:
        m = np.ascontiguousarray(x, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name} must be a matrix of numbers: {e}") from None
    if m.ndim == 1 and m.size == 1:
        m = m.reshape(1, 1)
    if m.ndim != 2:
        raise ValueError(f"{name} must be 2-dimensional, got shape {m.shape}")
    return m


def solve_dare(a, b, q, r, gamma: float = 1.0):
    """Solves the discounted DARE from scratch (structure-preserving doubling).

    Returns ``(p, gain, residual)``: the cost-to-go matrix ``P`` (n x n), the gain ``K``
    (m x n, ``u = K x``) and the relative residual ``||DARE(P) - P||_F / ||P||_F``.
    """
    return _native.solve_dare(
        _matrix(a, "A"), _matrix(b, "B"), _matrix(q, "Q"), _matrix(r, "R"), float(gamma)
    )


def solve_dare_warm(a, b, q, r, gain, gamma: float = 1.0):
    """Solves the discounted DARE by Newton-Hewer iteration from a stabilizing ``gain``
    (m x n, ``u = gain x``), e.g. the previous solution of a slowly changing model.

    Returns ``(p, gain, residual)``; raises :class:`UnstableError` if ``gain`` does not
    stabilize ``sqrt(gamma) (A + B gain)``.
    """
    return _native.solve_dare_warm(
        _matrix(a, "A"),
        _matrix(b, "B"),
        _matrix(q, "Q"),
        _matrix(r, "R"),
        _matrix(gain, "gain"),
        float(gamma),
    )


def solve_lyapunov(a, w, gamma: float = 1.0):
    """Solves ``P = W + gamma A'PA`` (squared Smith iteration).

    Returns ``(p, residual)``. SciPy's ``solve_discrete_lyapunov(a, q)`` solves
    ``X = a X a' + q``, so it equals ``solve_lyapunov(sqrt(gamma) * a.T, q)``. Raises
    :class:`UnstableError` when ``sqrt(gamma) * spectral_radius(a) >= 1``.
    """
    return _native.solve_lyapunov(_matrix(a, "A"), _matrix(w, "W"), float(gamma))


def is_stabilizable(a, b, gamma: float = 1.0) -> bool:
    """Whether ``(sqrt(gamma) A, sqrt(gamma) B)`` is stabilizable (PBH test on every mode
    with modulus at least one)."""
    return _native.is_stabilizable(_matrix(a, "A"), _matrix(b, "B"), float(gamma))


def spectral_radius(a) -> float:
    """``max |lambda_i(A)|``."""
    return _native.spectral_radius(_matrix(a, "A"))
