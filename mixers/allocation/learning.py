"""How :class:`~mixers.allocation.adaptive.AdaptiveAllocator` turns each step into an update of theta_hat.

Three rules, one interface (``update(theta, eps, v, normaliser, where)``, ``restart()``), each built
from the functions of :mod:`mixers.allocation.update_law`:

- :class:`OneStep`: the paper's law (10), every adapted step;
- :class:`Windowed`: (10w)/(10l) of :mod:`mixers.allocation.noise_robust`, one update per window
  of N steps from the summed errors and regressors, per-axis gain, leak of the moment columns;
- :class:`Filtered`: (10f) below, the law that does not diverge on gyro noise at any level.

The filtered law (10f)
----------------------
Why (10) and (10w) fail on noise: with measured rates ``x_m = x + n`` (n white, sigma) the prediction
error ``eps(k) = x_m(k+1) - x_m(k) - B tau(k)`` carries ``n(k+1) - n(k)``, and a feedback law's moment
``tau(k)`` carries ``-K n(k)`` (its gain on the measured rates), so ``E[eps v^T]`` has the term
``sigma^2 K^T`` even when ``theta_hat`` is right: the moment columns drift (errors in variables). A
one-step update also feeds the noise straight to the motors. Motor lag makes it worse: the moment of
step k acts over the next ``T_m / dt`` steps, so at 400 Hz with ``T_m = 25 ms`` the one-step model is
wrong by a factor of ten on any change of command.

(10f) learns from the same one-step prediction error, with these changes:

1. *Motor model in the regressor*: the moment that acts over step k is the first-order lag of the
   commands, averaged over the step, ``v_a(k) = v(k) - c (v(k) - v_m(k))`` with ``v_m`` the lagged
   command (``v_m(k+1) = v(k) + (v_m(k) - v(k)) e^{-dt/T_m}``) and ``c = (T_m/dt)(1 - e^{-dt/T_m})``
   (exact for a zero-order-hold command through a first-order lag); the prediction error is re-based to
   it, ``eps_a = eps + B (v(k) - v_a(k))`` (moment rows).
2. *Synchronised low-pass filter*: ``eps_a`` and ``v_a`` go through the same 2nd-order Butterworth at
   ``cutoff_hz`` (F). For a linear plant with ``A = I`` the filter commutes with the plant, so for
   constant theta_hat and Lambda ``F eps_a = B M Lambda theta_tilde F v_a`` exactly: the signal is kept,
   while the errors-in-variables term from the rate measured in both is attenuated to about
   ``w_c^3 / (6 pi)`` of itself for a feedback law proportional to the rate (w_c = 2 pi cutoff / rate:
   4e-5 at 4 Hz and 400 Hz), less for one that differentiates it (INDI).
3. *Preconditioned, normalised (NLMS) step*: with ``y = B^-1 F eps_a`` (moment units), ``phi = F v_a``
   and ``N = diag(n_j)`` the running mean squares of the regressor (or of the instrument, item 5, if
   larger), each at least 1e-6 of the largest::

       theta_hat <- theta_hat - (mu / lambda_max(M M^T)) M^T Gamma y' (N^-1 zeta)^T / (1 + phi^T N^-1 phi)   (10f)

   ``Gamma`` the per-axis gain (ones by default). The normaliser makes the step size independent of the
   command envelope, so no bound (19) has to be recomputed for the envelope flown, and ``N`` gives each
   column its own scale: an integrating feedback law (INDI, a PID) carries a degraded motor's trim in its
   moment command, whose size would otherwise starve the thrust column that should take it over
   (measured: INDI on hex_x held 0.19 N m of trim after 28 s, the thrust column moving 0.1 %; with ``N``
   the trim moves into the allocation within 4 s and ``EFF_1`` reads the true 0.650).
4. *Dead zone from the noise measured online*: ``y'_i = sign(y_i) max(|y_i| - d_i, 0)`` with
   ``d_i = kappa sigma_i g_F / B_ii``, where ``sigma_i`` is estimated from the second differences of
   ``eps`` (white noise gives ``E[(Delta eps)^2] = 6 sigma^2``; smooth motion adds little; their mean over the
   first ``noise_time_s``, an EWMA over ``noise_time_s`` after that), and
   ``g_F = ||Delta f||_2`` is the gain of F on differenced white noise (computed from F's impulse
   response). Noise alone moves theta_hat only on the ``2 Phi(-kappa)`` of steps where it exceeds
   kappa sigma on an axis (0.27 % at kappa = 3), and then by at most its excess.
   The moment columns also leak towards 0 (``(1 - l)`` per step, time constant ``leak_time_s``).
5. *Instrument for the moment columns*: ``zeta = F z_a`` with ``z(k) = [D B^-1 (x_d(k+1) - x_d(k)); s T]``,
   the virtual input the desired response alone asks for (the controller supplies it,
   :class:`~mixers.allocation.base.InstrumentedAllocator`): it contains no measured rate, so it is not
   correlated with the gyro's noise, while it is with the regressor whenever the vehicle manoeuvres. Its
   thrust entry is the regressor's. In hover the moment instrument is 0 and the moment columns only leak:
   learning them from the noise-driven commands diverged (INDI at 1 deg/s: theta_hat 1e6 within 7 s,
   attitude lost).
6. *Settling*: after a (re)start (the first sample, a gap, a saturated step), no update while the filters'
   start transient lasts: three filter delays, and until the noise of the first sample (``sqrt(2) sigma`` in
   ``eps``, which the steady-state start holds and which fades as ``1 - s(k)``, s F's step response) is below
   the filtered noise ``g_F sigma`` (at 4 Hz: 110 steps at 400 Hz, 4.9 delays; 375 at 1 kHz; the three
   delays up to about 110 Hz).

Guarantees (noise-free, constant theta_hat over the filter's memory, ``0 < Lambda <= I``, the
instrument equal to the regressor — always true of the thrust column, true of the moment columns when the
vehicle follows its desired response): with ``a = M Lambda theta_tilde phi``, the parameter part of (15) in
the preconditioned coordinates ``theta N^{1/2}``, ``W = tr(theta_tilde^T Lambda theta_tilde N)`` with the
step's N, ``Gamma <= I``, ``lambda_max(M Lambda M^T) <= lambda_max(M M^T)`` and ``q = phi^T N^-1 phi``:

    W+ - W = -2 m a^T Gamma y' + m^2 q y'^T Gamma M Lambda M^T Gamma y'
           <= -m y'^T Gamma y' (2 - mu q / (1 + q))          (m = mu / (lambda_max (1 + q)))

using ``a^T Gamma y' >= y'^T Gamma y'`` (the dead zone only shrinks |y| towards 0 without changing its
sign). So for ``0 < mu < 2`` W never increases in a step, whatever the regressor's size; with bounded noise
``|n| <= n_bar`` and a dead zone above the noise's contribution to y, W never increases with noise
either. The metric is the step's: N follows the regressor's mean square (over ``noise_time_s``), and the
unweighted ``tr(theta_tilde^T Lambda theta_tilde)`` is no Lyapunov function of (10f) where N weighs the columns
unequally (it grows on most of the steps with roll, pitch and yaw commands of 1, 0.01 and 0.1;
``tests/mixers/allocation/test_learning.py``). The leak bounds the moment columns as in (10l). The assumption
"theta_hat constant over the filter's memory" is why ``mu`` must be small: an update changes the allocation that
the next samples' filtered signals still mix with the old one, a delay of about the filter's group delay. ``mu`` is
therefore set from an adaptation time ``T_a = dt / mu`` well above the filter's delay and the feedback
law's own response (:func:`auto_filtered_learning`: 1 s); measured on the rigid body at 400 Hz with a
4 Hz filter, ``mu = 0.5`` (T_a = 5 ms) oscillates and diverges.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..errors import DesignError
from ..filters import biquad_response, prewarped_butterworth2
from ..linalg import matvec
from . import update_law
from .noise_robust import NoiseRobustness


class LearningRule(Protocol):
    """One way of updating theta_hat (..., l, n_v) in place from a step's signals."""

    def update(self, theta: np.ndarray, eps: np.ndarray, v: np.ndarray, normaliser: float | np.ndarray,
               where: np.ndarray | None) -> None:
        ...

    def restart(self, members: np.ndarray | None = None) -> None:
        """A gap in the steps (saturation, resync, reset, restore): forget what spans it."""
        ...


class OneStep:
    """Law (10): ``theta -= eta0 M^T B^-1 eps v^T / nu`` every adapted step.

    Parameters
    ----------
    gain : (..., l, n)  ``eta0 M^T B^-1`` (:func:`~mixers.allocation.update_law.learning_gain`)
    theta_bound : float or None  projection radius
    """

    def __init__(self, gain: np.ndarray, theta_bound: float | np.ndarray | None, shape: tuple[int, ...], l: int,
                 n_v: int) -> None:
        self._gain = gain
        self._bound = theta_bound
        self._row = np.empty((*shape, l))
        self._rank1 = np.empty((*shape, l, n_v))

    def update(self, theta: np.ndarray, eps: np.ndarray, v: np.ndarray, normaliser: float | np.ndarray,
               where: np.ndarray | None) -> None:
        row = update_law.direction(self._gain, eps, normaliser, self._row)
        update_law.rank_one_step(theta, row, v, self._rank1, where)
        update_law.project(theta, self._bound)

    def restart(self, members: np.ndarray | None = None) -> None:
        """(10) looks at one step at a time: nothing spans a gap."""


class Windowed:
    """(10w)/(10l) of :mod:`mixers.allocation.noise_robust`: sums over N adapted steps, one update per window.

    Parameters
    ----------
    gain : (..., l, n)  ``eta0 M^T Gamma B^-1 / N^2``
    robustness : NoiseRobustness
    n : int  rate axes (the moment columns that leak)
    """

    def __init__(self, gain: np.ndarray, robustness: NoiseRobustness, theta_bound: float | np.ndarray | None,
                 shape: tuple[int, ...], l: int, n: int, n_v: int) -> None:
        self._one_step = OneStep(gain, theta_bound, shape, l, n_v)
        self._steps = robustness.window_steps
        self._keep = 1.0 - robustness.leak_per_update
        self._n = n
        self._sum_error = np.zeros((*shape, n))
        self._sum_v = np.zeros((*shape, n_v))
        self._normaliser: float | np.ndarray = np.ones(shape) if shape else 1.0
        self._count = np.zeros(shape, dtype=np.int64)

    def update(self, theta: np.ndarray, eps: np.ndarray, v: np.ndarray, normaliser: float | np.ndarray,
               where: np.ndarray | None) -> None:
        ends: np.ndarray | None
        if theta.ndim == 2:
            self._sum_error += eps
            self._sum_v += v
            self._normaliser = max(self._normaliser, normaliser)
            self._count += 1
            if self._count < self._steps:
                return
            ends = None
        else:
            mask = np.ones(self._count.shape, dtype=bool) if where is None else where
            self._sum_error += np.where(mask[..., None], eps, 0.0)
            self._sum_v += np.where(mask[..., None], v, 0.0)
            self._normaliser = np.where(mask, np.maximum(self._normaliser, normaliser), self._normaliser)
            self._count += mask
            ends = self._count >= self._steps
            if not np.any(ends):
                return
        self._one_step.update(theta, self._sum_error, self._sum_v, self._normaliser, ends)
        if self._keep != 1.0:
            if ends is None:
                theta[:, : self._n] *= self._keep
            else:
                theta[ends, :, : self._n] *= self._keep
        self._start(ends)

    def restart(self, members: np.ndarray | None = None) -> None:
        """(10w) is exact for any set of steps with theta_hat constant: the window just goes on."""

    def _start(self, members: np.ndarray | None) -> None:
        if members is None:
            self._sum_error[...] = 0.0
            self._sum_v[...] = 0.0
            self._normaliser = np.ones(self._count.shape) if self._count.ndim else 1.0
            self._count[...] = 0
            return
        self._sum_error[members] = 0.0
        self._sum_v[members] = 0.0
        self._normaliser = np.where(members, 1.0, self._normaliser)
        self._count[members] = 0


@dataclass(frozen=True, kw_only=True, slots=True)
class FilteredLearning:
    """Options of (10f) (module docstring).

    Attributes
    ----------
    period_s : float             control period dt (s)
    motor_time_constant_s : float  T_m of the first-order motor model (s; 0: no lag)
    cutoff_hz : float            synchronised Butterworth cutoff (Hz), below the Nyquist rate
    step : float                 mu in (0, 2): the normalised step
    dead_zone_sigmas : float     kappa >= 0 (0: no dead zone)
    noise_time_s : float         time constant of the online noise estimate (s)
    leak_per_step : float        l in [0, 1): moment columns scaled by (1 - l) every step
    axis_gain : (n,)             Gamma's diagonal, each in (0, 1]
    """

    period_s: float
    motor_time_constant_s: float
    cutoff_hz: float
    step: float
    dead_zone_sigmas: float = 3.0
    noise_time_s: float = 1.0
    leak_per_step: float = 0.0
    axis_gain: np.ndarray | None = None

    def __post_init__(self) -> None:
        nyquist = 0.5 / self.period_s if self.period_s > 0 else math.nan
        checks = [
            ("period_s", self.period_s > 0.0),
            ("motor_time_constant_s", self.motor_time_constant_s >= 0.0),
            ("cutoff_hz", 0.0 < self.cutoff_hz < nyquist),
            ("step", 0.0 < self.step < 2.0),
            ("dead_zone_sigmas", self.dead_zone_sigmas >= 0.0),
            ("noise_time_s", self.noise_time_s > 0.0),
            ("leak_per_step", 0.0 <= self.leak_per_step < 1.0),
        ]
        for name, ok in checks:
            value = getattr(self, name)
            if not (math.isfinite(value) and ok):
                raise DesignError(f"filtered learning: {name} = {value!r} is out of range")
        if self.axis_gain is not None:
            gain = np.asarray(self.axis_gain, dtype=float)
            if gain.ndim != 1 or not np.all((gain > 0.0) & (gain <= 1.0)):
                raise DesignError(f"axis_gain: expected numbers in (0, 1], found {gain.tolist()}")

    @property
    def adaptation_time_s(self) -> float:
        """``T_a = dt / mu`` (s)."""
        return self.period_s / self.step


#: Regressor entries are normalised by their running mean square, at least this fraction of the largest.
POWER_FLOOR = 1e-6
#: Synchronised filter cutoff of ``auto`` (Hz): Paparazzi's INDI estimation filter (4 Hz, baselines.md 3.2).
AUTO_CUTOFF_HZ = 4.0
#: ``auto`` adaptation time (s): the slow loop behind the feedback law. A rate controller with integral
#: action (PX4's PID, INDI) removes a degraded motor's trim moment in 0.1-1 s by itself; the allocation
#: refines the effectiveness behind it. Measured on hex_x hover at 400 Hz, motor 1 at 65 %, INDI feedback:
#: at 2 deg/s of gyro noise T_a = 0.11 s (twice the 4 Hz filter's delay) let noise-driven residuals walk the
#: thrust column into yaw saturation (RMS 0.16 rad/s after the fault against INDI's own 0.028); T_a = 1 s
#: gives 0.029 and learns 0.65 for the motor noise-free.
AUTO_ADAPTATION_TIME_S = 1.0


def butterworth_delay_s(cutoff_hz: float) -> float:
    """Low-frequency group delay of a 2nd-order Butterworth, ``sqrt(2) / w_c`` (s)."""
    return math.sqrt(2.0) / (2.0 * math.pi * cutoff_hz)


def auto_filtered_learning(period_s: float, motor_time_constant_s: float, *,
                           axis_gain: np.ndarray | None = None) -> FilteredLearning:
    """``adaptation.law: auto`` for a rigid body: a 4 Hz filter (at most Nyquist/4, rate / 8, for slow loops),
    ``T_a`` = :data:`AUTO_ADAPTATION_TIME_S` (at least 4 x the filter's delay), kappa = 3, noise estimate
    over 1 s, moment-column leak over 2 s, ``axis_gain`` (ones by default; the scenario gives
    :func:`~mixers.allocation.noise_robust.auto_axis_gain`, which slows the weak yaw axis: measured on hex_x at
    1 deg/s, seeds 1-5, it removed the one run whose thrust column walked into yaw saturation, RMS 0.18 -> 0.0145)."""
    cutoff = min(AUTO_CUTOFF_HZ, 0.125 / period_s)
    adaptation_s = max(AUTO_ADAPTATION_TIME_S, 4.0 * butterworth_delay_s(cutoff))
    return FilteredLearning(period_s=period_s, motor_time_constant_s=motor_time_constant_s, cutoff_hz=cutoff,
                            step=min(1.0, period_s / adaptation_s), leak_per_step=min(0.5, period_s / 2.0),
                            axis_gain=axis_gain)


class ButterworthFilter:
    """2nd-order Butterworth low-pass on arrays of any shape (direct form II transposed), started at
    steady state on its first sample (per member); one instance per signal."""

    def __init__(self, cutoff_hz: float, rate_hz: float, shape: tuple[int, ...]) -> None:
        b, a = prewarped_butterworth2(cutoff_hz, rate_hz)
        self._b, self._a = tuple(float(v) for v in b), tuple(float(v) for v in a)
        self._z0 = np.zeros(shape)
        self._z1 = np.zeros(shape)
        self._out = np.zeros(shape)
        self._started = np.zeros(shape[:-1], dtype=bool)

    def restart(self, members: np.ndarray | None = None) -> None:
        """The next sample starts the filter afresh (for ``members`` only, in a batch)."""
        if members is None:
            self._started[...] = False
        else:
            self._started &= ~members

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """y(k) for x(k) (shape as built); a view of the filter's buffer, overwritten by the next call."""
        b0, b1, b2 = self._b
        _, a1, a2 = self._a
        if not np.all(self._started):
            # Steady state at x: y = x needs z0 = (1 - b0) x and z1 = (b2 - a2) x (unit DC gain).
            fresh = ~self._started[..., None]
            np.copyto(self._z0, (1.0 - b0) * x, where=fresh)
            np.copyto(self._z1, (b2 - a2) * x, where=fresh)
            self._started[...] = True
        y = self._out
        np.multiply(x, b0, out=y)
        y += self._z0
        self._z0[...] = b1 * x - a1 * y + self._z1
        self._z1[...] = b2 * x - a2 * y
        return y

    def states(self) -> tuple[np.ndarray, ...]:
        """The filter's state arrays (for a caller that must undo a step for some members)."""
        return self._z0, self._z1, self._started

    def start_transient_steps(self, tolerance: float, steps: int = 1 << 16) -> int:
        """Steps after a start until what the start holds of its first sample stays within ``tolerance`` of it: the
        first k with ``|1 - s(j)| <= tolerance`` for every j >= k, s the step response (the start at steady state on
        x(0) gives ``x(0) + F(x - x(0))``, so an error in x(0) fades as ``1 - s(k)``)."""
        step = biquad_response(self._b, self._a, np.ones(steps))
        outside = np.flatnonzero(np.abs(1.0 - step) > tolerance)
        return 0 if outside.size == 0 else int(outside[-1]) + 1

    def noise_gain_of_differences(self, steps: int = 4096) -> float:
        """``||Delta f||_2``: the RMS output for white unit input differenced once (``n(k+1) - n(k)``)."""
        impulse = biquad_response(self._b, self._a, np.r_[1.0, np.zeros(steps)])
        return float(math.sqrt(np.sum(np.diff(np.r_[0.0, impulse]) ** 2)))


class Filtered:
    """(10f): the module docstring's law.

    Parameters
    ----------
    options : FilteredLearning
    M : (n, l)      moment rows of M_v (scaled coordinates)
    B : (n, n)      plant input matrix in the same coordinates (B_ii > 0)
    theta_bound : float or None  projection radius
    shape : leading member axes
    """

    def __init__(self, options: FilteredLearning, M: np.ndarray, B: np.ndarray, theta_bound: float | np.ndarray | None,
                 shape: tuple[int, ...], n_v: int) -> None:
        n, l = M.shape
        self.options = options
        gain = np.ones(n) if options.axis_gain is None else np.asarray(options.axis_gain, dtype=float)
        if gain.shape != (n,):
            raise DesignError(f"axis_gain: expected {n} numbers, found {gain.tolist()}")
        self._n = n
        # (l, n): (mu / lambda_max(M M^T)) M^T Gamma, applied to the moment-unit error y = B^-1 F eps_a
        self._gain = (options.step / float(np.linalg.eigvalsh(M @ M.T).max())) * M.T * gain[None, :]
        self._B = B
        self._B_inv = np.linalg.inv(B)
        self._bound = theta_bound
        self._keep = 1.0 - options.leak_per_step
        tm = options.motor_time_constant_s
        self._decay = math.exp(-options.period_s / tm) if tm > 0.0 else 0.0
        self._average = tm / options.period_s * (1.0 - self._decay) if tm > 0.0 else 0.0
        rate_hz = 1.0 / options.period_s
        self._eps_filter = ButterworthFilter(options.cutoff_hz, rate_hz, (*shape, n))
        self._v_filter = ButterworthFilter(options.cutoff_hz, rate_hz, (*shape, n_v))
        # Dead zone per axis in moment units, per unit of noise sigma (rad/s): kappa g_F / B_ii.
        noise_gain = self._eps_filter.noise_gain_of_differences()
        self._dead_per_sigma = options.dead_zone_sigmas * noise_gain / np.abs(np.diag(B))
        self._noise_alpha = 1.0 - math.exp(-options.period_s / options.noise_time_s)
        self._v_lagged = np.zeros((*shape, n_v))
        self._v_average = np.zeros((*shape, n_v))
        self._z_lagged = np.zeros((*shape, n_v))
        self._z_average = np.zeros((*shape, n_v))
        self._z_filter = ButterworthFilter(options.cutoff_hz, rate_hz, (*shape, n_v))
        self._eps_lagged = np.zeros((*shape, n))
        self._eps_last = np.zeros((*shape, n))
        self._noise_var = np.zeros((*shape, n))
        self._noise_samples = np.zeros(shape, dtype=np.int64)
        self._have_last = np.zeros(shape, dtype=bool)
        self._lag_started = np.zeros(shape, dtype=bool)
        self._y = np.zeros((*shape, n))
        self._power = np.zeros((*shape, n_v))
        self._scale = np.zeros((*shape, n_v))
        self._power_started = np.zeros(shape, dtype=bool)
        # Steps after a (re)start without an update: the filters' start transient, 3 group delays, and until the
        # noise of the first sample (sqrt(2) sigma in eps, held by the steady-state start) has faded below the
        # filtered noise g_F sigma that the dead zone is set against (item 6).
        self._settle_steps = max(1, round(3.0 * butterworth_delay_s(options.cutoff_hz) / options.period_s),
                                 self._eps_filter.start_transient_steps(noise_gain / math.sqrt(2.0)))
        self._settling = np.full(shape, self._settle_steps, dtype=np.int64)
        self._row = np.empty((*shape, l))
        self._rank1 = np.empty((*shape, l, n_v))
        self.dead_zone_steps = 0  # steps where every axis was inside the dead zone
        self.updates = 0

    @property
    def noise_rad_s(self) -> np.ndarray:
        """The online estimate of the gyro noise sigma per axis (rad/s), (..., n)."""
        return np.sqrt(self._noise_var)

    def update(self, theta: np.ndarray, eps: np.ndarray, v: np.ndarray, normaliser: float | np.ndarray,
               where: np.ndarray | None, instrument: np.ndarray | None = None) -> None:
        """(10f) from ``eps(k)``, ``v(k)`` and the instrument ``z(k)`` (item 5 of the module docstring;
        without one, the regressor itself). A batch member outside ``where`` is left as if the step had not
        been given to it (its filters, motor model and estimates keep their state), as one vehicle's law is
        not called at a step the controller skips."""
        if where is None or np.all(where):
            self._update(theta, eps, v, where, instrument)
            return
        kept = [state.copy() for state in self._states()]
        self._update(theta, eps, v, where, instrument)
        for state, saved in zip(self._states(), kept, strict=True):
            np.copyto(state, saved, where=np.reshape(~where, where.shape + (1,) * (state.ndim - where.ndim)))

    def _states(self) -> list[np.ndarray]:
        """Every per-member state of the law (not theta_hat)."""
        filters = (self._eps_filter, self._v_filter, self._z_filter)
        return [*(array for f in filters for array in f.states()), self._v_lagged, self._z_lagged, self._eps_last,
                self._noise_var, self._noise_samples, self._have_last, self._lag_started, self._power,
                self._power_started, self._settling]

    def _update(self, theta: np.ndarray, eps: np.ndarray, v: np.ndarray, where: np.ndarray | None,
                instrument: np.ndarray | None) -> None:
        n = self._n
        self._estimate_noise(eps, where)
        started = bool(np.all(self._lag_started))
        # 1. motor model: the command averaged over the step, and the lag's state for the next one
        average = self._motor_model(v, self._v_lagged, self._v_average, started)
        z = average if instrument is None else self._motor_model(instrument, self._z_lagged, self._z_average, started)
        self._lag_started[...] = True
        # eps re-based to the averaged command: eps + B (v - v_a) over the moment rows
        matvec(self._B, v[..., :n] - average[..., :n], self._eps_lagged)
        self._eps_lagged += eps
        # 2. synchronised filter
        eps_f = self._eps_filter(self._eps_lagged)
        phi = self._v_filter(average)
        zeta = phi if instrument is None else self._z_filter(z)
        # Preconditioned step: each regressor entry scaled by its own running mean square, so that a large
        # moment regressor (an integrating feedback law's trim) does not starve the thrust column.
        # The mean square of the larger of regressor and instrument: the step stays bounded by both.
        square = np.maximum(phi * phi, zeta * zeta)
        if not np.all(self._power_started):  # a (re)start: the first sample is its own mean square
            np.copyto(self._power, square, where=~self._power_started[..., None])
            self._power_started[...] = True
        self._power += self._noise_alpha * (square - self._power)
        settling = self._settling > 0
        self._settling -= settling
        if theta.ndim == 2 and settling:
            return
        if theta.ndim > 2:
            where = ~settling if where is None else where & ~settling
        # 3.-4. moment units, dead zone, normalised step
        y = matvec(self._B_inv, eps_f, self._y)
        dead = self._dead_per_sigma * np.sqrt(self._noise_var)
        magnitude = np.abs(y) - dead
        np.maximum(magnitude, 0.0, out=magnitude)
        np.copysign(magnitude, y, out=y)
        if not np.any(y):
            self.dead_zone_steps += 1
        scale = self._scale
        # Each entry at least 1e-6 of the largest, so that an entry that is ~0 (an instrument in hover)
        # is not divided by ~0.
        np.maximum(self._power, POWER_FLOOR * np.max(self._power, axis=-1, keepdims=True), out=scale)
        np.divide(1.0, scale, out=scale, where=scale > 0.0)
        scale[~(scale > 0.0)] = 0.0
        row = matvec(self._gain, y, self._row)
        row /= (1.0 + np.einsum("...i,...i,...i->...", phi, scale, phi))[..., None]
        update_law.rank_one_step(theta, row, zeta * scale, self._rank1, where)
        if self._keep != 1.0:
            if where is None:
                theta[..., :, :n] *= self._keep
            else:
                theta[where, :, :n] *= self._keep
        update_law.project(theta, self._bound)
        self.updates += 1

    def _motor_model(self, v: np.ndarray, lagged: np.ndarray, average: np.ndarray, started: bool) -> np.ndarray:
        """``v_a = v - c (v - v_m)`` into ``average``, and ``v_m <- v + (v_m - v) e^{-dt/T_m}`` in ``lagged``;
        at a (re)start the motors are taken as settled on the command."""
        if not started:
            np.copyto(lagged, v, where=~self._lag_started[..., None])
        np.subtract(v, lagged, out=average)
        average *= -self._average
        average += v
        lagged -= v
        lagged *= self._decay
        lagged += v
        return average

    def _estimate_noise(self, eps: np.ndarray, where: np.ndarray | None) -> None:
        """EWMA of ``(Delta eps)^2 / 6``: the white-noise variance per axis (module docstring, item 4), the plain
        mean of the samples until there are ``1 / alpha`` of them (an EWMA from 0 would leave the dead zone too
        narrow for the first ``noise_time_s``)."""
        difference = eps - self._eps_last
        valid = self._have_last if where is None else self._have_last & where
        self._noise_samples += valid
        weight = np.maximum(self._noise_alpha, 1.0 / np.maximum(self._noise_samples, 1))
        step = weight[..., None] * (difference * difference / 6.0 - self._noise_var)
        self._noise_var += np.where(valid[..., None], step, 0.0)
        self._have_last[...] = True
        self._eps_last[...] = eps

    def restart(self, members: np.ndarray | None = None) -> None:
        """A gap: the filters and the motor model start afresh at the next step; the noise estimate is kept."""
        self._eps_filter.restart(members)
        self._v_filter.restart(members)
        self._z_filter.restart(members)
        if members is None:
            self._have_last[...] = False
            self._lag_started[...] = False
            self._power_started[...] = False
            self._settling[...] = self._settle_steps
        else:
            self._have_last &= ~members
            self._lag_started &= ~members
            self._power_started &= ~members
            self._settling[members] = self._settle_steps
