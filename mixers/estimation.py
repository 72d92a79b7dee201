"""Per-motor effectiveness implied by an allocator estimate."""

from __future__ import annotations

import numpy as np


def effectiveness_from_theta(M: np.ndarray, theta_hat: np.ndarray) -> np.ndarray:
    """Least-squares Lambda diagonal from ``M Lambda (M^+ + theta_hat) = I``.

    With ``G = M^+ + theta_hat`` (l x n), ``M Lambda G = sum_i lambda_i m_i g_i^T``
    (m_i column i of M, g_i row i of G) is linear in lambda, so the n^2
    equations are solved for the l unknowns by least squares (minimum norm
    where the data do not determine every motor, e.g. opposite rotors of a
    hexacopter whose columns of M are negatives of each other).

    Parameters
    ----------
    M : ndarray, shape (n, l)
    theta_hat : ndarray, shape (l, n)

    Returns
    -------
    ndarray, shape (l,)
        Estimated effectiveness per motor (1 = nominal).
    """
    return effectiveness_from_allocation(M, np.linalg.pinv(M) + theta_hat)


def effectiveness_from_allocation(M: np.ndarray, G: np.ndarray) -> np.ndarray:
    """Least-squares Lambda diagonal from ``M Lambda G = I`` for any allocation matrix G.

    Parameters
    ----------
    M : ndarray, shape (n, l)
    G : ndarray, shape (l, n)
        E.g. ``M^+ + theta_hat``, or an autopilot's factor table in its normalised units.

    Returns
    -------
    ndarray, shape (l,)
    """
    n, l = M.shape
    basis = np.empty((n * n, l))
    for i in range(l):
        basis[:, i] = np.outer(M[:, i], G[i]).ravel()
    solution, *_ = np.linalg.lstsq(basis, np.eye(n).ravel(), rcond=None)
    return solution
