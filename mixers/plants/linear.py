"""The paper's linear rate model, eq. (7) with (20): ``x(k+1) = A x(k) + B M Lambda u(k)``."""

from __future__ import annotations

import numpy as np


class LinearRatePlant:
    """Discrete linear rate dynamics at the control rate.

    Parameters
    ----------
    A, B : ndarray, shape (n, n)
    M : ndarray, shape (n, l)
    x0 : ndarray, shape (n,), optional
        Initial rates (rad/s), zero by default.
    """

    def __init__(self, *, A: np.ndarray, B: np.ndarray, M: np.ndarray, x0: np.ndarray | None = None) -> None:
        self.A = np.asarray(A, dtype=float)
        self.B = np.asarray(B, dtype=float)
        self.M = np.asarray(M, dtype=float)
        self.x = np.zeros(self.A.shape[0]) if x0 is None else np.asarray(x0, dtype=float).copy()

    @property
    def rates_rad_s(self) -> np.ndarray:
        return self.x.copy()

    def step(self, u: np.ndarray, effectiveness: np.ndarray) -> None:
        self.x = self.A @ self.x + self.B @ (self.M @ (np.asarray(effectiveness) * np.asarray(u)))
