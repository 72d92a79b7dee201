"""The paper's linear rate model, eq. (7) with (20): ``x(k+1) = A x(k) + B M Lambda u(k)``.

The moment is that of the squared speeds it is given: about hover (the paper's (20),
which leaves out the trim moment ``M Lambda w_h^2``), or absolute (which includes it).

It has no rotors, substeps or attitude, so a scenario's environment (vibration, turbulence, CG offset,
gyro low-pass, jitter: :mod:`mixers.plants.environment`) does not act on it, nor does the gyro noise.
"""

from __future__ import annotations

import numpy as np

from ..actuation import SquaredSpeeds
from ..linalg import matvec


class LinearRatePlant:
    """Discrete linear rate dynamics at the control rate, for one vehicle or a batch.

    Parameters
    ----------
    A, B : ndarray, shape (n, n)
    M : ndarray, shape (n, l)
    x0 : ndarray, shape (..., n), optional
        Initial rates (rad/s), zero by default.
    shape : tuple of int
        Leading member axes (``(C,)`` for a batch of C; then ``u`` and Lambda have shape (C, l)).
    """

    def __init__(self, *, A: np.ndarray, B: np.ndarray, M: np.ndarray, x0: np.ndarray | None = None,
                 shape: tuple[int, ...] = ()) -> None:
        self.A = np.asarray(A, dtype=float)
        self.B = np.asarray(B, dtype=float)
        self.M = np.asarray(M, dtype=float)
        self.x = np.zeros((*shape, self.A.shape[0])) if x0 is None else np.asarray(x0, dtype=float).copy()

    @property
    def rates_rad_s(self) -> np.ndarray:
        return self.x.copy()

    @property
    def measured_rates(self) -> tuple[float, ...]:
        """:attr:`rates_rad_s` as Python floats (rad/s)."""
        return tuple(self.x.tolist())

    @property
    def specific_force_z_m_s2(self) -> float | None:
        """Not modelled (no thrust, no accelerometer): None."""
        return None

    @property
    def tilt_rad(self) -> float | None:
        """Not modelled (no attitude): None."""
        return None

    def step(self, u: np.ndarray, effectiveness: np.ndarray,
             speeds: SquaredSpeeds = SquaredSpeeds.ABOUT_HOVER) -> None:
        """``x <- A x + B M (Lambda u)``; ``speeds`` only says what the moment includes (see above)."""
        x = self.x
        moment = matvec(self.M, np.asarray(effectiveness) * np.asarray(u), np.empty_like(x))
        self.x = matvec(self.A, x, np.empty_like(x)) + matvec(self.B, moment, np.empty_like(x))
