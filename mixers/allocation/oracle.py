"""The oracle allocation: the pseudo-inverse of the true effectiveness, ``u = (M_v Lambda)^+ v``.

Registered as ``oracle`` (:mod:`mixers.allocation.registry`). No vehicle knows Lambda; a simulation
does, and tells this allocator through :meth:`OracleAllocator.set_effectiveness` at every step, which
gives the upper bound any allocation could reach with the same feedback (baselines.md's R1: "the
oracle allocator (true B), as an upper bound"). It learns nothing and is never flown live.
"""

from __future__ import annotations

import numpy as np

from ..design import check_effectiveness_matrix

_NOTHING = np.zeros(0)


class OracleAllocator:
    """``u = (M_v diag(lambda))^+ v`` with the true ``lambda`` (l,) set by the simulation.

    Parameters
    ----------
    M_v : ndarray, shape (n_v, l)
        Nominal virtual effectiveness (``M`` or ``M_T``).
    """

    def __init__(self, M_v: np.ndarray) -> None:
        self._M_v = check_effectiveness_matrix(M_v)
        self._effectiveness = np.ones(self._M_v.shape[1])
        self._pinv = np.linalg.pinv(self._M_v)
        self._zeros = np.zeros_like(self._pinv)

    def set_effectiveness(self, effectiveness: np.ndarray) -> None:
        """The true Lambda diagonal (l,) in effect over the next step; a motor at 0 gets no command."""
        effectiveness = np.asarray(effectiveness, dtype=float)
        if not np.array_equal(effectiveness, self._effectiveness):
            self._effectiveness = effectiveness.copy()
            self._pinv = np.linalg.pinv(self._M_v * effectiveness[None, :])

    @property
    def desaturates(self) -> bool:
        return False

    @property
    def unallocated(self) -> np.ndarray:
        return _NOTHING

    @property
    def axis_count(self) -> int:
        return self._pinv.shape[1]

    @property
    def motor_count(self) -> int:
        return self._pinv.shape[0]

    @property
    def learning_rate(self) -> float:
        return 0.0

    @property
    def theta_hat(self) -> np.ndarray:
        """The correction to the nominal pseudo-inverse that the oracle applies: ``(M_v Lambda)^+ - M_v^+``."""
        return self._pinv - np.linalg.pinv(self._M_v)

    def allocate(self, v_d: np.ndarray, out: np.ndarray) -> np.ndarray:
        return self._pinv.dot(v_d, out)

    def adapt(self, eps: np.ndarray, v_prev: np.ndarray, normaliser: float | np.ndarray,
              where: np.ndarray | None = None) -> None:
        """Knows the truth: nothing to learn."""

    def interrupt(self) -> None:
        """Nothing learns."""

    def reset(self) -> None:
        """Keeps the effectiveness the simulation last set."""

    def restore(self, theta_hat: np.ndarray) -> None:
        """A saved estimate means nothing to the oracle."""
