"""Priority desaturation for an allocation ``u = G v`` whose command leaves the motor limits.

When ``G v`` asks a motor for more (or less) than it can give, clipping it drops moments blindly: roll
and pitch suffer as much as yaw and thrust, which is how the bare adaptive allocation lost attitude at
2 deg/s of gyro noise (hex_x hover, motor 1 at 65 %: 16-20 deg of tilt with clipping against 1-4 deg with
Paparazzi's priority allocation, seeds 1-5). Here the command is recomputed by the weighted
least-squares priority allocation of :mod:`mixers.allocation.wls` (roll and pitch over thrust over yaw:
Paparazzi's weights 1000, 1000, 1, 100) on the effectiveness the allocation itself implies,
``G^+`` (n_v x l): where nothing saturates, the minimum-norm solution of ``G^+ u = v`` is ``G v`` itself, so
the desaturated command departs from ``G v`` only where the limits force it to.

Units: the WLS works on normalised commands ``c = w^2 / w_max^2`` and on ``v`` in physical accelerations
(``J^-1 tau``, rad/s^2; ``T / m``, m/s^2), so that its priorities weigh the axes as Paparazzi's do. Its
regulariser ``||u / w_max^2||`` pulls towards ``u = 0``: motors off for absolute squared speeds
(``moments_and_thrust``, Paparazzi's ``act_pref``), hover for squared speeds about hover (``moments``, where
``G^+ u = v`` reads ``G^+ (c w_max^2 - w_h^2) = v``). With ``moments`` the thrust is not in ``v``: the thrust
``G v`` gives, ``k^T (G v + w_h^2)``, is the WLS's thrust row, so the priorities are the same in both forms. (Without
them, the thrust went as low as the moments let it: 1.5 % of hover for a command within the limits, down to
28 % of ``m g`` in a saturated square-wave flight where ``moments_and_thrust`` held 53 %.)

The active set gets up to :data:`DESATURATION_MAX_ITERATIONS` iterations, not Paparazzi's 10 (which the
``wls`` baseline keeps): 10 stopped short of the optimum on 13 of 200 random saturated demands on hex_x (one
gave 0.07 of a pitch demand of 0.66 that the optimum gives in full), 11-16 reach it.
"""

from __future__ import annotations

import numpy as np

from ..actuation import SquaredSpeeds
from ..errors import DesignError
from ..geometry import Frame, hover_speed_squared, thrust_vector
from ..virtual_inputs import VirtualInputs
from .wls import WLS_PRIORITIES, wls_alloc

#: Iterations of the active-set solver (module docstring: Paparazzi's 10 are too few).
DESATURATION_MAX_ITERATIONS = 100


class PriorityDesaturation:
    """Recompute a saturated ``u = G v`` by priority (module docstring).

    Parameters
    ----------
    inputs : VirtualInputs
        The controller's virtual input (scales D and s, what ``u`` is measured from).
    frame : Frame
        Inertia, mass and ``max_rotor_speed_rad_s``.
    u_min, u_max : ndarray, shape (l,)
        Motor limits on ``u`` as ``inputs.speeds`` says.
    """

    def __init__(self, inputs: VirtualInputs, frame: Frame, u_min: np.ndarray, u_max: np.ndarray) -> None:
        if frame.mass_kg is None:
            raise DesignError(f"frame '{frame.name}': mass_kg is needed to weigh the thrust in the desaturation")
        n = inputs.M.shape[0]
        n_v = inputs.axis_count
        # v (scaled) -> physical accelerations: J^-1 D^-1 on the moments, 1 / (s m) on the thrust.
        scale = np.zeros((n_v, n_v))
        scale[:n, :n] = np.linalg.inv(np.asarray(frame.inertia_kg_m2, dtype=float)) / inputs.moment_scale[None, :]
        if n_v > n:
            scale[n, n] = 1.0 / (inputs.thrust_scale_per_N * frame.mass_kg)
        self._scale = scale
        self._n = n
        self.axes = n
        self._w2_max = frame.max_rotor_speed_rad_s**2
        self._offset = (np.zeros(frame.motor_count) if inputs.speeds is SquaredSpeeds.ABSOLUTE
                        else hover_speed_squared(frame))
        self._c_min = (np.asarray(u_min, dtype=float) + self._offset) / self._w2_max
        self._c_max = (np.asarray(u_max, dtype=float) + self._offset) / self._w2_max
        self._u_min, self._u_max = np.asarray(u_min, dtype=float), np.asarray(u_max, dtype=float)
        self._preferred = self._offset / self._w2_max  # u = 0 as a normalised command
        # Without thrust in v: the thrust row k / m (m/s^2 per (rad/s)^2) holds the thrust G v gives.
        self._thrust_row = None if n_v > n else thrust_vector(frame) / frame.mass_kg
        self._priorities = np.array(WLS_PRIORITIES[: n + 1])
        self.count = 0  # desaturated steps

    def within(self, u: np.ndarray) -> bool:
        """Whether ``u`` (l,) respects the limits."""
        return bool(np.all(u >= self._u_min) and np.all(u <= self._u_max))

    def within_each(self, u: np.ndarray) -> np.ndarray:
        """For a batch ``u`` (C, l): whether each member's respects the limits, (C,) bool."""
        return np.all((u >= self._u_min) & (u <= self._u_max), axis=-1)

    def desaturate(self, G: np.ndarray, v: np.ndarray, out: np.ndarray, unallocated: np.ndarray) -> None:
        """``u`` (l,) into ``out`` by priority for ``v`` (n_v,) under the allocation ``G`` (l, n_v); the moment
        part of ``v`` that ``u`` does not give under ``G^+`` goes to ``unallocated`` (n,), in ``v``'s units."""
        effectiveness = np.linalg.pinv(G)  # (n_v, l): what the allocation takes the motors to do
        if self._thrust_row is None:
            matrix = self._scale @ effectiveness * self._w2_max
            objective = self._scale @ v
        else:  # u about hover: G^+ w_max^2 c = v + G^+ w_h^2, and the thrust of G v held
            matrix = np.vstack([self._scale @ effectiveness, self._thrust_row]) * self._w2_max
            objective = np.append(self._scale @ (v + effectiveness @ self._offset),
                                  self._thrust_row @ (G @ v + self._offset))
        solution = wls_alloc(matrix, objective, self._c_min, self._c_max, priorities=self._priorities,
                             u_preferred=self._preferred, max_iterations=DESATURATION_MAX_ITERATIONS)
        np.multiply(solution.u, self._w2_max, out=out)
        out -= self._offset
        np.subtract(v[: self._n], effectiveness[: self._n] @ out, out=unallocated)
        self.count += 1
