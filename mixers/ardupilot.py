"""ArduPilot motor factor tables: the nominal table of a frame and the oracle table for a fault.

ArduPilot's matrix mixer (``AP_MotorsMatrix::output_armed_stabilizing``) gives motor ``i``
the thrust output (0..1, before desaturation)::

    out_i = throttle * F[i, 3] + roll * F[i, 0] + pitch * F[i, 1] + yaw * F[i, 2]

for the rate controller's normalised outputs roll, pitch, yaw in -1..1 and throttle in 0..1.
``F`` (shape (l, 4), columns roll, pitch, yaw, throttle) is the *factor table*; with
``FRAME_CLASS = 17`` a Lua script loads it (``Motors_dynamic:load_factors``) and ArduPilot uses
it as given, without renormalising.

Nominal table (:func:`nominal_factor_table`)
--------------------------------------------
``AP_MotorsMatrix::add_motor_raw`` takes raw factors and ``normalise_rpy_factors`` scales each
of roll, pitch and yaw so that its largest magnitude is 0.5 and the throttle factors so that
the largest is 1 (negative throttle factors become 0). Our raw factors are the frame's own
moment and thrust coefficients (:func:`mixers.geometry.effectiveness_matrix`: roll ``-y k_l``,
pitch ``x k_l``, yaw ``spin k_d``; throttle ``k_l``), which for equal rotors are ArduPilot's
``cos(angle + 90 deg)``, ``cos(angle)`` and ``+-1`` up to a common scale per column; the
normalisation removes that scale. The signs agree because both use FRD axes with a
counter-clockwise rotor (seen from above) yawing the body positively.

Oracle table (:func:`oracle_factor_table`)
------------------------------------------
With motor outputs ``out`` mapped to thrust linearly (``w^2 = out * w_max^2``), the wrench
(roll, pitch, yaw moment in N m; thrust in N) of the vehicle is ``M_T Lambda out`` with
``M_T = w_max^2 [M; k_l^T]`` (shape (4, l)) and per-motor effectiveness ``Lambda``. The
nominal table gives the wrench per unit of virtual command ``W = M_T F_nominal`` (4 x 4) on an
intact vehicle. The best a table can do on the degraded vehicle is to give the same ``W``:

    F_oracle = (M_T Lambda)^+ M_T F_nominal

(the least-norm exact solution while ``M_T Lambda`` has rank 4). Its throttle column is then
scaled so its largest factor is 1, as ArduPilot normalises throttle factors: that changes only
the collective thrust per unit throttle, never a moment (the throttle column's moment is that
of the nominal table, zero for a balanced frame).
"""

from __future__ import annotations

import numpy as np

from .errors import ConfigError
from .geometry import Frame, effectiveness_matrix, thrust_vector

__all__ = [
    "FACTOR_AXES",
    "nominal_factor_table",
    "oracle_factor_table",
    "wrench_per_output",
]

#: Column order of a factor table.
FACTOR_AXES = ("roll", "pitch", "yaw", "throttle")

_RPY_SCALE = 0.5  # normalise_rpy_factors: largest roll/pitch/yaw magnitude


def _normalise(raw: np.ndarray) -> np.ndarray:
    """``normalise_rpy_factors`` on raw factors (l, 4): roll/pitch/yaw to +-0.5, throttle to max 1."""
    table = raw.astype(float).copy()
    for column in range(3):
        largest = np.abs(table[:, column]).max()
        if largest > 0.0:
            table[:, column] = _RPY_SCALE * table[:, column] / largest  # as ArduPilot: 0.5 * f / max
    throttle = np.maximum(table[:, 3], 0.0)
    largest = throttle.max()
    table[:, 3] = throttle / largest if largest > 0.0 else throttle
    return table + 0.0  # -0.0 -> 0.0


def nominal_factor_table(frame: Frame) -> np.ndarray:
    """The frame's factor table as ``AP_MotorsMatrix`` normalises it.

    Returns
    -------
    ndarray, shape (l, 4)
        Columns roll, pitch, yaw (largest magnitude 0.5 each) and throttle (largest 1);
        row ``i`` is rotor ``i + 1`` of the frame file.
    """
    raw = np.column_stack([effectiveness_matrix(frame).T, thrust_vector(frame)])
    return _normalise(raw)


def wrench_per_output(frame: Frame) -> np.ndarray:
    """``M_T``: roll, pitch, yaw moment (N m) and thrust (N) per unit motor output, shape (4, l).

    Motor output 1 means ``w^2 = w_max^2`` (thrust linear in output, no ``MOT_THST_EXPO``).
    """
    rows = np.vstack([effectiveness_matrix(frame), thrust_vector(frame)])
    return rows * frame.max_rotor_speed_rad_s**2


def oracle_factor_table(frame: Frame, effectiveness: np.ndarray) -> np.ndarray:
    """The factor table that gives the degraded vehicle the nominal wrench per virtual command.

    ``F = (M_T Lambda)^+ M_T F_nominal`` (module docstring), throttle column then scaled to a
    largest factor of 1.

    Parameters
    ----------
    frame : Frame
    effectiveness : ndarray, shape (l,)
        True per-motor effectiveness Lambda_i in [0, 1] (only a simulator knows it).

    Returns
    -------
    ndarray, shape (l, 4)
        Columns roll, pitch, yaw, throttle. Values are not clipped: a fault severe enough to
        need factors beyond ArduPilot's ranges shows as such (the bridge script refuses them).

    Raises
    ------
    ConfigError
        ``effectiveness`` has the wrong shape or values outside [0, 1], or leaves
        ``M_T Lambda`` with rank below 4 (no table can restore the nominal wrench).
    """
    lam = np.asarray(effectiveness, dtype=float)
    if lam.shape != (frame.motor_count,) or not np.all((lam >= 0.0) & (lam <= 1.0)):
        raise ConfigError(
            f"effectiveness: expected {frame.motor_count} values in [0, 1], found {np.asarray(effectiveness).tolist()}"
        )
    m_t = wrench_per_output(frame)
    degraded = m_t * lam
    rank = np.linalg.matrix_rank(degraded)
    if rank < 4:
        raise ConfigError(f"effectiveness {lam.tolist()}: M_T Lambda has rank {rank}, no table restores the wrench")
    table = np.linalg.pinv(degraded) @ (m_t @ nominal_factor_table(frame))
    largest = table[:, 3].max()
    if largest > 0.0:
        table[:, 3] /= largest
    return table + 0.0
