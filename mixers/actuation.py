"""Normalised motor commands <-> squared rotor speeds: the mapping both ends of the link share.

The SITL stub applies and the companion produces ``SET_ACTUATOR_CONTROL_TARGET``
controls through this one class, so both sides agree by construction.

Mapping (linear in thrust)
--------------------------
A motor command ``c`` in [0, 1] asks for the squared rotor speed
``w^2 = c * w_max^2``; ``c = 0`` stops the rotor, ``c = 1`` is full speed.
The allocator's ``u`` is, as in the paper's (20), the deviation of ``w^2`` from
hover trim ``w_h^2``, so ``c = (w_h^2 + u) / w_max^2``. Limits on ``u`` follow:
``-w_h^2 <= u <= w_max^2 - w_h^2``.
"""

from __future__ import annotations

import numpy as np

from .geometry import Frame, hover_speed_squared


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
        self.u_min = -self.hover_speed_squared
        self.u_max = self.max_speed_squared - self.hover_speed_squared

    @classmethod
    def for_frame(cls, frame: Frame) -> MotorCommandMap:
        """The map for a frame (needs ``mass_kg`` for the hover trim)."""
        return cls(frame.max_rotor_speed_rad_s, hover_speed_squared(frame))

    @property
    def motor_count(self) -> int:
        return self.hover_speed_squared.size

    def to_normalised(self, u: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Commands ``c = (w_h^2 + u) / w_max^2`` (shape (l,)); callers clip u first."""
        np.add(self.hover_speed_squared, u, out=out)
        out /= self.max_speed_squared
        return out

    def from_normalised(self, commands: np.ndarray) -> np.ndarray:
        """``u = c w_max^2 - w_h^2`` for commands clipped to [0, 1] (NaN -> 0, motor off)."""
        c = np.nan_to_num(np.asarray(commands, dtype=float), nan=0.0)
        return np.clip(c, 0.0, 1.0) * self.max_speed_squared - self.hover_speed_squared
