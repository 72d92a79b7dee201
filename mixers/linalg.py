"""Small array helpers shared by the laws, for one member (shape (n,)) or a batch (shape (..., n)).

One member goes through ``ndarray.dot`` (the BLAS call of ``np.matmul``, at half its call
overhead); a batch through ``np.matmul`` over the leading axes. Either way the sum of each row
is taken in the same order, so a batch member and the single run agree to rounding.
"""

from __future__ import annotations

import numpy as np


def matvec(A: np.ndarray, x: np.ndarray, out: np.ndarray) -> np.ndarray:
    """``out = A x`` for ``A`` (m, n) shared, or (..., m, n) per member, and ``x`` (..., n)."""
    if x.ndim == 1 and A.ndim == 2:
        return A.dot(x, out)
    if A.ndim == 2:
        return np.matmul(x, A.T, out=out)
    out[...] = np.matmul(A, x[..., None])[..., 0]
    return out


def quadratic_form(P: np.ndarray, e: np.ndarray) -> np.ndarray | float:
    """``e^T P e`` for ``e`` (..., n): a float for one member, shape (...) for a batch."""
    if e.ndim == 1:
        return float(e.dot(P).dot(e))
    return np.einsum("...i,ij,...j->...", e, P, e)
