"""Adaptive allocation in an autopilot's normalised units: learning a mixer's factor table.

An autopilot such as ArduPilot runs its own rate controller and mixes its
normalised outputs ``v = [roll, pitch, yaw, throttle]`` (roll/pitch/yaw in
-1..1, throttle in 0..1) into motor outputs ``c = F v`` (0..1 each) with a
factor table ``F`` (l x 4; columns roll, pitch, yaw, throttle). Here the
companion learns ``theta_hat`` so that ``F = F_nominal + theta_hat`` restores the
nominal behaviour of the vehicle when motors lose effectiveness.

Normalised plant (derivation)
-----------------------------
A motor output ``c_i`` in 0..1 is normalised *thrust* (ArduPilot linearises its
thrust curve with ``MOT_THST_EXPO``; the SITL stub commands ``w^2 = c w_max^2``),
so rotor i gives thrust ``k_l,i w_max^2 c_i`` and the rotor columns of
:func:`mixers.geometry.effectiveness_matrix` scale by ``w_max^2``. Per unit motor
output (``G``, 4 x l)::

    G[0:3] = M w_max^2                      body moment, N m
    G[3]   = -k_l w_max^2 / m               body-z specific force, m/s^2 (about -g in hover)

With the true effectiveness ``Lambda = diag(lambda_i)`` and sampling period ``dt``
the rates and the accelerometer's z reading obey, neglecting gyroscopic terms
and motor lag::

    x(k+1) = A x(k) + S G Lambda F v(k),   x = [p, q, r, a_z],
    A = diag(1, 1, 1, 0),   S = blockdiag(dt J^-1, 1).

The nominal table gives ``D = G F_nominal`` (4 x 4; diagonal for a symmetric
frame: the moment per unit roll/pitch/yaw command and the specific force per unit
throttle). With ``M_n = D^-1 G`` and ``B = S D`` this is the paper's plant
``x(k+1) = A x(k) + B M_n Lambda u(k)``, ``u = (F_nominal + theta_hat) v``, where
``M_n F_nominal = I``: ``F_nominal`` takes the place of ``M^+`` and the ideal
``theta*`` satisfies ``M_n Lambda (F_nominal + theta*) = I``.

Update law (10) in prediction-error form
----------------------------------------
``e(k+1) - A_r e(k) = x(k+1) - A x(k) - B v(k) =: eps(k+1)`` (Sisson et al., from
(8), (9), (11)), so the law needs the autopilot's own ``v``, not a reference
model::

    theta_hat(k+1) = theta_hat(k) - eta0 M_n^T B^-1 eps(k+1) v(k)^T / (1 + e(k)^T P e(k))

with ``e`` the rate error against the autopilot's desired rate (zero where it is
not reported) and ``P`` from the scenario's reference model (normaliser only).

Bound (19) for this design
--------------------------
(19) asks ``eta0 lambda_max(M_n M_n^T) m* < 2`` with ``m* = sup ||v||^2 / (1 + e^T P e)``.
The autopilot clips ``v`` to the box above and the normaliser is at least 1, so
``m* <= n`` (3 or 4 axes): ``eta0_max = 2 / (n lambda_max(M_n M_n^T))`` holds for any
command the autopilot can give.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .allocation import update_law
from .design import check_square
from .errors import DesignError
from .geometry import Frame, effectiveness_matrix, thrust_vector

#: Columns of a factor table, in ArduPilot's ``motor_factor_table`` order.
FACTOR_COLUMNS = ("roll", "pitch", "yaw", "throttle")
#: Acceptance box of a factor (ArduPilot bridge protocol): roll/pitch/yaw in [-1, 1], throttle in [0, 1].
FACTOR_MIN = np.array([-1.0, -1.0, -1.0, 0.0])
FACTOR_MAX = np.array([1.0, 1.0, 1.0, 1.0])
#: Largest throttle factor the estimate may reach before :meth:`FactorTableAdapter.table`
#: rescales the column: full share for a motor at half its effectiveness.
THROTTLE_FACTOR_CEILING = 2.0


def output_effectiveness(frame: Frame) -> np.ndarray:
    """``G`` (4 x l): body moment (N m, rows 0-2) and body-z specific force (m/s^2, row 3)
    per unit motor output ``c`` in 0..1 (see the module docstring).

    Raises
    ------
    DesignError
        The frame has no ``mass_kg`` (the specific force needs it).
    """
    if frame.mass_kg is None:
        raise DesignError(f"frame '{frame.name}': mass_kg is needed for the thrust axis of the factor table")
    w2_max = frame.max_rotor_speed_rad_s**2
    return np.vstack([effectiveness_matrix(frame) * w2_max, -thrust_vector(frame) * w2_max / frame.mass_kg])


@dataclass(frozen=True, kw_only=True, slots=True)
class NormalisedPlant:
    """The plant of the module docstring for one frame, table and sampling period.

    Attributes
    ----------
    F_nominal : (l, 4)  nominal factor table
    G : (4, l)          effectiveness per unit motor output
    D : (4, 4)          ``G F_nominal``
    M_n : (4, l)        ``D^-1 G`` (so ``M_n F_nominal = I``)
    A, B : (4, 4)       ``diag(1, 1, 1, 0)`` and ``S D``
    eta0_max : float    bound (19) with ``m* = 4`` (the command box)
    period_s : float    the sample period dt (s)
    """

    F_nominal: np.ndarray
    G: np.ndarray
    D: np.ndarray
    M_n: np.ndarray
    A: np.ndarray
    B: np.ndarray
    eta0_max: float
    period_s: float


def normalised_plant(frame: Frame, F_nominal: np.ndarray, period_s: float) -> NormalisedPlant:
    """Build :class:`NormalisedPlant` (``period_s`` is the sample period, s)."""
    G = output_effectiveness(frame)
    l = frame.motor_count
    F = np.asarray(F_nominal, dtype=float)
    if F.shape != (l, 4) or not np.all(np.isfinite(F)):
        raise DesignError(f"F_nominal: expected a finite {l} x 4 factor table, found shape {F.shape}")
    if not np.isfinite(period_s) or period_s <= 0.0:
        raise DesignError(f"period_s: must be a finite number > 0, found {period_s!r}")
    D = G @ F
    if np.linalg.matrix_rank(D) < 4:
        raise DesignError(f"frame '{frame.name}': the nominal factor table leaves an axis uncontrolled (G F rank "
                          f"{np.linalg.matrix_rank(D)} < 4)")
    M_n = np.linalg.solve(D, G)
    S = np.eye(4)
    S[:3, :3] = period_s * np.linalg.inv(frame.inertia_kg_m2)
    A = np.diag([1.0, 1.0, 1.0, 0.0])
    eta0_max = 2.0 / (4.0 * float(np.linalg.eigvalsh(M_n @ M_n.T).max()))
    return NormalisedPlant(F_nominal=F.copy(), G=G, D=D, M_n=M_n, A=A, B=S @ D, eta0_max=eta0_max,
                           period_s=float(period_s))


class FactorTableAdapter:
    """Law (10) on a factor table, from the autopilot's samples (module docstring).

    Parameters
    ----------
    plant : NormalisedPlant
    P : ndarray, shape (3, 3)
        Lyapunov matrix of the reference model (normaliser ``1 + e^T P e``, e in rad/s).
    eta0 : float
        Learning rate, ``0 < eta0 < plant.eta0_max``.
    table_time_s : float
        Time constant (s) of the first-order low-pass between the estimate and :meth:`table`
        (0: the table is the estimate itself). See "Gyro noise" below.

    Notes
    -----
    The estimate is kept inside a box (a projection onto a convex set): roll, pitch
    and yaw factors of ``F_nominal + theta_hat`` within the acceptance limits
    :data:`FACTOR_MIN`..:data:`FACTOR_MAX`, throttle factors within 0..
    :data:`THROTTLE_FACTOR_CEILING`. A throttle factor above 1 (a weak motor asked for
    more than full share) cannot be sent; :meth:`table` then scales the throttle column
    so its largest factor is 1, as ``AP_MotorsMatrix`` normalises throttle factors: the
    collective thrust per unit throttle drops (the autopilot's own throttle control
    makes that up), the moments from throttle stay balanced.

    The table the autopilot really flew (``theta_loaded``) may differ from the
    estimate (tables go out every few samples, slew-limited, throttle scaled); the
    prediction error is re-based to the estimate with
    ``eps + B M_n (theta_hat - theta_loaded) v`` (exact for ``Lambda = I``, first order
    in ``1 - lambda`` otherwise).

    *Gyro noise.* With measured rates ``x_m = x + n`` the prediction error carries
    ``n(k+1) - n(k)``, so every step moves the estimate by ``-g (n(k+1) - n(k)) v(k)^T``
    (``g = eta0 M_n^T B^-1 / nu``). Along a slowly varying command (the throttle column's
    regressor is the hover throttle) these steps telescope: the estimate carries a term
    ``-g n(k) v^T`` that follows the current noise sample, a bounded jitter rather than a
    drift, which a table sent from it feeds to the motors as a thrust disturbance at the table
    rate. :meth:`table` is therefore built from the estimate passed through a first-order
    low-pass of time constant ``table_time_s`` (``theta_table <- theta_table + a (theta_hat -
    theta_table)``, ``a = 1 - exp(-dt / table_time_s)``, once per :meth:`adapt`): white jitter
    is cut to ``sqrt(a / (2 - a))`` of itself (0.22 at 0.1 s and 100 Hz) while the estimate's
    own motion, seconds at the bound (19), is delayed by ``table_time_s``. The law itself (the
    estimate, the prediction error's re-basing to it, the bound) is unchanged.
    """

    def __init__(self, plant: NormalisedPlant, *, P: np.ndarray, eta0: float, table_time_s: float = 0.0) -> None:
        self.plant = plant
        self._P = check_square(P, "P", 3)
        if not np.isfinite(eta0) or not 0.0 < eta0 < plant.eta0_max:
            raise DesignError(f"eta0: {eta0!r} must be > 0 and below the learning-rate bound (19) "
                              f"eta0_max = {plant.eta0_max:.6g} of the normalised design")
        if not (math.isfinite(table_time_s) and table_time_s >= 0.0):
            raise DesignError(f"table_time_s: must be a finite number >= 0, found {table_time_s!r}")
        self.eta0 = float(eta0)
        self.table_time_s = float(table_time_s)
        #: Per-step weight of the estimate in the table's low-pass (1: the table is the estimate).
        self._table_weight = 1.0 - math.exp(-plant.period_s / table_time_s) if table_time_s > 0.0 else 1.0
        self._gain = update_law.learning_gain(self.eta0, plant.M_n, np.linalg.inv(plant.B))  # (l, 4)
        self._BM = plant.B @ plant.M_n
        self._theta = np.zeros_like(plant.F_nominal)
        self._theta_table = np.zeros_like(plant.F_nominal)  # the estimate through the table's low-pass
        self._row = np.zeros(plant.F_nominal.shape[0])
        self._rank1 = np.zeros_like(plant.F_nominal)
        self._theta_min = FACTOR_MIN - plant.F_nominal
        self._theta_max = np.array([1.0, 1.0, 1.0, THROTTLE_FACTOR_CEILING]) - plant.F_nominal

    @property
    def theta_hat(self) -> np.ndarray:
        """Current estimate, shape (l, 4); a copy."""
        return self._theta.copy()

    @property
    def theta_table(self) -> np.ndarray:
        """The estimate through the table's low-pass (class notes, "Gyro noise"), shape (l, 4); a copy."""
        return self._theta_table.copy()

    def table(self) -> np.ndarray:
        """``F_nominal + theta_table`` (l x 4), throttle column scaled into 0..1 (class notes); with
        ``table_time_s = 0`` the estimate itself."""
        table = self.plant.F_nominal + self._theta_table
        largest = table[:, 3].max()
        if largest > 1.0:
            table[:, 3] /= largest
        return table

    def prediction_error(self, x_prev: np.ndarray, v_prev: np.ndarray, x_now: np.ndarray,
                         theta_loaded: np.ndarray) -> np.ndarray:
        """``eps(k+1)`` (4,) re-based to the estimate; entry 3 is NaN when a_z is not measured.

        ``x_*`` are ``[p, q, r, a_z]`` (rad/s, m/s^2), ``v_prev`` the mixer input ``v(k)``.
        """
        p = self.plant
        known_prev = np.where(np.isfinite(x_prev), x_prev, 0.0)  # A ignores a_z(k); keep a NaN out of the rates
        eps = x_now - p.A @ known_prev - p.B @ v_prev
        return eps + self._BM @ ((self._theta - theta_loaded) @ v_prev)

    def adapt(self, eps: np.ndarray, v_prev: np.ndarray, e_prev: np.ndarray) -> None:
        """One step of (10) (:mod:`mixers.allocation.update_law`), then the box; a non-finite thrust
        entry of ``eps`` adapts the moment rows only."""
        eps = np.where(np.isfinite(eps), eps, 0.0)
        row = update_law.direction(self._gain, eps, update_law.normaliser(self._P, e_prev), self._row)
        update_law.rank_one_step(self._theta, row, np.asarray(v_prev, dtype=float), self._rank1)
        np.clip(self._theta, self._theta_min, self._theta_max, out=self._theta)
        if self._table_weight == 1.0:
            self._theta_table[...] = self._theta
        else:  # inside the box too: a convex combination of points in it
            self._theta_table += self._table_weight * (self._theta - self._theta_table)

    def restore(self, theta_hat: np.ndarray) -> None:
        theta = np.asarray(theta_hat, dtype=float)
        if theta.shape != self._theta.shape or not np.all(np.isfinite(theta)):
            raise DesignError(f"theta_hat: expected a finite {self._theta.shape[0]} x 4 array, found shape "
                              f"{theta.shape}")
        self._theta[...] = np.clip(theta, self._theta_min, self._theta_max)
        self._theta_table[...] = self._theta  # the low-pass starts afresh at the restored estimate


def slew_limited(previous: np.ndarray, target: np.ndarray, max_step: float) -> np.ndarray:
    """``previous`` moved towards ``target`` by at most ``max_step`` per entry."""
    return previous + np.clip(target - previous, -max_step, max_step)
