"""The feedback-law interface: measured body rates and a rate command -> desired body moment.

A feedback law is the part of a rate controller that decides *what moment* the vehicle should
get; the allocator (:mod:`mixers.allocation`) decides *which motors* give it. PX4 and ArduPilot
keep the two apart in the same way (a rate controller publishing a torque setpoint, an allocator
or mixer turning it into motor outputs), so any law here can fly with any allocator.

Shapes: every array may carry leading member axes (``...``): a batch of C scenarios advances
as arrays of shape (C, n) through the same code as one scenario with shape (n,)
(:mod:`mixers.batch`). n = 3 body axes (roll, pitch, yaw, FRD), moments in N m, rates in rad/s.
"""

from __future__ import annotations

from typing import ClassVar, Protocol, cast, runtime_checkable

import numpy as np

from ..linalg import matvec


@runtime_checkable
class FeedbackLaw(Protocol):
    """Desired body moment ``tau_d`` (N m) for measured rates ``x`` and a rate command ``r``.

    One :meth:`step` per control period k; what only step k+1 needs (advancing a reference
    model, keeping filter states) is :meth:`settle`, called once the command has left (the next
    step calls it first otherwise, so the numbers are the same either way).
    """

    name: ClassVar[str]

    @property
    def desired(self) -> np.ndarray:
        """The response the law steered towards at the last step, ``x_desired(k)`` (..., n), rad/s: the
        reference model's ``x_r(k)``, a PID's setpoint. Read, not kept: a view."""
        ...

    @property
    def error(self) -> np.ndarray:
        """Tracking error of the last step, ``x(k) - x_desired(k)`` (..., n), rad/s: the
        reference model's ``e`` (11), a PID's ``x - r``. Read, not kept: a view."""
        ...

    def step(self, x: np.ndarray, r: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Write ``tau_d(k)`` (..., n), N m, for ``x(k)`` and ``r(k)`` (..., n), rad/s, into ``out``."""
        ...

    def settle(self) -> None:
        """After the command left: advance what step k+1 needs. Idempotent."""
        ...

    def observe(self, unallocated_Nm: np.ndarray) -> None:
        """What the allocation could not give of ``tau_d(k)`` (..., n), N m: the demand minus the
        moment of the motor limits' clipped command under the nominal model; zero when nothing was
        clipped. Its sign per axis is an autopilot's saturation flag (integrator anti-windup), and
        ``tau_d - unallocated`` the moment an incremental law takes as realised. Called after :meth:`step`."""
        ...

    def prediction_error(self, out: np.ndarray) -> np.ndarray:
        """The one-step prediction error of the last two steps, ``x(k+1) - A x(k) - B tau_d(k)``
        (..., n), rad/s, into ``out``: what the update law (10) learns from (Sisson et al. write it
        ``e(k+1) - A_r e(k)`` for their reference model). Valid after :meth:`step` of k+1 when step k
        was settled without a :meth:`resync` in between."""
        ...

    def resync(self, x: np.ndarray) -> None:
        """Restart tracking from the measured rates ``x`` after a gap (integrators and estimates kept)."""
        ...

    def reset(self) -> None:
        """Back to k = 0: every state to its initial value."""
        ...


class HandoverLaw(Protocol):
    """A feedback law that flies one law, then another, mid-flight (``indi_on_demand``): what it tells the
    companion's telemetry of its state. Shapes as the law's members (``()`` for one vehicle)."""

    @property
    def flying(self) -> str:
        """The name of the law whose moment the last step sent."""
        ...

    @property
    def switch_time_s(self) -> np.ndarray:
        """When the second law took over, s from the first step; NaN while the first flies."""
        ...

    @property
    def quiet_weight(self) -> np.ndarray:
        """The eased share of the second law's moment, 0..1 (0: the law as it took over)."""
        ...


#: The members of :class:`HandoverLaw`, looked up on the class: cheap enough for every control step (a
#: runtime-checkable protocol's ``isinstance`` took tens of microseconds).
_HANDOVER_MEMBERS = ("flying", "switch_time_s", "quiet_weight")


def handover_law(feedback: object) -> HandoverLaw | None:
    """``feedback``, or the law it shapes (:class:`~mixers.feedback.shaping.ShapedFeedback` ``.law``), when
    that law hands over mid-flight; None otherwise."""
    law = getattr(feedback, "law", feedback)
    kind = type(law)
    return cast(HandoverLaw, law) if all(hasattr(kind, name) for name in _HANDOVER_MEMBERS) else None


def plant_prediction_error(B: np.ndarray, x_prev: np.ndarray, x_now: np.ndarray, tau_prev: np.ndarray,
                           out: np.ndarray) -> np.ndarray:
    """``x(k+1) - x(k) - B tau_d(k)`` (..., n) into ``out``: the one-step prediction error of the rate
    plant (7) (``A = I``, ``B = dt J^-1``, n x n) for a law that keeps ``x(k)`` and ``tau_d(k)``."""
    np.subtract(x_now, x_prev, out=out)
    out -= matvec(B, tau_prev, np.empty_like(out))
    return out
