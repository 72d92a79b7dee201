"""Command shaping: any feedback law steered towards the reference model's response.

The paper's law (:mod:`mixers.feedback.reference_model`) tracks ``x_r``, the response of the reference
model (8) to the command r; an autopilot's rate controller (PID, INDI) takes its setpoint as given. To
compare them on the same desired response (baselines.md 5.2, "same nominal closed-loop bandwidth"), and
to give a user's command the response the scenario asks for, :class:`ShapedFeedback` runs the same
reference model and hands the law ``x_r(k)`` as its setpoint, led by the law's own lag when the law
says its bandwidth ``w_b`` (``bandwidth_rad_s``; INDI: its rate gain Kw) so that it follows the model's
response instead of trailing it::

    x_r(k+1) = A_r x_r(k) + B_r r(k)        (8)
    tau_d(k) = law.step(x(k), x_r(k) + (x_r(k+1) - x_r(k)) / (w_b dt))

For INDI, whose ``nu = Kw (r - x)``, the lead is exactly the model's acceleration as feed-forward,
``nu = Kw (x_r - x) + x_r'`` (measured on hex_x at 250 Hz tracking a 10 deg/s square wave through a
-5 1/s model: RMS error 0.019 rad/s without it).

Its ``desired`` is ``x_r(k)`` and its ``error`` ``x(k) - x_r(k)``, exactly as for the paper's law, so the
metrics and the normaliser of (10) mean the same whatever law flies.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from ..design import Design
from ..linalg import matvec
from .base import FeedbackLaw


class ShapedFeedback:
    """``law`` with its setpoint shaped by the design's reference model (module docstring).

    Parameters
    ----------
    law : FeedbackLaw
    design : Design
        ``A_r``, ``B_r`` of (8).
    shape : tuple of int
        Leading member axes, as the law's.
    """

    name: ClassVar[str] = "shaped"

    def __init__(self, law: FeedbackLaw, design: Design, shape: tuple[int, ...] = ()) -> None:
        n = design.A_r.shape[0]
        self.law = law
        self._A_r, self._B_r = design.A_r, design.B_r
        self._x_r = np.zeros((*shape, n))
        self._x_r_step = np.zeros((*shape, n))
        self._r = np.zeros((*shape, n))
        self._work = np.zeros((*shape, n))
        self._e = np.zeros((*shape, n))
        self._setpoint = np.zeros((*shape, n))
        bandwidth = getattr(law, "bandwidth_rad_s", None)
        self._lead = None if bandwidth is None else 1.0 / (np.asarray(bandwidth, dtype=float) * design.period_s)
        self._settled = True

    @property
    def x_r(self) -> np.ndarray:
        """Reference-model state for the next step, x_r(k+1); a copy."""
        self.settle()
        return self._x_r.copy()

    @property
    def desired(self) -> np.ndarray:
        return self._x_r_step

    @property
    def error(self) -> np.ndarray:
        return self._e

    def step(self, x: np.ndarray, r: np.ndarray, out: np.ndarray) -> np.ndarray:
        self.settle()
        self._x_r_step[...] = self._x_r
        np.subtract(x, self._x_r, out=self._e)
        self._r[...] = r
        self._settled = False
        if self._lead is None:
            return self.law.step(x, self._x_r_step, out)
        # x_r(k+1) - x_r(k) = (A_r - I) x_r(k) + B_r r(k)
        matvec(self._A_r, self._x_r_step, self._setpoint)
        self._setpoint += matvec(self._B_r, r, np.empty_like(self._setpoint))
        self._setpoint -= self._x_r_step
        self._setpoint *= self._lead
        self._setpoint += self._x_r_step
        return self.law.step(x, self._setpoint, out)

    def settle(self) -> None:
        if self._settled:
            return
        self.law.settle()
        matvec(self._A_r, self._x_r, self._work)
        self._work += matvec(self._B_r, self._r, np.empty_like(self._work))
        self._x_r, self._work = self._work, self._x_r
        self._settled = True

    def observe(self, unallocated_Nm: np.ndarray) -> None:
        self.law.observe(unallocated_Nm)

    def prediction_error(self, out: np.ndarray) -> np.ndarray:
        return self.law.prediction_error(out)

    def resync(self, x: np.ndarray) -> None:
        self.settle()
        self._x_r[...] = x
        self.law.resync(x)

    def reset(self) -> None:
        self._settled = True
        self._x_r[...] = 0.0
        self._x_r_step[...] = 0.0
        self._e[...] = 0.0
        self.law.reset()
