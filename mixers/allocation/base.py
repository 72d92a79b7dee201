"""The allocator interface shared by the static and the adaptive allocators."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Allocator(Protocol):
    """Maps a desired virtual command ``v`` (n_v) to actuator commands ``u`` (l).

    ``u = (M_v^+ + theta_hat) v`` (eq. (4)); a static allocator keeps
    ``theta_hat = 0``. Arrays passed in are never modified. ``M_v`` is ``M``
    (n_v = 3, moments) or ``M_T`` (n_v = 4, moments and thrust), see
    :mod:`mixers.virtual_inputs`.
    """

    @property
    def axis_count(self) -> int:
        """n_v, the number of virtual inputs (rows of M_v)."""
        ...

    @property
    def learning_rate(self) -> float:
        """eta0 of the update law in use; 0 for an allocator that does not learn."""
        ...

    @property
    def motor_count(self) -> int:
        """l, the number of actuators (columns of M)."""
        ...

    @property
    def theta_hat(self) -> np.ndarray:
        """Current estimate, shape (l, n_v); a copy."""
        ...

    @property
    def desaturates(self) -> bool:
        """True for an allocator that keeps ``u`` within the motor limits itself (an autopilot's
        desaturation) and reports what it could not give in :attr:`unallocated`; False for one whose
        ``u`` the controller clips (and whose clipped part the controller measures itself)."""
        ...

    @property
    def unallocated(self) -> np.ndarray:
        """For a desaturating allocator: the part of the last ``v_d``'s moment entries (n,), in ``v_d``'s
        units, that its ``u`` does not give under its model (0 when everything was given)."""
        ...

    def allocate(self, v_d: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Write ``u`` (shape (l,)) for ``v_d`` (shape (n_v,)) into ``out`` and return it."""
        ...

    def adapt(self, eps: np.ndarray, v_prev: np.ndarray, normaliser: float | np.ndarray,
              where: np.ndarray | None = None) -> None:
        """Learn from one step: the one-step prediction error ``eps(k)`` (n,), the virtual input
        ``v(k)`` (n_v,) and the normaliser ``1 + e(k)^T P e(k)``; no-op for static allocators.
        (A batch passes a leading member axis and ``where``, the members that adapt.)"""
        ...

    def interrupt(self, members: np.ndarray | None = None) -> None:
        """The controller skipped learning at this step (saturation, a gap, a rejected sample); a batch names
        the ``members`` (...) bool that skipped it."""
        ...

    def reset(self) -> None:
        """Forget everything learnt."""
        ...

    def restore(self, theta_hat: np.ndarray) -> None:
        """Continue from a saved estimate (shape (l, n_v))."""
        ...


@runtime_checkable
class InstrumentedAllocator(Allocator, Protocol):
    """An allocator whose learning also uses an instrument: the virtual input the desired response alone
    asks for (``[D B^-1 (x_d(k+1) - x_d(k)); s T]``, no measured rate in it), which is correlated with the
    regressor but not with the gyro's noise (:mod:`mixers.allocation.learning`, the filtered law)."""

    @property
    def instrumented(self) -> bool:
        """True when :meth:`adapt_with_instrument` should be called instead of :meth:`adapt`."""
        ...

    def adapt_with_instrument(self, eps: np.ndarray, v_prev: np.ndarray, instrument: np.ndarray,
                              normaliser: float | np.ndarray, where: np.ndarray | None = None) -> None:
        """:meth:`adapt` with the step's instrument (..., n_v)."""
        ...
