"""Translational motion of a multirotor: position and velocity under thrust, gravity and drag.

The rotational plant (:class:`mixers.plants.rigid_body.RigidBodyPlant`) gives, per control period, the
attitude ``q`` (body FRD -> NED) and the collective thrust ``T`` (N, along body -z); this integrates::

    m v' = m g e_D - T R(q) e_z - c v        p' = v        (NED; e_D = e_z = (0, 0, 1))

over the period with ``q`` and ``T`` held (their values at the period's end: first order in the
attitude change over one period, exact in the drag), and a flat ground at ``z = ground_z_m`` that the
vehicle rests on (no bounce, no friction model: at contact the downward velocity is removed).
Nothing here feeds back into the rotation (no aerodynamic moments), so it runs beside the rotational
plant without changing it. Pure: no clocks, no I/O.
"""

from __future__ import annotations

import math

import numpy as np

from ..geometry import GRAVITY_M_S2


class Translation:
    """Position and velocity in NED (m, m/s) of a body of mass ``mass_kg`` with linear drag.

    Parameters
    ----------
    mass_kg : float
    drag_N_per_m_s : float
        Linear drag coefficient c (N per m/s), the same on every axis; 0 for none.
    position_m, velocity_m_s : array_like, shape (3,), optional
        Initial state (NED), on the ground at rest by default.
    ground_z_m : float or None
        Height of the ground in NED z (m; the vehicle cannot go below it, i.e. to larger z); None: no ground.
    """

    def __init__(self, mass_kg: float, *, drag_N_per_m_s: float = 0.0, position_m: np.ndarray | None = None,
                 velocity_m_s: np.ndarray | None = None, ground_z_m: float | None = 0.0) -> None:
        if not (math.isfinite(mass_kg) and mass_kg > 0.0):
            raise ValueError(f"mass_kg: must be a finite number > 0, found {mass_kg!r}")
        if not (math.isfinite(drag_N_per_m_s) and drag_N_per_m_s >= 0.0):
            raise ValueError(f"drag_N_per_m_s: must be a finite number >= 0, found {drag_N_per_m_s!r}")
        self.mass_kg = float(mass_kg)
        self.drag_N_per_m_s = float(drag_N_per_m_s)
        self.position_m = np.zeros(3) if position_m is None else np.asarray(position_m, dtype=float).copy()
        self.velocity_m_s = np.zeros(3) if velocity_m_s is None else np.asarray(velocity_m_s, dtype=float).copy()
        self.ground_z_m = ground_z_m
        self.acceleration_m_s2 = np.zeros(3)

    @property
    def on_ground(self) -> bool:
        return self.ground_z_m is not None and self.position_m[2] >= self.ground_z_m

    def step(self, period_s: float, thrust_N: float, thrust_axis_ned: np.ndarray) -> None:
        """Advance ``period_s`` with thrust ``thrust_N`` along ``-thrust_axis_ned`` (the body z axis in NED,
        ``R(q) e_z``)."""
        force = np.array([0.0, 0.0, self.mass_kg * GRAVITY_M_S2]) - thrust_N * np.asarray(thrust_axis_ned, dtype=float)
        k = self.drag_N_per_m_s / self.mass_kg
        v0, p0 = self.velocity_m_s, self.position_m
        accel = force / self.mass_kg
        if k > 0.0:
            decay = math.exp(-k * period_s)
            v_inf = accel / k
            velocity = v_inf + (v0 - v_inf) * decay
            position = p0 + v_inf * period_s + (v0 - v_inf) * (1.0 - decay) / k
        else:
            velocity = v0 + accel * period_s
            position = p0 + v0 * period_s + 0.5 * accel * period_s * period_s
        self.acceleration_m_s2 = accel - k * velocity
        if self.ground_z_m is not None and position[2] >= self.ground_z_m:
            position[2] = self.ground_z_m
            velocity[2] = min(velocity[2], 0.0)
            self.acceleration_m_s2[2] = min(self.acceleration_m_s2[2], 0.0)
        self.position_m, self.velocity_m_s = position, velocity
