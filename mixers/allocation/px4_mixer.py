"""PX4's multicopter control allocation: effectiveness, normalised pseudo-inverse, sequential desaturation.

Registered as ``px4`` (:mod:`mixers.allocation.registry`). The allocator PX4 flies with
``CA_METHOD`` 2 (Auto, which picks sequential desaturation for multicopters) and ``MC_AIRMODE`` 0,
the defaults, in PX4's own units; around it only the conversion from and to this project's units.

Effectiveness (PX4-Autopilot ``ActuatorEffectivenessRotors.cpp @de1a9d33``)
--------------------------------------------------------------------------
Column ``i`` per unit of normalised motor command ``c_i`` (0..1, linear in thrust: ``THR_MDL_FAC`` 0),
rotor axis ``a = (0, 0, -1)`` (FRD, thrust up), position ``p_i``::

    B[0:3, i] = CT_i (p_i x a) - CT_i KM_i a          (N m)
    B[3:6, i] = CT_i a                                (N)

with ``CA_ROTORn_CT = k_l w_max^2`` (thrust at full command, N) and ``CA_ROTORn_KM = spin k_d / k_l``
(m; positive for a counter-clockwise rotor). So ``B[0:3] = w_max^2 M`` (:func:`mixers.geometry.effectiveness_matrix`)
and ``B[5] = -w_max^2 k_l``. Any row whose entries are all ``|B| <= 0.05`` is zeroed (``ControlAllocator.cpp
@009c3002``): thrust_x and thrust_y for a planar multirotor; a frame small enough to lose a moment row
this way (``crazyflie21``: CT = 0.159 N, every moment row) is refused, as PX4 could not control it.

Normalised mix (``ControlAllocationPseudoInverse.cpp @a9210cd3``)
-----------------------------------------------------------------
``M = B^+`` (l x 6), then per column a scale: roll and pitch share
``s_rp = max_axis sqrt(||M[:, axis]||^2 / (n_axis / 2))`` (``n_axis`` the entries with ``|M| > 1e-3``),
yaw ``s_y = max_i M[i, 2]``, each thrust axis the mean of its non-zero ``|M[i, axis]|``; ``M_n = M / s``
column by column, then every ``|M_n| < 1e-3`` is set to 0. A normalised control ``c`` asks for the
physical ``c_j / s_j``: one normalised torque unit is ``1 / s_j`` N m (:attr:`Px4Mix.torque_units_Nm`;
hexa-X: ``sqrt(6) L CT`` roll and pitch, ``6 KM CT`` yaw). PX4 keeps the scale of the intact vehicle
after a handled failure; here the effectiveness never changes.

Allocation (``ControlAllocationSequentialDesaturation.cpp @37fe2557``)
--------------------------------------------------------------------
Multirotor trims are zero, so ``u = M_n c`` with ``c = [tau_n; 0; 0; -thrust_n]``; with ``MC_AIRMODE`` 0::

    u = M_r c_r + M_p c_p + M_z c_z                   (no yaw yet)
    desaturate(u, M_z, increase_only)                 (thrust only ever reduced)
    desaturate(u, M_r); desaturate(u, M_p)
    u += M_y c_y; desaturate(u, M_y) against [min, max + 0.15 (max - min)]   (MINIMUM_YAW_MARGIN)
    desaturate(u, M_z, increase_only)
    u = clip(u, min, max)

``desaturate(u, d)`` adds ``g d`` then ``g'/2 d`` with ``g = k_min + k_max`` over the motors with
``|d_i| >= 0.2`` outside their limits (``k = (limit - u_i) / d_i``); ``increase_only`` skips a negative
first gain. ``MC_AIRMODE`` 1 and 2 and the slew limit ``CA_R_SLEW`` are not implemented.

What PX4 reports as not allocated (``ControlAllocator.cpp @009c3002``, ``ControlAllocation.hpp @b10baaaf``):
``c - (B u) o s`` on the torque axes, the torque setpoint counting as achieved when its squared norm is
below 1e-6; :attr:`Px4Allocator.unallocated` is that torque (zero when achieved) in the controller's units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..actuation import SquaredSpeeds
from ..errors import DesignError
from ..geometry import GRAVITY_M_S2, Frame, effectiveness_matrix, hover_speed_squared, thrust_vector
from ..virtual_inputs import VirtualInputs

__all__ = ["MINIMUM_YAW_MARGIN", "Px4Allocator", "Px4Mix", "px4_effectiveness", "px4_mix", "sequential_desaturation"]

#: ``ControlAllocationSequentialDesaturation.hpp @f66bdc0f``: headroom above the upper limit the yaw pass may use.
MINIMUM_YAW_MARGIN = 0.15
_WEAK_ROW = 0.05  # ControlAllocator: rows with every |B| <= 0.05 are not controlled
_NONZERO = 1e-3  # ControlAllocationPseudoInverse: entries counted / zeroed
_WEAK_DESATURATION = 0.2  # computeDesaturationGain: motors with |d_i| < 0.2 are not used
_ACHIEVED = 1e-6  # torque_setpoint_achieved: ||unallocated||^2 below this (normalised units)
ROLL, PITCH, YAW, THRUST_Z = 0, 1, 2, 5


def px4_effectiveness(frame: Frame) -> np.ndarray:
    """PX4's effectiveness matrix of ``frame`` with weak rows zeroed (module docstring).

    Returns
    -------
    ndarray, shape (6, l)
        Rows roll, pitch, yaw moment (N m) and thrust x, y, z (N, FRD) per unit normalised motor command.
    """
    w2 = frame.max_rotor_speed_rad_s**2
    B = np.zeros((6, frame.motor_count))
    B[0:3] = w2 * effectiveness_matrix(frame)
    B[5] = -w2 * thrust_vector(frame)
    weak = np.all(np.abs(B) <= _WEAK_ROW, axis=1)
    B[weak] = 0.0
    return B + 0.0


@dataclass(frozen=True, kw_only=True, slots=True)
class Px4Mix:
    """PX4's normalised allocation of one frame.

    Attributes
    ----------
    effectiveness : (6, l)   ``B`` per unit command, weak rows zeroed
    mix : (l, 6)             ``M_n``, the normalised pseudo-inverse
    scale : (6,)             ``s``: normalised control per physical unit (1/(N m), 1/N)
    """

    effectiveness: np.ndarray
    mix: np.ndarray
    scale: np.ndarray

    @property
    def torque_units_Nm(self) -> np.ndarray:
        """Moment (N m) of one normalised torque unit about roll, pitch, yaw, shape (3,): ``1 / s``."""
        return 1.0 / self.scale[:3]

    @property
    def thrust_unit_N(self) -> float:
        """Thrust (N) of one normalised unit of collective thrust: ``1 / s_z``."""
        return float(1.0 / self.scale[THRUST_Z])


def px4_mix(frame: Frame) -> Px4Mix:
    """``updateControlAllocationMatrixScale`` and ``normalizeControlAllocationMatrix`` for ``frame``.

    >>> from mixers.geometry import load_frame
    >>> np.round(px4_mix(load_frame("hex_x")).torque_units_Nm, 4)  # sqrt(6) L CT, sqrt(6) L CT, 6 KM CT
    array([3.1615, 3.1615, 0.5763])
    """
    B = px4_effectiveness(frame)
    dropped = [axis for axis, row in zip(("roll", "pitch", "yaw"), B[:3], strict=True) if not row.any()]
    if dropped:
        raise DesignError(f"frame '{frame.name}': PX4's allocator drops the {', '.join(dropped)} row(s): every "
                          f"entry is within {_WEAK_ROW} N m per unit command (CT = {np.abs(B[5]).max():.3g} N), "
                          "so it cannot control this frame")
    M = np.linalg.pinv(B)
    scale = np.ones(6)
    roll_pitch = []
    for axis in (ROLL, PITCH):
        count = int(np.count_nonzero(np.abs(M[:, axis]) > _NONZERO))
        roll_pitch.append(np.sqrt(M[:, axis] @ M[:, axis] / (count / 2.0)) if count else 1.0)
    scale[ROLL] = scale[PITCH] = max(roll_pitch)
    scale[YAW] = M[:, YAW].max()
    for axis in (5, 4, 3):  # PX4's order: thrust z first, whose scale stands in for an unused x or y
        magnitude = np.abs(M[:, axis])
        used = magnitude > np.finfo(np.float32).eps
        scale[axis] = magnitude.sum() / np.count_nonzero(used) if used.any() else scale[THRUST_Z]
    if not (np.all(np.isfinite(scale)) and scale[ROLL] > 0.0 and scale[YAW] > 0.0):
        raise DesignError(f"frame '{frame.name}': PX4's mix normalisation found scales {scale.tolist()}; "
                          "roll, pitch and yaw need a positive scale")
    mix = M / scale
    mix[np.abs(mix) < _NONZERO] = 0.0
    return Px4Mix(effectiveness=B, mix=mix + 0.0, scale=scale)


def _desaturation_gain(d: np.ndarray, u: np.ndarray, u_min: np.ndarray, u_max: np.ndarray) -> float:
    """``computeDesaturationGain``: ``k_min + k_max`` over the motors with ``|d_i| >= 0.2`` out of limits."""
    k_min = k_max = 0.0
    for d_i, u_i, lo, hi in zip(d.tolist(), u.tolist(), u_min.tolist(), u_max.tolist(), strict=True):
        if abs(d_i) < _WEAK_DESATURATION:
            continue
        if u_i < lo:
            k = (lo - u_i) / d_i
            k_min, k_max = min(k_min, k), max(k_max, k)
        if u_i > hi:
            k = (hi - u_i) / d_i
            k_min, k_max = min(k_min, k), max(k_max, k)
    return k_min + k_max


def _desaturate(u: np.ndarray, d: np.ndarray, u_min: np.ndarray, u_max: np.ndarray,
                increase_only: bool = False) -> None:
    """``desaturateActuators``: ``u += g d``, then ``u += g'/2 d`` (in place)."""
    gain = _desaturation_gain(d, u, u_min, u_max)
    if increase_only and gain < 0.0:
        return
    u += gain * d
    u += 0.5 * _desaturation_gain(d, u, u_min, u_max) * d


def _within(u: np.ndarray, u_min: np.ndarray, u_max: np.ndarray) -> bool:
    """``u_min <= u <= u_max`` everywhere (Python floats: cheaper than numpy's reductions for a few motors)."""
    return all(lo <= x <= hi for x, lo, hi in zip(u.tolist(), u_min.tolist(), u_max.tolist(), strict=True))


def sequential_desaturation(mix: np.ndarray, c: np.ndarray, u_min: np.ndarray, u_max: np.ndarray,
                            out: np.ndarray) -> np.ndarray:
    """``mixAirmodeDisabled`` (``MC_AIRMODE`` 0) followed by the final clip, into ``out``.

    Parameters
    ----------
    mix : (l, 6)       normalised mix ``M_n``
    c : (6,)           normalised control ``[roll, pitch, yaw, thrust_x, thrust_y, thrust_z]``
    u_min, u_max : (l,)  command limits (0 and 1 for motors)
    out : (l,)         the commands, written

    Returns
    -------
    ndarray, shape (l,)
        ``out``: the motor commands, within ``[u_min, u_max]``.
    """
    yaw_column, thrust_z = mix[:, YAW], mix[:, THRUST_Z]
    np.dot(mix, c, out=out)
    yaw = yaw_column * c[YAW]
    # Nothing saturates with or without yaw: every gain below would be 0 (the common case, one mat-vec).
    if _within(out, u_min, u_max) and _within(out - yaw, u_min, u_max):
        return out
    out -= yaw
    _desaturate(out, thrust_z, u_min, u_max, increase_only=True)
    _desaturate(out, mix[:, ROLL], u_min, u_max)
    _desaturate(out, mix[:, PITCH], u_min, u_max)
    out += yaw_column * c[YAW]
    _desaturate(out, yaw_column, u_min, u_max + MINIMUM_YAW_MARGIN * (u_max - u_min))
    _desaturate(out, thrust_z, u_min, u_max, increase_only=True)
    np.minimum(np.maximum(out, u_min, out=out), u_max, out=out)
    return out


class Px4Allocator:
    """PX4's allocation (module docstring) behind this project's virtual input.

    ``v`` is converted back to N m (``v[:3] / D``) and N (``v[3] / s``; hover trim ``m g`` for
    ``axes: moments``), then to PX4's normalised control ``c``; the commands ``c`` (0..1) leave as
    squared rotor speeds ``c w_max^2`` (absolute, ``moments_and_thrust``) or ``c w_max^2 - w_h^2``
    (about hover, ``moments``). A static allocator: ``theta_hat`` is zero and :meth:`adapt` does nothing.
    One vehicle only (no leading member axis).

    Parameters
    ----------
    inputs : VirtualInputs
        The controller's virtual input (its ``moment_scale`` D, ``thrust_scale_per_N`` s, ``speeds``).
    frame : Frame
        Geometry, ``max_rotor_speed_rad_s`` and ``mass_kg`` (hover trim).
    u_min, u_max : (l,) optional
        Motor limits on ``u`` as ``inputs.speeds`` says; the full range 0..w_max^2 by default.
    """

    #: Keeps ``u`` within the motor limits itself and says what it could not give.
    desaturates = True

    def __init__(self, inputs: VirtualInputs, frame: Frame, *, u_min: np.ndarray | None = None,
                 u_max: np.ndarray | None = None) -> None:
        if frame.mass_kg is None:
            raise DesignError(f"frame '{frame.name}': mass_kg is needed for PX4's hover thrust")
        self.px4 = px4_mix(frame)
        l = frame.motor_count
        n = 3
        self._n_v = inputs.axis_count
        self._w2_max = frame.max_rotor_speed_rad_s**2
        self._offset = (np.zeros(l) if inputs.speeds is SquaredSpeeds.ABSOLUTE else hover_speed_squared(frame))
        self._c_min = np.zeros(l) if u_min is None else (np.asarray(u_min, dtype=float) + self._offset) / self._w2_max
        self._c_max = np.ones(l) if u_max is None else (np.asarray(u_max, dtype=float) + self._offset) / self._w2_max
        moment_scale = np.asarray(inputs.moment_scale, dtype=float)
        self._v_to_c = self.px4.scale[:n] / moment_scale  # v (D tau) -> tau_n
        self._c_to_v = moment_scale / self.px4.scale[:n]  # normalised torque -> v's moment units
        self._thrust_v_to_c = (-self.px4.scale[THRUST_Z] / inputs.thrust_scale_per_N if self._n_v > n else 0.0)
        self._hover_c_z = -self.px4.scale[THRUST_Z] * frame.mass_kg * GRAVITY_M_S2
        self._B_torque = self.px4.effectiveness[:n]
        self._c = np.zeros(6)
        self._u_c = np.zeros(l)
        self._allocated = np.zeros(n)
        self._unallocated = np.zeros(n)
        self._zeros = np.zeros((l, self._n_v))

    @property
    def axis_count(self) -> int:
        return self._n_v

    @property
    def motor_count(self) -> int:
        return self._u_c.shape[0]

    @property
    def learning_rate(self) -> float:
        """A static allocator does not learn: 0."""
        return 0.0

    @property
    def theta_hat(self) -> np.ndarray:
        return self._zeros.copy()

    @property
    def unallocated(self) -> np.ndarray:
        """``c - (B u) o s`` on the torque axes in ``v``'s moment units; zero when PX4 counts it achieved."""
        return self._unallocated

    @property
    def commands(self) -> np.ndarray:
        """The last normalised motor commands ``c`` (0..1), shape (l,); a view."""
        return self._u_c

    def allocate(self, v_d: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Sequential desaturation of ``c`` for ``v_d`` (n_v,); squared rotor speeds (l,) into ``out``."""
        c = self._c
        np.multiply(v_d[:3], self._v_to_c, out=c[:3])
        c[THRUST_Z] = self._thrust_v_to_c * v_d[3] if self._n_v > 3 else self._hover_c_z
        u_c = sequential_desaturation(self.px4.mix, c, self._c_min, self._c_max, self._u_c)
        # PX4's status: c - (B u) o s on the torque axes (trims are zero for rotors)
        np.dot(self._B_torque, u_c, out=self._allocated)
        self._allocated *= self.px4.scale[:3]
        np.subtract(c[:3], self._allocated, out=self._unallocated)
        if float(self._unallocated @ self._unallocated) < _ACHIEVED:
            self._unallocated[...] = 0.0
        else:
            self._unallocated *= self._c_to_v
        np.multiply(u_c, self._w2_max, out=out)
        out -= self._offset
        return out

    def adapt(self, eps: np.ndarray, v_prev: np.ndarray, normaliser: float | np.ndarray,
              where: np.ndarray | None = None) -> None:
        """PX4's allocator does not learn."""

    def interrupt(self, members: np.ndarray | None = None) -> None:
        """Nothing learns, nothing to restart."""

    def reset(self) -> None:
        """Nothing learnt; the last status is cleared."""
        self._unallocated[...] = 0.0

    def restore(self, theta_hat: np.ndarray) -> None:
        """A static allocator has no estimate; a saved one is ignored."""
