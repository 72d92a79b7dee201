"""Weighted least-squares priority allocation (Paparazzi's ``wls_alloc``), optionally with INDI's online
effectiveness estimate (LMS).

Registered as ``wls`` (fixed effectiveness) and ``wls_lms`` (:mod:`mixers.allocation.registry`). Sources:
Paparazzi ``sw/airborne/firmwares/rotorcraft/stabilization/wls/wls_alloc.c @2090dbbc`` (the active-set
solver; Smeur, Hoppener, de Wagter, "Prioritized control allocation for quadrotors subject to
saturation", IMAV 2017) and ``stabilization_indi.c @0001342e`` (its call, the weights, the LMS).

Problem
-------
For the effectiveness ``G`` (n_v x l), the objective ``v`` and bounds ``u_min <= u <= u_max``::

    min_u  || gamma W_v (G u - v) ||^2 + || W_u (u - u_p) ||^2

(Paparazzi's ``gamma_sq`` argument multiplies the rows as written, not squared.) Paparazzi calls it with
``W_v = {1000, 1000, 1, 100}`` (roll, pitch, yaw, thrust), ``gamma = 10000``, ``W_u = I``, the preferred
command ``u_p = 0`` (``act_pref``), at most 10 iterations, starting from the midpoint of the bounds with
every actuator free. On the increments ``du = u - u_f`` with bounds ``[u_min - u_f, u_max - u_f]``, objective
``v - G u_f`` and ``du_p = u_p - u_f``: the same problem as this one in absolute ``u``.

:func:`wls_alloc` is that primal active-set method: solve the free actuators' least-squares step; if it
leaves the box, go to the first bound on the way and fix that actuator there; if it stays inside,
free every fixed actuator whose Lagrange multiplier ``W o (A^T d)`` is negative, and stop when none is.
Differences: float64, feasibility checked exactly (Paparazzi tolerates one command unit, 1/9600 of the
range, outside), an actuator that reaches a bound is put exactly on it, ``u_p`` indexed as intended.

Units of :class:`WlsAllocator`
------------------------------
Commands ``c`` normalised 0..1 (``w^2 = c w_max^2``); ``G = [J^-1 M; k^T / m] w_max^2`` (rad/s^2 and
m/s^2 per unit command); ``v = [J^-1 tau; T / m]`` from the controller's ``[D tau; s T]`` (hover trim ``m g``
for ``axes: moments``). Paparazzi counts commands in ``MAX_PPRZ = 9600`` units; with its ``gamma`` in
those units the regulariser ``||u||`` would take about 14 % of a yaw demand on ``hex_x`` (its airframes
are smaller and stiffer in yaw); in normalised commands it leaves less than 1e-8 of any demand
(``hex_x``: 1.7e-9 in yaw) while no bound is active, and that residual is reported as allocated:
:attr:`WlsAllocator.unallocated` is ``tau_d - J G_m c`` when some actuator is at a bound, 0 otherwise.

Online effectiveness (``wls_lms``, Paparazzi's ``lms_estimation``)
------------------------------------------------------------------
What the LMS needs and where it comes from through the :class:`~mixers.allocation.base.Allocator` seam:

- the filtered actuator increments: the allocator knows every command ``c(k)`` it produced; it runs the
  first-order actuator model (``d = 1 - exp(-dt / T_m)``, the frame's motor lag) and a BW2 at
  ``STABILIZATION_INDI_ESTIMATION_FILT_CUTOFF`` (4 Hz) on it, ``dc_f = (c_f(k) - c_f(k-1)) / dt``;
- the filtered angular acceleration change: each :meth:`adapt` brings ``eps(k) = x(k+1) - x(k) - B tau_d(k)``
  and ``v(k)``, and ``B_v v(k) = B tau_d(k)``, so ``x(k+1) - x(k) = eps + B_v v(k)`` exactly, whatever the
  feedback law. ``(x(k+1) - x(k)) / dt`` through the same 4 Hz BW2 is the derivative of the filtered rate
  (the filter is linear), and its first difference over ``dt`` the second derivative ``wdd``.

Then, per moment axis ``i`` (Paparazzi's matrix version; ``mu1`` per axis)::

    err_i = sum_j G_ij dc_f,j - wdd_i ;    G_ij -= mu_i dc_f,j err_i
    G_ij within [G0_ij / F, G0_ij F] (sign kept; F = INDI_ALLOWED_G_FACTOR, 2 in Paparazzi)

``mu`` in these units is Paparazzi's ``mu1 = {1e-5, 1e-5, 3e-6}`` times ``STABILIZATION_INDI_ADAPTIVE_MU``
(0.001, its input scale) times ``MAX_PPRZ^2 / INDI_G_SCALING`` (9600^2 / 1000): the same update in
physical terms. Not estimated: the thrust row (it needs the accelerometer, which does not reach the
allocator) and the rotor-inertia term ``G2``. The controller calls :meth:`adapt` only after steps it did
not count as saturated (:mod:`mixers.controller`); after :meth:`interrupt` the acceleration filter
restarts from the next sample and that sample does not update ``G``. One vehicle only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..actuation import SquaredSpeeds
from ..errors import DesignError
from ..filters import Butterworth2LowPass
from ..geometry import GRAVITY_M_S2, Frame, effectiveness_matrix, hover_speed_squared, thrust_vector
from ..virtual_inputs import VirtualInputs

__all__ = [
    "WLS_GAMMA",
    "WLS_PRIORITIES",
    "LmsSettings",
    "WlsAllocator",
    "WlsSolution",
    "paparazzi_lms_rates",
    "wls_alloc",
]

#: stabilization_indi.c: ``Wv`` (roll, pitch, yaw, thrust) and the call's ``gamma_sq`` and iteration cap.
WLS_PRIORITIES = (1000.0, 1000.0, 1.0, 100.0)
WLS_GAMMA = 10000.0
WLS_MAX_ITERATIONS = 10
MAX_PPRZ = 9600.0
INDI_G_SCALING = 1000.0
#: Paparazzi's LMS rates ``mu1`` for roll, pitch, yaw and its input scale ``STABILIZATION_INDI_ADAPTIVE_MU``.
PAPARAZZI_MU1 = (1e-5, 1e-5, 3e-6)
PAPARAZZI_ADAPTIVE_MU = 0.001


def paparazzi_lms_rates() -> np.ndarray:
    """Paparazzi's ``mu1`` (roll, pitch, yaw) in normalised-command units (module docstring), shape (3,).

    >>> np.round(paparazzi_lms_rates(), 7)
    array([0.0009216, 0.0009216, 0.0002765])
    """
    return np.array(PAPARAZZI_MU1) * PAPARAZZI_ADAPTIVE_MU * MAX_PPRZ**2 / INDI_G_SCALING


@dataclass(frozen=True, kw_only=True, slots=True)
class WlsSolution:
    """What :func:`wls_alloc` found.

    Attributes
    ----------
    u : (l,)          the commands, within the bounds
    iterations : int  iterations used
    converged : bool  the multipliers said optimal before the iteration cap
    active : (l,)     -1 at the lower bound, +1 at the upper, 0 free (int)
    """

    u: np.ndarray
    iterations: int
    converged: bool
    active: np.ndarray


def wls_matrix(G: np.ndarray, priorities: np.ndarray | tuple[float, ...] = WLS_PRIORITIES,
               gamma: float = WLS_GAMMA) -> np.ndarray:
    """``A = [gamma W_v G; I]`` ((n_v + l) x l), whose least-squares problem ``||A u - b||`` is the WLS cost."""
    G = np.asarray(G, dtype=float)
    weights = gamma * np.asarray(priorities, dtype=float)[: G.shape[0]]
    return np.vstack([weights[:, None] * G, np.eye(G.shape[1])])


def wls_alloc(G: np.ndarray, v: np.ndarray, u_min: np.ndarray, u_max: np.ndarray, *,
              priorities: np.ndarray | tuple[float, ...] = WLS_PRIORITIES, gamma: float = WLS_GAMMA,
              u_preferred: np.ndarray | None = None, u_guess: np.ndarray | None = None,
              max_iterations: int = WLS_MAX_ITERATIONS) -> WlsSolution:
    """The active-set solution of the bounded weighted least-squares problem (module docstring).

    Parameters
    ----------
    G : (n_v, l)            effectiveness
    v : (n_v,)              objective
    u_min, u_max : (l,)     bounds, ``u_min <= u_max``
    priorities : (n_v,)     ``W_v``
    gamma : float           weight of the objective against ``||u - u_p||``
    u_preferred : (l,)      ``u_p`` (0 by default, Paparazzi's ``act_pref``)
    u_guess : (l,)          start, within the bounds (their midpoint by default)
    max_iterations : int

    Returns
    -------
    WlsSolution
    """
    A = wls_matrix(G, priorities, gamma)
    n_v, n_u = np.shape(G)
    weights = gamma * np.asarray(priorities, dtype=float)[:n_v]
    u_p = np.zeros(n_u) if u_preferred is None else np.asarray(u_preferred, dtype=float)
    b = np.concatenate([weights * np.asarray(v, dtype=float), u_p])
    return active_set(A, b, u_min, u_max, u_guess=u_guess, max_iterations=max_iterations)


def active_set(A: np.ndarray, b: np.ndarray, u_min: np.ndarray, u_max: np.ndarray, *,
               u_guess: np.ndarray | None = None, max_iterations: int = WLS_MAX_ITERATIONS,
               A_pinv: np.ndarray | None = None) -> WlsSolution:
    """``wls_alloc``'s iterations on ``min ||A u - b||`` within the bounds; ``A_pinv`` (``A^+``, optional)
    replaces the least-squares solve while every actuator is free."""
    n_u = A.shape[1]
    u = 0.5 * (u_min + u_max) if u_guess is None else np.array(u_guess, dtype=float)
    active = np.zeros(n_u, dtype=np.int8)
    span = float(np.max(u_max - u_min, initial=0.0))
    u_tolerance = 1e-12 * max(span, 1.0)
    multiplier_tolerance = 64.0 * np.finfo(float).eps * float(np.abs(A).max()) * float(np.abs(b).max() + 1.0)
    for iteration in range(1, max_iterations + 1):
        free = active == 0
        d = b - A @ u
        if A_pinv is not None and free.all():
            p = A_pinv @ d
        else:
            p = np.zeros(n_u)
            if free.any():
                p[free] = np.linalg.lstsq(A[:, free], d, rcond=None)[0]
        candidate = u + p
        if np.all(candidate >= u_min - u_tolerance) and np.all(candidate <= u_max + u_tolerance):
            u = np.minimum(np.maximum(candidate, u_min), u_max)
            if not active.any():
                return WlsSolution(u=u, iterations=iteration, converged=True, active=active)
            multipliers = active * (A.T @ (b - A @ u))
            wrong = multipliers < -multiplier_tolerance
            if not wrong.any():
                return WlsSolution(u=u, iterations=iteration, converged=True, active=active)
            active[wrong] = 0
            continue
        moving = free & (np.abs(p) > np.finfo(float).eps * max(span, 1.0))
        distance = np.full(n_u, np.inf)
        towards = np.where(p < 0.0, u_min, u_max)
        distance[moving] = (towards[moving] - u[moving]) / p[moving]
        blocking = int(np.argmin(distance))
        alpha = float(distance[blocking])
        u = u + alpha * p
        u[blocking] = towards[blocking]
        np.minimum(np.maximum(u, u_min, out=u), u_max, out=u)
        active[blocking] = 1 if p[blocking] > 0.0 else -1
    return WlsSolution(u=u, iterations=max_iterations, converged=False, active=active)


@dataclass(frozen=True, kw_only=True, slots=True)
class LmsSettings:
    """INDI's online effectiveness estimate (module docstring).

    Attributes
    ----------
    mu : (3,)                      LMS rates per moment axis, normalised-command units
    estimation_cutoff_hz : float   STABILIZATION_INDI_ESTIMATION_FILT_CUTOFF
    allowed_g_factor : float       INDI_ALLOWED_G_FACTOR: each entry within this factor of its nominal value
    """

    mu: np.ndarray = field(default_factory=paparazzi_lms_rates)
    estimation_cutoff_hz: float = 4.0
    allowed_g_factor: float = 2.0

    def __post_init__(self) -> None:
        mu = np.asarray(self.mu, dtype=float)
        if mu.shape != (3,) or not np.all(np.isfinite(mu) & (mu >= 0.0)):
            raise DesignError(f"lms.mu: expected 3 finite numbers >= 0, found {mu.tolist()}")
        if not (math.isfinite(self.allowed_g_factor) and self.allowed_g_factor >= 1.0):
            raise DesignError(f"lms.allowed_g_factor: expected a finite number >= 1, found {self.allowed_g_factor!r}")


class WlsAllocator:
    """Paparazzi's WLS priority allocation behind the controller's virtual input (module docstring).

    Parameters
    ----------
    inputs : VirtualInputs
        The controller's virtual input (``moment_scale`` D, ``thrust_scale_per_N`` s, ``B``, ``speeds``).
    frame : Frame
        Geometry, inertia, mass, ``max_rotor_speed_rad_s``, motor lag (the LMS's actuator model).
    u_min, u_max : (l,) optional
        Motor limits on ``u`` as ``inputs.speeds`` says; 0..w_max^2 by default.
    lms : LmsSettings, optional
        Estimate the moment rows of ``G`` online (``wls_lms``); fixed nominal ``G`` when None (``wls``).
    dt_s : float
        Control period (the LMS's derivatives); needed with ``lms``.
    """

    desaturates = True

    def __init__(self, inputs: VirtualInputs, frame: Frame, *, u_min: np.ndarray | None = None,
                 u_max: np.ndarray | None = None, lms: LmsSettings | None = None, dt_s: float | None = None) -> None:
        if frame.mass_kg is None:
            raise DesignError(f"frame '{frame.name}': mass_kg is needed for the thrust row of the WLS allocation")
        l = frame.motor_count
        w2 = frame.max_rotor_speed_rad_s**2
        J = np.asarray(frame.inertia_kg_m2, dtype=float)
        self._J = J
        self._J_inv = np.linalg.inv(J)
        self._mass_kg = float(frame.mass_kg)
        self._w2_max = w2
        self._n_v = inputs.axis_count
        self._offset = np.zeros(l) if inputs.speeds is SquaredSpeeds.ABSOLUTE else hover_speed_squared(frame)
        self._c_min = np.zeros(l) if u_min is None else (np.asarray(u_min, dtype=float) + self._offset) / w2
        self._c_max = np.ones(l) if u_max is None else (np.asarray(u_max, dtype=float) + self._offset) / w2
        rows = [self._J_inv @ effectiveness_matrix(frame), thrust_vector(frame) / self._mass_kg]
        self._nominal = w2 * np.vstack(rows)
        self._G = self._nominal.copy()
        self._weights = WLS_GAMMA * np.array(WLS_PRIORITIES)
        self._b = np.zeros(4 + l)  # [gamma W_v v; u_p = 0]
        self._A = wls_matrix(self._G)
        self._A_pinv = np.linalg.pinv(self._A)
        self._moment_scale = np.asarray(inputs.moment_scale, dtype=float)
        self._thrust_scale = float(inputs.thrust_scale_per_N)
        self._B_v = np.asarray(inputs.B, dtype=float)
        self._objective = np.zeros(4)
        self._unallocated = np.zeros(3)
        self._zeros = np.zeros((l, self._n_v))
        self.solution: WlsSolution | None = None
        self.lms = lms
        if lms is not None:
            if dt_s is None or not (math.isfinite(dt_s) and dt_s > 0.0):
                raise DesignError(f"dt_s: the LMS needs the control period > 0, found {dt_s!r}")
            self._dt = float(dt_s)
            self._act = -math.expm1(-self._dt / frame.motor_time_constant_s)
            self._actuator = np.zeros(l)
            self._actuator_filter = Butterworth2LowPass(lms.estimation_cutoff_hz, self._dt, (l,))
            self._rate_filter = Butterworth2LowPass(lms.estimation_cutoff_hz, self._dt, (3,))
            self._actuator_rate = np.zeros(l)
            bound = lms.allowed_g_factor
            low, high = self._nominal[:3] / bound, self._nominal[:3] * bound
            self._g_low, self._g_high = np.minimum(low, high), np.maximum(low, high)
            self._restart = True
            self._actuator_fresh = True  # the actuator model starts at the first command, in steady state

    @property
    def axis_count(self) -> int:
        return self._n_v

    @property
    def motor_count(self) -> int:
        return self._c_min.shape[0]

    @property
    def learning_rate(self) -> float:
        """0: this allocator never runs the update law (10) (the LMS rates are :attr:`LmsSettings.mu`)."""
        return 0.0

    @property
    def theta_hat(self) -> np.ndarray:
        """Zero: there is no correction of ``M_v^+`` here (the LMS estimate is :attr:`effectiveness`)."""
        return self._zeros.copy()

    @property
    def effectiveness(self) -> np.ndarray:
        """The ``G`` in use (4, l): rad/s^2 per unit command (moments), m/s^2 (thrust); a copy."""
        return self._G.copy()

    @property
    def unallocated(self) -> np.ndarray:
        """``tau_d - J G_m c`` in ``v``'s moment units while some actuator is at a bound, else 0."""
        return self._unallocated

    def allocate(self, v_d: np.ndarray, out: np.ndarray) -> np.ndarray:
        """WLS commands for ``v_d`` (n_v,); squared rotor speeds (l,) into ``out``."""
        tau_Nm = v_d[:3] / self._moment_scale
        objective = self._objective
        objective[:3] = self._J_inv @ tau_Nm
        thrust_N = v_d[3] / self._thrust_scale if self._n_v > 3 else self._mass_kg * GRAVITY_M_S2
        objective[3] = thrust_N / self._mass_kg
        np.multiply(self._weights, objective, out=self._b[:4])
        solution = active_set(self._A, self._b, self._c_min, self._c_max, A_pinv=self._A_pinv)
        self.solution = solution
        c = solution.u
        if solution.active.any():
            np.subtract(tau_Nm, self._J @ (self._G[:3] @ c), out=self._unallocated)
            self._unallocated *= self._moment_scale
        else:
            self._unallocated[...] = 0.0
        if self.lms is not None:
            if self._actuator_fresh:
                self._actuator[...] = c
                self._actuator_filter.reset(c)
                self._actuator_fresh = False
            self._actuator += self._act * (c - self._actuator)
            self._actuator_filter.update(self._actuator)
            np.subtract(self._actuator_filter.output, self._actuator_filter.previous, out=self._actuator_rate)
            self._actuator_rate /= self._dt
        np.multiply(c, self._w2_max, out=out)
        out -= self._offset
        return out

    def adapt(self, eps: np.ndarray, v_prev: np.ndarray, normaliser: float | np.ndarray,
              where: np.ndarray | None = None) -> None:
        """The LMS step from ``x(k+1) - x(k) = eps + B_v v(k)`` (module docstring); no-op for ``wls``."""
        lms = self.lms
        if lms is None:
            return
        acceleration = (np.asarray(eps, dtype=float) + self._B_v @ np.asarray(v_prev, dtype=float)[:3]) / self._dt
        if self._restart:
            self._rate_filter.reset(acceleration)
            self._restart = False
            return
        filtered = self._rate_filter.update(acceleration)
        second_derivative = (filtered - self._rate_filter.previous) / self._dt
        dc = self._actuator_rate
        error = self._G[:3] @ dc - second_derivative
        self._G[:3] -= (lms.mu * error)[:, None] * dc[None, :]
        np.clip(self._G[:3], self._g_low, self._g_high, out=self._G[:3])
        self._update_matrix()

    def _update_matrix(self) -> None:
        """``A`` and ``A^+`` for the ``G`` in use (once per LMS step)."""
        self._A = wls_matrix(self._G)
        self._A_pinv = np.linalg.pinv(self._A)

    def interrupt(self, members: np.ndarray | None = None) -> None:
        """A step without :meth:`adapt`: the acceleration filter restarts from the next sample."""
        if self.lms is not None:
            self._restart = True

    def reset(self) -> None:
        """Back to the nominal ``G`` and resting filters."""
        self._G[...] = self._nominal
        self._update_matrix()
        self._unallocated[...] = 0.0
        if self.lms is not None:
            self._actuator[...] = 0.0
            self._actuator_rate[...] = 0.0
            self._actuator_filter.reset(0.0)
            self._rate_filter.reset(0.0)
            self._restart = True
            self._actuator_fresh = True

    def restore(self, theta_hat: np.ndarray) -> None:
        """There is no ``theta_hat`` to continue from; a saved one is ignored."""
