"""The update law (10) of Sisson et al., once, for every path that learns.

The single run, the live loop, the batch (campaigns) and the autopilot-units table adapter
(:mod:`mixers.factor_adaptation`) all take their step through these functions; a batch passes
arrays with a leading member axis (C, ...), one member the bare shapes. The law::

    theta_hat(k+1) = theta_hat(k) - eta0 M^T B^-1 eps(k) v(k)^T / (1 + e(k)^T P e(k))        (10)

with ``eps(k) = x(k+1) - A x(k) - B v(k)`` the one-step prediction error of the plant given the
virtual command (``e(k+1) - A_r e(k)`` in the paper's reference-model form). ``G = eta0 M^T B^-1``
(l x n) is computed once per allocator (:func:`learning_gain`).

Shapes: l motors, n rate axes, n_v virtual inputs (3, or 4 with thrust); leading ``...`` = members.
"""

from __future__ import annotations

import math

import numpy as np

from ..linalg import matvec, quadratic_form


def learning_gain(eta0: float | np.ndarray, M: np.ndarray, B_inv: np.ndarray) -> np.ndarray:
    """``eta0 M^T B^-1``, shape (l, n), or (C, l, n) for per-member ``eta0`` (C,) and ``B_inv`` (C, n, n)."""
    eta0 = np.asarray(eta0, dtype=float)
    if eta0.ndim == 0 and B_inv.ndim == 2:
        return float(eta0) * M.T @ B_inv
    MT = np.swapaxes(M, -1, -2)
    return (eta0[..., None, None] * MT) @ B_inv


def normaliser(P: np.ndarray, e: np.ndarray) -> float | np.ndarray:
    """``1 + e^T P e`` for ``e(k)`` (..., n): a float for one member, shape (...) for a batch."""
    return 1.0 + quadratic_form(P, e)


def direction(gain: np.ndarray, eps: np.ndarray, normaliser_value: float | np.ndarray,
              out: np.ndarray) -> np.ndarray:
    """``G eps / nu`` (..., l) into ``out``: the row factor of the rank-one step of (10)."""
    matvec(gain, eps, out)
    if isinstance(normaliser_value, float):
        out /= normaliser_value
    else:
        out /= normaliser_value[..., None]
    return out


def rank_one_step(theta: np.ndarray, row: np.ndarray, v: np.ndarray, work: np.ndarray,
                  where: np.ndarray | None = None) -> None:
    """``theta -= row v^T`` in place (theta (..., l, n_v), row (..., l), v (..., n_v)); ``work`` like theta;
    a batch changes only the members in ``where`` (...) bool (the others keep their bits, NaN or not).

    Each entry is the single product ``row_i v_j`` (for one member as a BLAS (l, 1) x (1, n_v)
    product into ``work``, in half of ``np.multiply.outer``'s time; an exact zero stays +0.0)."""
    if theta.ndim == 2:
        row.reshape(-1, 1).dot(v.reshape(1, -1), work)
        theta -= work
        return
    np.multiply(row[..., :, None], v[..., None, :], out=work)
    if where is None:
        theta -= work
    else:
        np.subtract(theta, work, out=theta, where=where[..., None, None])


def project(theta: np.ndarray, radius: float | np.ndarray | None) -> None:
    """Scale ``theta`` back to ``||theta||_F <= radius`` in place (per member, a radius each or one for
    all); no-op without a radius."""
    if radius is None:
        return
    if theta.ndim == 2:
        flat = theta.ravel()  # np.linalg.norm's own arithmetic, sqrt(x . x), without its checks
        norm = math.sqrt(float(flat.dot(flat)))
        if norm > radius:
            theta *= radius / norm
        return
    norm = np.sqrt(np.einsum("...lv,...lv->...", theta, theta))
    over = norm > radius
    if np.any(over):
        theta[over] *= (np.broadcast_to(radius, norm.shape)[over] / norm[over])[:, None, None]
