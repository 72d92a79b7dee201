"""PX4's multicopter attitude controller: attitude setpoint -> body-rate setpoint.

The outer loop a companion needs when it owns the motors (PX4 1.15+ in offboard ``direct_actuator``
runs no controller of its own). Source: PX4-Autopilot ``src/modules/mc_att_control/AttitudeControl/
AttitudeControl.cpp`` as released up to v1.18 (``update()``: reduced attitude first, yaw weighted, the
quaternion error's vector part times the gains, yaw-rate feed-forward, rate limits; the 2026 main branch
adds a reference model in front of it, @0148665, not modelled here), ``mc_att_control_params.yaml
@4f0eb72b`` (defaults: MC_ROLL_P = MC_PITCH_P = 4.0, MC_YAW_P 2.8, MC_YAW_WEIGHT 0.4,
MC_ROLLRATE_MAX = MC_PITCHRATE_MAX 220 deg/s, MC_YAWRATE_MAX 200 deg/s).

Law (quaternions scalar first, body FRD -> NED, ``q (x) p`` the Hamilton product)::

    e_z, e_z_d    = third columns of R(q), R(q_d)         (thrust axes in NED)
    q_red         = shortest rotation e_z -> e_z_d, then (x) q   (the desired attitude without its yaw)
    q_mix         = q_red^-1 (x) q_d                      (the remaining yaw rotation, canonical)
    q_d'          = q_red (x) [cos(w acos(q_mix_0)), 0, 0, sin(w asin(q_mix_3))]   (w = MC_YAW_WEIGHT)
    q_e           = q^-1 (x) q_d'
    omega_sp      = 2 canonical(q_e)_xyz o [K_roll, K_pitch, K_yaw / w] + R(q)^T e_D psi_dot_sp
    omega_sp      = clip(omega_sp, -omega_max, omega_max)

Parameters by PX4's names (degrees only there: ``MC_*RATE_MAX`` in deg/s); SI inside.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from .errors import DesignError

#: PX4's defaults of the parameters the attitude controller reads (mc_att_control_params.yaml @4f0eb72b).
PX4_ATTITUDE_DEFAULTS: Mapping[str, float] = MappingProxyType({
    "MC_ROLL_P": 4.0, "MC_PITCH_P": 4.0, "MC_YAW_P": 2.8, "MC_YAW_WEIGHT": 0.4,
    "MC_ROLLRATE_MAX": 220.0, "MC_PITCHRATE_MAX": 220.0, "MC_YAWRATE_MAX": 200.0,
})


def quaternion_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a (x) b`` of scalar-first quaternions, shape (4,)."""
    a0, a1, a2, a3 = a
    b0, b1, b2, b3 = b
    return np.array([a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
                     a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
                     a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
                     a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0])


def quaternion_inverse(q: np.ndarray) -> np.ndarray:
    """The inverse of a unit quaternion: its conjugate."""
    return np.array([q[0], -q[1], -q[2], -q[3]])


def canonical(q: np.ndarray) -> np.ndarray:
    """``q`` or ``-q``, whichever has a non-negative scalar part (PX4's ``canonical()``)."""
    return -q if q[0] < 0.0 else q


def thrust_axis(q: np.ndarray) -> np.ndarray:
    """Third column of the body -> NED rotation of ``q`` (PX4's ``dcm_z``), shape (3,)."""
    a, b, c, d = q
    return np.array([2.0 * (a * c + b * d), 2.0 * (c * d - a * b), a * a - b * b - c * c + d * d])


def rotation_between(src: np.ndarray, dst: np.ndarray, eps: float = 1e-5) -> np.ndarray:
    """Shortest rotation from ``src`` to ``dst`` (3-vectors), PX4's ``Quaternion(src, dst)`` constructor."""
    cross = np.cross(src, dst)
    dot = float(src @ dst)
    q = np.empty(4)
    if np.linalg.norm(cross) < eps and dot < 0.0:  # opposite vectors: any perpendicular axis
        magnitude = np.abs(src)
        axis = np.zeros(3)
        if magnitude[0] < magnitude[1]:
            axis[0 if magnitude[0] < magnitude[2] else 2] = 1.0
        else:
            axis[1 if magnitude[1] < magnitude[2] else 2] = 1.0
        q[0] = 0.0
        cross = np.cross(src, axis)
    else:
        q[0] = dot + math.sqrt(float(src @ src) * float(dst @ dst))
    q[1:] = cross
    return q / np.linalg.norm(q)


def level_attitude(yaw_rad: float) -> np.ndarray:
    """The level attitude with heading ``yaw_rad``: ``[cos(psi/2), 0, 0, sin(psi/2)]``."""
    return np.array([math.cos(0.5 * yaw_rad), 0.0, 0.0, math.sin(0.5 * yaw_rad)])


def yaw_of(q: np.ndarray) -> float:
    """ZYX yaw angle of ``q`` (rad)."""
    a, b, c, d = q
    return math.atan2(2.0 * (a * d + b * c), 1.0 - 2.0 * (c * c + d * d))


@dataclass(frozen=True, kw_only=True, slots=True)
class AttitudeGains:
    """``[MC_ROLL_P, MC_PITCH_P, MC_YAW_P]`` (1/s), ``MC_YAW_WEIGHT`` in [0, 1], rate limits (rad/s)."""

    proportional: np.ndarray
    yaw_weight: float
    rate_limit_rad_s: np.ndarray


def px4_attitude_gains(parameters: Mapping[str, float] | None = None) -> AttitudeGains:
    """PX4's defaults overridden by ``parameters`` (PX4 names; rate limits in deg/s). Unknown names and
    values out of range raise :class:`DesignError` naming them."""
    values = dict(PX4_ATTITUDE_DEFAULTS)
    for name, value in (parameters or {}).items():
        if name not in values:
            raise DesignError(f"attitude parameter {name}: unknown (known: {', '.join(PX4_ATTITUDE_DEFAULTS)})")
        values[name] = float(value)
    for name, value in values.items():
        low = 0.0
        if not (math.isfinite(value) and value >= low) or (name == "MC_YAW_WEIGHT" and value > 1.0):
            raise DesignError(f"attitude parameter {name}: {value!r} is out of range")
    return AttitudeGains(
        proportional=np.array([values["MC_ROLL_P"], values["MC_PITCH_P"], values["MC_YAW_P"]]),
        yaw_weight=values["MC_YAW_WEIGHT"],
        rate_limit_rad_s=np.deg2rad([values["MC_ROLLRATE_MAX"], values["MC_PITCHRATE_MAX"], values["MC_YAWRATE_MAX"]]),
    )


class AttitudeController:
    """PX4's ``AttitudeControl::update`` (module docstring), one vehicle.

    Parameters
    ----------
    gains : AttitudeGains
        :func:`px4_attitude_gains`; as PX4's ``setProportionalGain``, the yaw gain is divided by the yaw
        weight so that the weighting does not also scale the yaw response.
    """

    def __init__(self, gains: AttitudeGains) -> None:
        self.gains = gains
        self._yaw_weight = min(max(gains.yaw_weight, 0.0), 1.0)
        self._gain = gains.proportional.astype(float).copy()
        if self._yaw_weight > 1e-4:
            self._gain[2] /= self._yaw_weight
        self._gain_list = self._gain.tolist()
        self._limit_list = gains.rate_limit_rad_s.astype(float).tolist()

    def rate_setpoint(self, q: np.ndarray, q_d: np.ndarray, yaw_rate_rad_s: float = 0.0) -> np.ndarray:
        """Body-rate setpoint (rad/s, (3,)) steering attitude ``q`` to ``q_d`` (unit, scalar first, body -> NED),
        with the yaw-rate feed-forward ``yaw_rate_rad_s`` (NED down axis).

        The law of the module docstring on Python floats: a companion runs it once per rate sample
        before its motor command leaves, and numpy's per-call cost on 3- and 4-vectors was most of it.
        """
        a, b, c, d = (float(v) for v in q)
        w, x, y, z = (float(v) for v in q_d)
        n = math.sqrt(w * w + x * x + y * y + z * z)
        qd = (w / n, x / n, y / n, z / n)
        e_z, e_z_d = _axis((a, b, c, d)), _axis(qd)
        q_red = _rotation_between(e_z, e_z_d)
        if abs(q_red[1]) > 1.0 - 1e-5 or abs(q_red[2]) > 1.0 - 1e-5:
            q_red = qd  # thrust axes opposite: full attitude control generates no yaw input anyway
        else:
            q_red = _mul(q_red, (a, b, c, d))
        q_mix = _canonical(_mul(_inverse(q_red), qd))
        w0, w3 = min(max(q_mix[0], -1.0), 1.0), min(max(q_mix[3], -1.0), 1.0)
        weight = self._yaw_weight
        q_d_weighted = _mul(q_red, (math.cos(weight * math.acos(w0)), 0.0, 0.0, math.sin(weight * math.asin(w3))))
        q_e = _canonical(_mul((a, -b, -c, -d), q_d_weighted))
        gain, limit = self._gain_list, self._limit_list
        rates = [2.0 * q_e[i + 1] * gain[i] for i in range(3)]
        if math.isfinite(yaw_rate_rad_s):
            feed = _axis((a, -b, -c, -d))
            rates = [rates[i] + feed[i] * yaw_rate_rad_s for i in range(3)]
        return np.array([min(max(rates[i], -limit[i]), limit[i]) for i in range(3)])


Quaternion = tuple[float, float, float, float]


def _mul(p: tuple[float, ...], r: tuple[float, ...]) -> Quaternion:
    """:func:`quaternion_multiply` on floats."""
    a0, a1, a2, a3 = p
    b0, b1, b2, b3 = r
    return (a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3, a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
            a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1, a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0)


def _inverse(q: tuple[float, ...]) -> Quaternion:
    return q[0], -q[1], -q[2], -q[3]


def _canonical(q: Quaternion) -> Quaternion:
    return (-q[0], -q[1], -q[2], -q[3]) if q[0] < 0.0 else q


def _axis(q: tuple[float, ...]) -> tuple[float, float, float]:
    """:func:`thrust_axis` on floats."""
    a, b, c, d = q
    return 2.0 * (a * c + b * d), 2.0 * (c * d - a * b), a * a - b * b - c * c + d * d


def _rotation_between(u: tuple[float, float, float], v: tuple[float, float, float],
                      eps: float = 1e-5) -> Quaternion:
    """:func:`rotation_between` on floats."""
    cross = (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])
    dot = u[0] * v[0] + u[1] * v[1] + u[2] * v[2]
    if math.sqrt(cross[0] ** 2 + cross[1] ** 2 + cross[2] ** 2) < eps and dot < 0.0:
        q = rotation_between(np.array(u), np.array(v), eps)  # opposite vectors: rare, the general form
        return float(q[0]), float(q[1]), float(q[2]), float(q[3])
    w = dot + math.sqrt((u[0] ** 2 + u[1] ** 2 + u[2] ** 2) * (v[0] ** 2 + v[1] ** 2 + v[2] ** 2))
    norm = math.sqrt(w * w + cross[0] ** 2 + cross[1] ** 2 + cross[2] ** 2)
    return w / norm, cross[0] / norm, cross[1] / norm, cross[2] / norm
