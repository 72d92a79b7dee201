"""Vertical control for the PX4 personality: PX4's altitude loop, and the planner that stands in for a user's.

Pure (no clocks, no I/O). Two users:

* :class:`VerticalController` is the z axis of PX4's ``mc_pos_control`` in the form its parameters
  describe: a position P loop giving a climb-rate setpoint (``MPC_Z_P``, limited to ``MPC_Z_VEL_MAX_UP``
  / ``MPC_Z_VEL_MAX_DN``), a velocity PI loop giving a vertical acceleration (``MPC_Z_VEL_P_ACC``,
  ``MPC_Z_VEL_I_ACC``), and the collective thrust ``T = m (g - a_z) / R_zz`` that produces it at the
  current tilt, clipped to ``[MPC_THR_MIN, MPC_THR_MAX]`` of the maximum thrust. The personality's own
  modes fly it (hold: the altitude where the mode began; land: ``MPC_LAND_SPEED`` down). The values are
  PX4's documented defaults (docs.px4.io parameter reference, ``mc_pos_control`` group; not re-read
  against a release's ``mc_pos_control_params.c`` here); the hover thrust is the true ``m g``, where PX4
  estimates it.
* :class:`AltitudePlanner` is what the demo and the tests put where a user's planner would be (a ROS 2
  node publishing attitude setpoints to the companion): level at a fixed heading, the same vertical loop
  holding one altitude, its thrust normalised to the maximum thrust as ``SET_ATTITUDE_TARGET.thrust`` and
  ``VehicleAttitudeSetpoint.thrust_body`` carry it. The product never depends on it.

NED throughout: ``z`` is down, so climbing is a negative ``vz``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from mixers.attitude import level_attitude
from mixers.geometry import GRAVITY_M_S2

__all__ = ["PX4_VERTICAL_DEFAULTS", "AltitudePlanner", "VerticalController", "tilt_cosine", "tilt_deg"]

#: PX4's defaults of the vertical-loop parameters (m, m/s, 1/s, fractions of the maximum thrust).
PX4_VERTICAL_DEFAULTS: Mapping[str, float] = MappingProxyType({
    "MPC_Z_P": 1.0, "MPC_Z_VEL_P_ACC": 4.0, "MPC_Z_VEL_I_ACC": 2.0, "MPC_Z_VEL_MAX_UP": 3.0,
    "MPC_Z_VEL_MAX_DN": 1.5, "MPC_LAND_SPEED": 0.7, "MPC_THR_MIN": 0.12, "MPC_THR_MAX": 1.0,
})
#: Below this cosine of the tilt the thrust is no longer raised to keep the vertical component.
_MIN_TILT_COSINE = 0.5


@dataclass(slots=True)
class VerticalController:
    """The z loop (module docstring) for a vehicle of ``mass_kg`` whose rotors give ``max_thrust_N`` in all.

    Call :meth:`thrust_N` once per period of ``period_s`` with the position and velocity down (m, m/s)
    and the cosine of the tilt; :meth:`reset` when it takes over (the integrator starts at zero: the
    feed-forward ``m g`` holds a vehicle at rest).
    """

    mass_kg: float
    max_thrust_N: float
    period_s: float
    integral_m_s2: float = 0.0

    def reset(self) -> None:
        self.integral_m_s2 = 0.0

    def climb_rate_m_s(self, z_m: float, z_setpoint_m: float) -> float:
        """Velocity setpoint down (m/s) towards ``z_setpoint_m``, limited as PX4 limits it."""
        p = PX4_VERTICAL_DEFAULTS
        return min(max(p["MPC_Z_P"] * (z_setpoint_m - z_m), -p["MPC_Z_VEL_MAX_UP"]), p["MPC_Z_VEL_MAX_DN"])

    def thrust_N(self, vz_m_s: float, vz_setpoint_m_s: float, tilt_cosine: float) -> float:
        """Collective thrust (N) for the velocity setpoint down ``vz_setpoint_m_s``."""
        p = PX4_VERTICAL_DEFAULTS
        error = vz_setpoint_m_s - vz_m_s
        self.integral_m_s2 += p["MPC_Z_VEL_I_ACC"] * error * self.period_s
        acceleration_down = p["MPC_Z_VEL_P_ACC"] * error + self.integral_m_s2
        thrust = self.mass_kg * (GRAVITY_M_S2 - acceleration_down) / max(tilt_cosine, _MIN_TILT_COSINE)
        low, high = p["MPC_THR_MIN"] * self.max_thrust_N, p["MPC_THR_MAX"] * self.max_thrust_N
        clipped = min(max(thrust, low), high)
        if clipped != thrust:  # anti-windup: do not integrate further into the limit
            self.integral_m_s2 -= p["MPC_Z_VEL_I_ACC"] * error * self.period_s
        return clipped


class AltitudePlanner:
    """A stand-in for the user's planner: hold ``z_hold_m`` level at ``yaw_rad`` (module docstring).

    :meth:`setpoint` gives ``(q_d, thrust_norm)``: the attitude setpoint (w, x, y, z; body FRD -> NED)
    and the collective thrust as a fraction of the maximum thrust (0..1).
    """

    def __init__(self, vertical: VerticalController, z_hold_m: float, yaw_rad: float = 0.0) -> None:
        self.vertical = vertical
        self.z_hold_m = z_hold_m
        self.q_d = level_attitude(yaw_rad)

    def setpoint(self, z_m: float, vz_m_s: float, tilt_cosine: float) -> tuple[np.ndarray, float]:
        vz_setpoint = self.vertical.climb_rate_m_s(z_m, self.z_hold_m)
        thrust = self.vertical.thrust_N(vz_m_s, vz_setpoint, tilt_cosine)
        return self.q_d, thrust / self.vertical.max_thrust_N


def tilt_cosine(q: np.ndarray) -> float:
    """``R_zz`` of the attitude ``q`` (w, x, y, z): the cosine of the angle of body z from vertical."""
    return 1.0 - 2.0 * (float(q[1]) ** 2 + float(q[2]) ** 2)


def tilt_deg(q: np.ndarray) -> float:
    """The tilt of ``q`` in degrees (for reports)."""
    return math.degrees(math.acos(max(-1.0, min(1.0, tilt_cosine(q)))))
