"""Normalised motor commands <-> squared rotor speeds: the mapping both ends of the link share.

The SITL stub applies and the companion produces ``SET_ACTUATOR_CONTROL_TARGET``
controls through this one class, so both sides agree by construction.

Mapping (linear in thrust)
--------------------------
A motor command ``c`` in [0, 1] asks for the squared rotor speed
``w^2 = c * w_max^2``; ``c = 0`` stops the rotor, ``c = 1`` is full speed.
The allocator's ``u`` is either, as in the paper's (20), the deviation of ``w^2``
from hover trim ``w_h^2`` (:attr:`SquaredSpeeds.ABOUT_HOVER`, allocation of moments),
so ``c = (w_h^2 + u) / w_max^2`` and ``-w_h^2 <= u <= w_max^2 - w_h^2``; or the
absolute ``w^2`` (:attr:`SquaredSpeeds.ABSOLUTE`, allocation of moments and thrust),
so ``c = u / w_max^2`` and ``0 <= u <= w_max^2``. The controller's output says which
(:attr:`mixers.controller.ControlOutput.speeds`); every conversion here takes it.
"""

from __future__ import annotations

import enum

import numpy as np

from .geometry import Frame, hover_speed_squared


class SquaredSpeeds(enum.Enum):
    """What an allocator output ``u`` ((rad/s)^2) is measured from."""

    ABOUT_HOVER = "about_hover"  # u = w^2 - w_h^2, the paper's (20)
    ABSOLUTE = "absolute"  # u = w^2


class MotorCommandMap:
    """Maps allocator outputs ``u`` ((rad/s)^2 about hover) to commands in [0, 1] and back.

    Parameters
    ----------
    max_rotor_speed_rad_s : float
    hover_speed_squared : ndarray, shape (l,)
        Trim ``w_h^2`` in (rad/s)^2 (see :func:`mixers.geometry.hover_speed_squared`).
    """

    def __init__(self, max_rotor_speed_rad_s: float, hover_speed_squared: np.ndarray) -> None:
        self.max_speed_squared = float(max_rotor_speed_rad_s) ** 2
        self.hover_speed_squared = np.asarray(hover_speed_squared, dtype=float).copy()
        # The divisor as an array: the same IEEE division as by the float, without numpy
        # converting a Python scalar on every call (0.76 -> 0.3 us per step).
        self._max_speed_squared_array = np.full_like(self.hover_speed_squared, self.max_speed_squared)
        self.u_min = -self.hover_speed_squared
        self.u_max = self.max_speed_squared - self.hover_speed_squared

    @classmethod
    def for_frame(cls, frame: Frame) -> MotorCommandMap:
        """The map for a frame (needs ``mass_kg`` for the hover trim)."""
        return cls(frame.max_rotor_speed_rad_s, hover_speed_squared(frame))

    @property
    def motor_count(self) -> int:
        return self.hover_speed_squared.size

    def limits(self, speeds: SquaredSpeeds) -> tuple[np.ndarray, np.ndarray]:
        """``(u_min, u_max)``, shape (l,) each, for ``u`` measured as ``speeds`` says."""
        if speeds is SquaredSpeeds.ABSOLUTE:
            return np.zeros_like(self.hover_speed_squared), np.full_like(self.hover_speed_squared,
                                                                         self.max_speed_squared)
        return self.u_min.copy(), self.u_max.copy()

    def to_normalised(self, u: np.ndarray, out: np.ndarray, speeds: SquaredSpeeds) -> np.ndarray:
        """Commands ``c = (w_h^2 + u) / w_max^2`` (about hover) or ``c = u / w_max^2``
        (absolute), shape (l,); callers clip u first."""
        if speeds is SquaredSpeeds.ABSOLUTE:
            out[...] = u
        else:
            np.add(self.hover_speed_squared, u, out=out)
        return np.divide(out, self._max_speed_squared_array, out=out)

    def about_hover(self, u: np.ndarray, speeds: SquaredSpeeds) -> np.ndarray:
        """``u`` as squared speeds about hover trim ((rad/s)^2, shape (l,)), whatever ``speeds``."""
        u = np.asarray(u, dtype=float)
        return u - self.hover_speed_squared if speeds is SquaredSpeeds.ABSOLUTE else u.copy()

    def from_normalised(self, commands: np.ndarray) -> np.ndarray:
        """``u = c w_max^2 - w_h^2`` for commands clipped to [0, 1] (NaN -> 0, motor off), shape (l,)."""
        # fmax returns the number of a (NaN, number) pair, so NaN -> 0 and the lower clip in one
        # ufunc; an infinity clips to its bound. The values of nan_to_num + clip (a zero's sign
        # aside, which subtracting the trim removes) at a fifth of their cost (8.8 -> 1.6 us).
        u = np.fmax(np.asarray(commands, dtype=float), 0.0)
        np.minimum(u, 1.0, out=u)
        u *= self.max_speed_squared
        u -= self.hover_speed_squared
        return u
