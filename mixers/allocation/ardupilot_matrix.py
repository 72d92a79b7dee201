"""ArduPilot's matrix mixer, ``AP_MotorsMatrix::output_armed_stabilizing``, and an allocator around it.

Registered as ``ardupilot`` (:mod:`mixers.allocation.registry`). :func:`mix` follows
ArduPilot ``libraries/AP_Motors/AP_MotorsMatrix.cpp @0189a4b1`` without battery/air compensation
(gain 1), without the thrust-boost / lost-motor branch (``check_for_failed_motor``; a partial loss at
hover never engages it), with ``throttle_avg_max`` equal to the throttle input (no altitude controller)
and ``throttle_thrust_max`` 1::

    thr_best = min(0.5, thr_avg_max) ;  o_i = roll R_i + pitch P_i
    yaw_allowed = max(min_i room_i / |Y_i|, MOT_YAW_HEADROOM / 1000)
        room_i = 1 - (thr_best + o_i) if yaw Y_i > 0 else thr_best + o_i      (room_i >= 0)
    yaw = clip(yaw, -yaw_allowed, yaw_allowed)      (limit.yaw if clipped) ;  o_i += yaw Y_i
    s = 1 / (hi - lo) if hi - lo > 1 else 1 ;  s = min(s, -thr_avg_max / lo) if thr_avg_max + lo < 0
    thr_best = -s lo ;  adj = thr - thr_best
    s < 1: limit.roll = pitch = yaw, adj = 0 ;  adj < 0: adj = 0
    adj > 1 - (thr_best + s hi): clip it, limit.throttle_upper
    T_i = (thr_best + adj) Thr_i + s o_i          (normalised thrust 0..1)

The SITL stub's ArduPilot personality flies :func:`mix` itself. :class:`ArduPilotMatrixAllocator` puts it
behind this project's virtual input: ``v`` back to N m and N, to mixer inputs by the moment of one unit
of input (:func:`ardupilot_torque_units`) and throttle ``T / T_total``
(hover trim for ``axes: moments``, as the personality's pilot holds it), outputs to squared rotor speeds
``T_i w_max^2`` (thrust linear in output, ``MOT_THST_EXPO`` 0). What it could not give, in the mixer's own
model, is ``rpy_in - s rpy_used`` (the yaw clip and the scale), zero exactly when no limit was set.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..actuation import SquaredSpeeds
from ..ardupilot import nominal_factor_table, wrench_per_output
from ..errors import DesignError
from ..geometry import Frame, hover_speed_squared
from ..virtual_inputs import VirtualInputs

__all__ = ["DEFAULT_YAW_HEADROOM", "ArduPilotMatrixAllocator", "MixLimits", "ardupilot_torque_units", "mix"]

#: ``MOT_YAW_HEADROOM`` (200, AP_MotorsMulticopter.h) / 1000.
DEFAULT_YAW_HEADROOM = 0.2


@dataclass(slots=True)
class MixLimits:
    """``limit.roll/pitch/yaw/throttle_*`` flags the mixer sets (the PIDs read them next step), and
    what it did to the input: the scale ``s`` of roll, pitch and yaw, and the yaw after its clip."""

    rpy: np.ndarray  # bool, shape (3,)
    throttle_lower: bool = False
    throttle_upper: bool = False
    rpy_scale: float = 1.0
    yaw_used: float = 0.0


def mix(factors: np.ndarray, rpy: np.ndarray, throttle: float, *, yaw_headroom: float = DEFAULT_YAW_HEADROOM,
        ) -> tuple[np.ndarray, MixLimits]:
    """Motor thrust outputs (0..1) for the rate controller's outputs, as ``output_armed_stabilizing``.

    Parameters
    ----------
    factors : ndarray, shape (l, 4)
        Factor table, columns roll, pitch, yaw, throttle.
    rpy : ndarray, shape (3,)
        Roll, pitch, yaw input (P+I+D plus FF), normalised.
    throttle : float
        Throttle input in 0..1.
    yaw_headroom : float
        ``MOT_YAW_HEADROOM`` / 1000 (default 200).

    Returns
    -------
    outputs : ndarray, shape (l,)
        Thrust outputs clipped to [0, 1] (as ``output_to_motors`` constrains them).
    limits : MixLimits
    """
    roll_f, pitch_f, yaw_f, throttle_f = factors[:, 0], factors[:, 1], factors[:, 2], factors[:, 3]
    roll, pitch, yaw = (float(v) for v in rpy)
    limits = MixLimits(rpy=np.zeros(3, dtype=bool))
    throttle_thrust = float(throttle)
    throttle_thrust_max = 1.0
    if throttle_thrust <= 0.0:
        throttle_thrust = 0.0
        limits.throttle_lower = True
    if throttle_thrust >= throttle_thrust_max:
        throttle_thrust = throttle_thrust_max
        limits.throttle_upper = True
    throttle_avg_max = throttle_thrust  # no altitude controller: the average may not exceed the input
    throttle_best_rpy = min(0.5, throttle_avg_max)

    rp = roll * roll_f + pitch * pitch_f
    yaw_allowed = 1.0
    for i in range(factors.shape[0]):
        if yaw_f[i] != 0.0:
            if yaw * yaw_f[i] > 0.0:
                room = max(1.0 - (throttle_best_rpy + rp[i]), 0.0)
            else:
                room = max(throttle_best_rpy + rp[i], 0.0)
            yaw_allowed = min(yaw_allowed, abs(room / yaw_f[i]))
    yaw_allowed = max(yaw_allowed, yaw_headroom)
    if abs(yaw) > yaw_allowed:
        yaw = min(max(yaw, -yaw_allowed), yaw_allowed)
        limits.rpy[2] = True
    limits.yaw_used = yaw

    rpy_out = rp + yaw * yaw_f
    rpy_low = min(1.0, float(rpy_out.min()))
    rpy_high = max(-1.0, float(rpy_out.max()))
    rpy_scale = 1.0
    if rpy_high - rpy_low > 1.0:
        rpy_scale = 1.0 / (rpy_high - rpy_low)
    if throttle_avg_max + rpy_low < 0.0:
        rpy_scale = min(rpy_scale, -throttle_avg_max / rpy_low)
    rpy_high *= rpy_scale
    rpy_low *= rpy_scale
    throttle_best_rpy = -rpy_low
    thr_adj = throttle_thrust - throttle_best_rpy
    if rpy_scale < 1.0:
        limits.rpy[:] = True
        if thr_adj > 0.0:
            limits.throttle_upper = True
        thr_adj = 0.0
    elif thr_adj < 0.0:
        thr_adj = 0.0
    elif thr_adj > 1.0 - (throttle_best_rpy + rpy_high):
        thr_adj = 1.0 - (throttle_best_rpy + rpy_high)
        limits.throttle_upper = True
    limits.rpy_scale = rpy_scale
    outputs = (throttle_best_rpy + thr_adj) * throttle_f + rpy_scale * rpy_out
    return np.clip(outputs, 0.0, 1.0), limits


def ardupilot_torque_units(frame: Frame) -> np.ndarray:
    """Moment (N m) of one unit of mixer input about roll, pitch and yaw, shape (3,).

    The diagonal of ``W = M_T F`` (:func:`mixers.ardupilot.wrench_per_output` times the normalised factor
    table), thrust linear in output (``MOT_THST_EXPO`` 0). A frame whose table couples the axes
    (off-diagonal terms above 1e-9 of the diagonal) is refused: one number per axis would not describe it.

    >>> from mixers.geometry import load_frame
    >>> np.round(ardupilot_torque_units(load_frame("hex_x")), 4)  # 1.5 L T_max, sqrt(3) L T_max, 3 KM T_max
    array([1.936 , 2.2355, 0.2882])
    """
    W = wrench_per_output(frame) @ nominal_factor_table(frame)
    units = np.diag(W)[:3].copy()
    coupling = np.abs(W[:3, :3] - np.diag(units))
    if not np.all(units > 0.0) or coupling.max() > 1e-9 * units.max():
        raise DesignError(f"frame '{frame.name}': ArduPilot's factor table gives the moments {W[:3, :3].tolist()} "
                          "per unit input; expected a positive diagonal and no coupling")
    return units


class ArduPilotMatrixAllocator:
    """:func:`mix` with the frame's nominal factor table behind the controller's virtual input.

    A static allocator (``theta_hat`` zero, :meth:`adapt` a no-op) that keeps ``u`` within the motor
    range itself. One vehicle only (no leading member axis).

    Parameters
    ----------
    inputs : VirtualInputs
        The controller's virtual input (``moment_scale`` D, ``thrust_scale_per_N`` s, ``speeds``).
    frame : Frame
        Geometry, ``max_rotor_speed_rad_s`` and ``mass_kg`` (hover throttle).
    yaw_headroom : float
        ``MOT_YAW_HEADROOM`` / 1000.
    """

    desaturates = True

    def __init__(self, inputs: VirtualInputs, frame: Frame, *, yaw_headroom: float = DEFAULT_YAW_HEADROOM) -> None:
        if frame.mass_kg is None:
            raise DesignError(f"frame '{frame.name}': mass_kg is needed for the hover throttle")
        self.factors = nominal_factor_table(frame)
        self.yaw_headroom = float(yaw_headroom)
        units = ardupilot_torque_units(frame)
        moment_scale = np.asarray(inputs.moment_scale, dtype=float)
        self._v_to_input = 1.0 / (moment_scale * units)
        self._input_to_v = moment_scale * units
        self._n_v = inputs.axis_count
        w2 = frame.max_rotor_speed_rad_s**2
        self._w2_max = w2
        hover = hover_speed_squared(frame)
        self._offset = np.zeros(frame.motor_count) if inputs.speeds is SquaredSpeeds.ABSOLUTE else hover
        self.hover_throttle = float(np.mean(hover) / w2)  # as the personality's pilot holds it
        total_thrust_N = float((wrench_per_output(frame) @ self.factors)[3, 3])
        self._v_to_throttle = (1.0 / (inputs.thrust_scale_per_N * total_thrust_N) if self._n_v > 3 else 0.0)
        self._rpy = np.zeros(3)
        self._unallocated = np.zeros(3)
        self.limits = MixLimits(rpy=np.zeros(3, dtype=bool))
        self._zeros = np.zeros((frame.motor_count, self._n_v))

    @property
    def axis_count(self) -> int:
        return self._n_v

    @property
    def motor_count(self) -> int:
        return self.factors.shape[0]

    @property
    def learning_rate(self) -> float:
        return 0.0

    @property
    def theta_hat(self) -> np.ndarray:
        return self._zeros.copy()

    @property
    def unallocated(self) -> np.ndarray:
        """``rpy_in - s rpy_used`` in ``v``'s moment units: zero unless the mixer set a limit."""
        return self._unallocated

    def allocate(self, v_d: np.ndarray, out: np.ndarray) -> np.ndarray:
        """:func:`mix` of ``v_d`` (n_v,); squared rotor speeds (l,) into ``out``."""
        rpy = np.multiply(v_d[:3], self._v_to_input, out=self._rpy)
        throttle = self._v_to_throttle * float(v_d[3]) if self._n_v > 3 else self.hover_throttle
        outputs, limits = mix(self.factors, rpy, throttle, yaw_headroom=self.yaw_headroom)
        self.limits = limits
        if limits.rpy_scale == 1.0 and not limits.rpy[2]:
            self._unallocated[...] = 0.0
        else:
            self._unallocated[:2] = (1.0 - limits.rpy_scale) * rpy[:2]
            self._unallocated[2] = rpy[2] - limits.rpy_scale * limits.yaw_used
            self._unallocated *= self._input_to_v
        np.multiply(outputs, self._w2_max, out=out)
        out -= self._offset
        return out

    def adapt(self, eps: np.ndarray, v_prev: np.ndarray, normaliser: float | np.ndarray,
              where: np.ndarray | None = None) -> None:
        """The mixer does not learn."""

    def interrupt(self, members: np.ndarray | None = None) -> None:
        """Nothing learns, nothing to restart."""

    def reset(self) -> None:
        self._unallocated[...] = 0.0

    def restore(self, theta_hat: np.ndarray) -> None:
        """A static allocator has no estimate; a saved one is ignored."""
