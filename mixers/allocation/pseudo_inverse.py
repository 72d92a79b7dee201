"""Static pseudo-inverse allocation, ``u = M_v^+ v`` (the baseline, eq. (4) with theta_hat = 0).

Registered as ``pseudo_inverse`` (:mod:`mixers.allocation.registry`).
"""

from __future__ import annotations

import numpy as np

from ..design import check_effectiveness_matrix


class PseudoInverseAllocator:
    """Least-norm allocation ``u = M_v^+ v``.

    Parameters
    ----------
    M : ndarray, shape (n_v, l)
        Virtual effectiveness matrix (``M`` or ``M_T``), full row rank.
    """

    def __init__(self, M: np.ndarray) -> None:
        M = check_effectiveness_matrix(M)
        self._pinv = np.linalg.pinv(M)
        self._zeros = np.zeros_like(self._pinv)

    @property
    def desaturates(self) -> bool:
        """The controller clips ``u`` to the motor limits (see :class:`~mixers.allocation.base.Allocator`)."""
        return False

    @property
    def unallocated(self) -> np.ndarray:
        return self._zeros[:0, 0]

    @property
    def axis_count(self) -> int:
        return self._pinv.shape[1]

    @property
    def motor_count(self) -> int:
        return self._pinv.shape[0]

    @property
    def learning_rate(self) -> float:
        """A static allocator does not learn: 0."""
        return 0.0

    @property
    def theta_hat(self) -> np.ndarray:
        return self._zeros.copy()

    def allocate(self, v_d: np.ndarray, out: np.ndarray) -> np.ndarray:
        return self._pinv.dot(v_d, out)  # np.matmul's BLAS call, half its overhead

    def adapt(self, eps: np.ndarray, v_prev: np.ndarray, normaliser: float | np.ndarray,
              where: np.ndarray | None = None) -> None:
        """The baseline does not learn."""

    def interrupt(self) -> None:
        """Nothing learns, nothing to restart."""

    def reset(self) -> None:
        """Nothing to forget."""

    def restore(self, theta_hat: np.ndarray) -> None:
        """A static allocator has no estimate; a saved one is ignored."""
