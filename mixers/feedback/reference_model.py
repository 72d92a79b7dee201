"""The paper's feedback: a reference model (8) and the desired moment (9).

Registered as ``reference_model`` (:mod:`mixers.feedback.registry`). Sisson, Sarioglu, Dogan and
Gruenwald, "Generalized Discrete Adaptive Control Allocation for Over-Actuated Systems":

    x_r(k+1) = A_r x_r(k) + B_r r(k)                                   (8)
    tau_d(k) = -K1 x(k) + K2 r(k)                                       (9)
    e(k)     = x(k) - x_r(k)                                            (11)

with ``K1 = B^-1 (A - A_r)``, ``K2 = B^-1 (I - A_r)``, ``B_r = B K2`` (:func:`mixers.design.feedback_gains`).
Because ``A_r = A - B K1`` and ``B_r = B K2``, the one-step prediction error of the plant equals
``e(k+1) - A_r e(k)``, which is how the update law (10) is written in the paper; this law computes it
that way (the paper's numbers, to rounding), any other law as ``x(k+1) - A x(k) - B tau_d(k)``.

No integrator: with a degraded motor the paper's form leaves a steady error that only the
allocation's adaptation removes; an autopilot's rate PID (:mod:`mixers.feedback.px4_rate`) removes
a constant moment by its integrator instead.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from ..design import Design
from ..linalg import matvec


class ReferenceModelFeedback:
    """Eqs. (8), (9), (11) of the paper, for one member (shape (n,)) or a batch (``shape`` leading axes).

    Parameters
    ----------
    design : Design
        ``K1``, ``K2``, ``A_r``, ``B_r`` (n x n).
    shape : tuple of int
        Leading member axes (``()`` for a single run, ``(C,)`` for a batch of C).
    """

    name: ClassVar[str] = "reference_model"

    def __init__(self, design: Design, shape: tuple[int, ...] = ()) -> None:
        n = design.K1.shape[0]
        self._K1, self._K2 = design.K1, design.K2
        self._A_r, self._B_r = design.A_r, design.B_r
        self._x_r = np.zeros((*shape, n))
        self._x_r_next = np.zeros((*shape, n))
        self._x_r_step = np.zeros((*shape, n))
        self._e = np.zeros((*shape, n))
        self._e_prev = np.zeros((*shape, n))
        self._r = np.zeros((*shape, n))  # r(k), kept for settle()
        self._work = np.zeros((*shape, n))
        self._settled = True

    @property
    def x_r(self) -> np.ndarray:
        """Reference-model state for the *next* step, x_r(k+1); a copy."""
        self.settle()
        return self._x_r.copy()

    @property
    def desired(self) -> np.ndarray:
        """``x_r(k)`` of the last step (before :meth:`settle` advances it)."""
        return self._x_r_step

    @property
    def error(self) -> np.ndarray:
        return self._e

    def step(self, x: np.ndarray, r: np.ndarray, out: np.ndarray) -> np.ndarray:
        """``e(k) = x - x_r(k)`` (11) and ``tau_d = K2 r - K1 x`` (9) into ``out``."""
        self.settle()
        self._x_r_step[...] = self._x_r
        np.subtract(x, self._x_r, out=self._e)
        matvec(self._K2, r, out)
        out -= matvec(self._K1, x, self._work)
        self._r[...] = r
        self._settled = False
        return out

    def settle(self) -> None:
        """Keep ``e(k)`` and advance the reference model (8) with the kept ``r(k)``."""
        if self._settled:
            return
        self._e_prev[...] = self._e
        matvec(self._A_r, self._x_r, self._x_r_next)
        self._x_r_next += matvec(self._B_r, self._r, self._work)
        self._x_r, self._x_r_next = self._x_r_next, self._x_r
        self._settled = True

    def observe(self, unallocated_Nm: np.ndarray) -> None:
        """No integrator, no actuator state: nothing to do."""

    def prediction_error(self, out: np.ndarray) -> np.ndarray:
        """``e(k+1) - A_r e(k)``: the paper's form of the plant's one-step prediction error."""
        matvec(self._A_r, self._e_prev, out)
        np.subtract(self._e, out, out=out)
        return out

    def resync(self, x: np.ndarray) -> None:
        """x_r = x: tracking restarts from the measured rates."""
        self.settle()
        self._x_r[...] = x

    def reset(self) -> None:
        self._settled = True
        self._x_r[...] = 0.0
        self._x_r_step[...] = 0.0
        self._e[...] = 0.0
        self._e_prev[...] = 0.0
