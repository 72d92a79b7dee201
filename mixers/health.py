"""Per-motor effectiveness for health (``EFF_i``), from what the vehicle did, beside the control law.

Why not the control law's ``theta_hat``: in ``moments_and_thrust`` it is learnt to fly safely through
noise (the filtered (10f): 1 s adaptation time, a dead zone of three noise sigmas), and its weakly excited
thrust column stays short of the truth; read through :func:`mixers.estimation.effectiveness_from_thrust`
it was 0.02-0.15 off a 0.65 motor in the ``outdoor_hover`` profile (docs/noise.md).

With the thrust measured (the accelerometer's body-z specific force ``f_z``, HIGHRES_IMU ``zacc``)
--------------------------------------------------------------------------------------------------
Each sample is one equation linear in ``lambda``, the thrust balance::

    T(k) = -m f_z(k) = sum_i lambda_i k_i w_i^2(k) = phi(k) . lambda,     phi_i(k) = k_i w_i^2(k)

with ``w^2(k)`` the mean squared speed over the step through the motor lag (:class:`MotorLag`); and the
window as a whole gives the moment balance, the rate plant summed over its samples::

    sum_k M diag(w^2(k)) lambda + C sum_k T(k) c = J sum_k (x(k+1) - x(k)) / dt    (3 equations, N through the arm)

with ``c`` the centre of gravity's offset from the rotors' centre along body x and y as fractions of the arm
and ``C`` (3 x 2) putting the thrust's moment about it on roll and pitch (``M`` takes the arms about the
rotors' centre; the sign of ``c`` is whatever fits). A CG offset needs a trim moment from unequal thrusts
in hover, which without ``c`` read as weak and strong motors (hex X, healthy, CG 5 mm forward: 0.927 and
1.071; 2 cm: 0.864 and 1.197); it makes no yaw, whereas a weak motor takes its rotor's yaw reaction with
it, so the yaw row and the thrust rows still name the motor.

The thrust rows' normal equations ``R = sum phi phi^T``, ``r = sum phi T`` and the balance's sums are kept
over the last :data:`THRUST_FIT_WINDOW_S` (in blocks of :data:`THRUST_FIT_BLOCK_S`, so that the flight before
a fault is forgotten exactly, not exponentially: with 5 s exponential means the quadrotor still read 0.12 off
20 s after its fault, with the window 0.001 from 10 s on); the balance counts as much as all the thrust
rows together (:data:`MOMENT_BALANCE_WEIGHT`). :func:`effectiveness_from_thrust_fit` solves them for
``lambda`` and ``c``: least squares along the directions the flight determines (eigenvalue at least
:data:`DETERMINED_FRACTION` of the largest), along the rest the sparsest departure from nominal
(``lambda = 1``, ``c = 0``), ``c`` weighted by :data:`CG_OFFSET_WEIGHT`.

Why both. The controller never uses ``f_z``, so the thrust rows are unbiased where a per-sample regression
of the rates is not (the gyro low-pass and the loop's reaction to gyro noise scaled every motor by 0.8
outdoors, 1.9 with 1 deg/s of white noise, in a trial); summed over the window, the rates' noise cancels
and the moment balance is unbiased too, but a mean disturbance torque over the window reads as the motors'.
The thrust rows alone need the absolute thrust model to be right: on CrazyPAD's real flights the frame's
model reads the Crazyflie's thrust 1.47 times too high, and the sparse prior put the whole shortfall on one
motor (healthy flight: motor 3 at 0, motor 1 at 0.82); with the balance the shortfall stays spread (0.62,
0.77, 0.62, 0.75) and every cut flight names motor 3, as ``companion identify`` reads it
(``tests/companion/test_health_real_flights.py``). Outdoors in the simulator, whose thrust model is
exact, all 160 cases are within 0.020, the thrust rows alone within 0.018. Before ``c`` joined the fit, the
balance read one case 0.058 off, a mean roll moment over the window taken for the motors
(``benchmarks/health_grid.py``, docs/noise.md).

Without it (ATTITUDE telemetry, px4-dds): the rates
----------------------------------------------------
The prediction-error form of (10) that ``companion identify`` replays a log with (docs/identify.md)::

    v(k)       = G(k)^+ w^2(k),   G(k) = M_T^+ + theta_hat(k)          (the input that sent w^2)
    eps(k)     = x(k+1) - x(k) - B_v v(k)[:3]                          (B_v = B D^-1, the rate plant (7))
    theta_hat  <- theta_hat - eta0 M^T B_v^-1 eps(k) v(k)^T            ((10w) with the moment columns held)

``eta0 = eta0_auto dt / T`` with ``T`` = :data:`AVERAGING_TIME_S`, inside (19') by the margin of
``eta0: auto``; at hover thrust ``T_h`` the thrust column's time constant is longer than ``T``, about
``T (T* / T_h)^2`` times the window's steps. The moment columns are held at nominal (a leak of 1 per
update, :data:`MOMENT_COLUMN_LEAK`). ``theta_hat`` is averaged over :data:`WINDOW_TIME_S`, kept at
:data:`EVALUATION_HZ`, and ``EFF_i`` is the mean over the last :data:`MEAN_S` of the moment equations of
:func:`~mixers.estimation.estimate_effectiveness` (the learnt thrust column makes no moment) on each:
the sparsest ``lambda`` they allow names the motor but not its level to better than a few hundredths.
``v = G^+ w^2`` drops the part of ``w^2`` outside the range of the learner's own ``G``, and the control
law's allocator does not command from that range: on a noise-free one-step plant flown by the nominal
``M_T^+`` with a 0.7 motor, 0.028 high on it and 0.035 low on its neighbours (``tests/mixers/test_health.py``).
These equations take no centre-of-gravity offset: without the thrust rows, ``c`` would leave the level to
the yaw row alone. Tried, ``c`` made a healthy hex X with its CG 1 cm off read healthy (without it: 0.85 and
0.86 on motors 1 and 6), but faults read 0.050-0.090 off instead of 0.027-0.037; the window's moment balance
alone with ``c`` read the paper's hexacopter 0.14 off. So without an accelerometer a CG offset still reads
as motors.
Once a thrust was measured the learner is no longer stepped (it was most of the step's cost).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

import numpy as np

from .allocation.adaptive import AdaptiveAllocator
from .allocation.noise_robust import NoiseRobustness, auto_noise_robustness
from .estimation import ESTIMATE_WINDOW_S, estimate_effectiveness, sparsest_departure
from .geometry import GRAVITY_M_S2, Frame
from .linalg import matvec
from .virtual_inputs import VirtualInputs, auto_learning_rate

#: The rates' learner's rate scale (s): eta0 = eta0_auto dt / T (module docstring).
AVERAGING_TIME_S = 1.0
#: Time constant of the exponential mean of the learner's theta_hat that one evaluation takes (s).
WINDOW_TIME_S = ESTIMATE_WINDOW_S
#: Evaluations per second of flight (10 per second moved no estimate by more than 0.001).
EVALUATION_HZ = 2.0
#: EFF_i is the mean of the evaluations over this last stretch of flight (s).
MEAN_S = 10.0
#: The thrust balance is fitted over this last stretch of flight (s), summed in blocks of THRUST_FIT_BLOCK_S.
THRUST_FIT_WINDOW_S = 10.0
#: ... blocks of this long (s): the window holds between THRUST_FIT_WINDOW_S and one block more.
THRUST_FIT_BLOCK_S = 1.0
#: Directions of the thrust balance fitted by least squares: eigenvalue at least this fraction of the largest.
DETERMINED_FRACTION = 1e-3
#: Weight of the window's moment balance against its thrust rows (1: as much as all of them together).
MOMENT_BALANCE_WEIGHT = 1.0
#: Cost in the sparse prior of the centre of gravity's offset, per unit of arm, against a motor's departure
#: from nominal per unit of lambda (module docstring). Chosen on 48 outdoor cases with the CG 1 cm off and a
#: fault (42 within 0.05 at 1, 46 at 0.25; at 4 the quadrotor's offset read as its motors again) and checked
#: on the sets it was not chosen on: no case got worse (docs/thrust_allocation.md).
CG_OFFSET_WEIGHT = 0.25
#: Unknowns after the l lambdas: the centre of gravity's offset along body x and y, as fractions of the arm.
CG_UNKNOWNS = 2
#: A sample joins the thrust fit only while the commanded thrust is at least this fraction of the weight:
#: on the ground the accelerometer reads -g with the motors idle, a balance no lambda explains
#: (companion identify's AIRBORNE_FRACTION).
AIRBORNE_WEIGHT_FRACTION = 0.5
#: Leak (10l) of the moment columns per update: at its limit, the moment columns held at nominal.
MOMENT_COLUMN_LEAK = 1.0 - 1e-12


class MotorLag:
    """Mean squared rotor speed over a step, through a first-order motor lag.

    The speed follows ``w_cmd = sqrt(w^2 commanded)`` at first order with time constant ``T_m``,
    ``w(t) = c + (w_k - c) e^(-t / T_m)``, so over a step of ``dt`` the mean of ``w^2`` is
    ``c^2 + 2 c d a_1 + d^2 a_2``, ``d = w_k - c``, ``a_n = T_m (1 - e^(-n dt / T_m)) / (n dt)``.

    Thrust goes with the square of a speed that lags the command: where the commands swing
    (turbulence) the mean thrust falls short of the commands' mean; read from the commands alone,
    that shortfall looks like a loss of effectiveness (0.07-0.12 on every motor of
    ``paper_hexacopter`` outdoors, docs/identify.md). The speed starts at the first command's.

    Parameters
    ----------
    time_constant_s : float
        ``T_m`` (s), > 0.
    """

    def __init__(self, time_constant_s: float) -> None:
        self.time_constant_s = float(time_constant_s)
        self._speed: np.ndarray | None = None
        self._target: np.ndarray | None = None

    def step(self, commanded_speed_squared: np.ndarray, dt_s: float) -> np.ndarray:
        """Mean ``w^2`` ((rad/s)^2, shape of the command) over the next ``dt_s`` under this command."""
        self._target = np.sqrt(np.fmax(commanded_speed_squared, 0.0))
        if self._speed is None:
            self._speed = self._target
        dt = max(float(dt_s), 1e-9)
        tm = self.time_constant_s
        decay = math.exp(-dt / tm)
        a1 = tm * (1.0 - decay) / dt
        a2 = tm * (1.0 - decay * decay) / (2.0 * dt)
        target = self._target
        d = self._speed - target
        self._speed = target + d * decay
        return target * target + 2.0 * a1 * target * d + a2 * d * d

    def hold(self, dt_s: float) -> None:
        """A step without a known command: the speed keeps settling towards the last one (zero-order hold)."""
        if self._speed is not None and self._target is not None:
            decay = math.exp(-max(float(dt_s), 1e-9) / self.time_constant_s)
            self._speed = self._target + (self._speed - self._target) * decay


def make_learner(inputs: VirtualInputs | Sequence[VirtualInputs], frame: Frame, rate_hz: float,
                 averaging_time_s: float) -> AdaptiveAllocator:
    """The rates' learner: the ``moments_and_thrust`` allocator with its noise-robust window and axis gains
    (:func:`mixers.allocation.noise_robust.auto_noise_robustness`), the moment columns held, at
    ``eta0_auto dt / averaging_time_s``; a sequence of inputs gives a batch, one member each."""
    members = [inputs] if isinstance(inputs, VirtualInputs) else list(inputs)
    scale = min(1.0, 1.0 / (rate_hz * averaging_time_s))
    eta0 = np.array([auto_learning_rate(member) * scale for member in members])
    live = auto_noise_robustness(frame, rate_hz)
    robustness = NoiseRobustness(window_steps=live.window_steps, axis_gain=live.axis_gain,
                                 leak_per_update=MOMENT_COLUMN_LEAK)
    if isinstance(inputs, VirtualInputs):
        return AdaptiveAllocator(inputs.M_v, M=inputs.M, B=inputs.B, eta0=float(eta0[0]), learning=robustness)
    return AdaptiveAllocator(np.array([m.M_v for m in members]), M=members[0].M,
                             B=np.array([m.B for m in members]), eta0=eta0, learning=robustness)


def learner_step(learner: AdaptiveAllocator, pinv_M_v: np.ndarray, B_v: np.ndarray, x_prev: np.ndarray,
                 x_now: np.ndarray, speed_squared: np.ndarray, eps: np.ndarray) -> None:
    """One step of the learner (module docstring): ``v = G^+ w^2``, ``eps`` of the rate plant, (10w).

    Parameters
    ----------
    pinv_M_v : (..., l, n_v)   ``M_T^+``
    B_v : (..., 3, 3)          ``B D^-1``, the plant's input matrix for the scaled moments ``v[:3]``
    x_prev, x_now : (..., 3)   rates at k and k+1 (rad/s)
    speed_squared : (..., l)   squared speeds in force from k to k+1 ((rad/s)^2)
    eps : (..., 3)             buffer for the prediction error
    """
    G = pinv_M_v + learner.theta_hat
    G_T = np.swapaxes(G, -1, -2)
    # G^+ w^2 by the normal equations (G has full column rank): a 4 x 4 solve, a quarter of an SVD's time.
    v = np.linalg.solve(G_T @ G, G_T @ speed_squared[..., None])[..., 0]
    np.subtract(x_now, x_prev, out=eps)
    eps -= matvec(B_v, v[..., : eps.shape[-1]], np.empty_like(eps))
    learner.adapt(eps, v, 1.0)


def effectiveness_from_thrust_fit(R: np.ndarray, r: np.ndarray) -> np.ndarray:
    """``lambda`` from the normal equations of the thrust and moment balances in ``(lambda, c)`` (module docstring).

    The eigen-directions of ``R`` with an eigenvalue of at least :data:`DETERMINED_FRACTION` of the largest are
    fitted by least squares; along the others the estimate is the sparsest departure from nominal,
    ``min sum |lambda_i - 1| + w sum |c_j|`` (``w`` = :data:`CG_OFFSET_WEIGHT`) subject to the fitted directions
    and ``0 <= lambda_i <= 1.5`` (:func:`~mixers.estimation.sparsest_departure`), the least-squares
    departure if that is infeasible.

    Parameters
    ----------
    R : (l + 2, l + 2)   sum of ``phi phi^T`` (``phi_i = k_i w_i^2``, N per unit of lambda; 0 for ``c``) and the
                         balance's ``A^T A``
    r : (l + 2,)         sum of ``phi T``, ``T = -m f_z`` (N), and the balance's ``A^T b``

    Returns
    -------
    ndarray, shape (l,)
    """
    l = r.shape[0] - CG_UNKNOWNS
    nominal = np.concatenate([np.ones(l), np.zeros(CG_UNKNOWNS)])
    eigenvalues, vectors = np.linalg.eigh(R)
    if not np.isfinite(eigenvalues[-1]) or eigenvalues[-1] <= 0.0:
        return np.ones(l) if np.all(np.isfinite(R)) else np.full(l, np.nan)
    fitted = eigenvalues >= DETERMINED_FRACTION * eigenvalues[-1]
    basis = vectors[:, fitted]
    departure = basis @ ((basis.T @ (r - R @ nominal)) / eigenvalues[fitted])
    sparse = sparsest_departure(basis.T, basis.T @ departure, unbounded=CG_UNKNOWNS, unbounded_cost=CG_OFFSET_WEIGHT)
    return 1.0 + (departure if sparse is None else sparse)[:l]


def health_effectiveness(inputs: VirtualInputs, theta_hat: np.ndarray, R: np.ndarray | None = None,
                         r: np.ndarray | None = None) -> np.ndarray:
    """``EFF_i`` (l,) of one vehicle: :func:`effectiveness_from_thrust_fit` of ``R``, ``r`` where the thrust was
    measured; otherwise the mean over E evaluations of ``theta_hat`` (E, l, n_v) of the moment equations of
    :func:`~mixers.estimation.estimate_effectiveness`."""
    if R is not None and r is not None:
        return effectiveness_from_thrust_fit(R, r)
    return np.mean([estimate_effectiveness(inputs, theta) for theta in theta_hat], axis=0)


class HealthEstimator:
    """``EFF_i`` from the rates, the squared speeds the motors got and, if measured, the thrust (module docstring).

    Parameters
    ----------
    inputs : VirtualInputs, or a sequence of C for a batch
        The control law's ``moments_and_thrust`` inputs (``M_T``, scales, ``B``).
    frame : Frame
        Motor lag ``motor_time_constant_s``, the noise-robust defaults, ``mass_kg`` for the thrust.
    rate_hz : float
        Sample rate (Hz).
    averaging_time_s : float
        The learner's time constant (:data:`AVERAGING_TIME_S`; ``companion identify`` replays with 0.5 s).
    """

    def __init__(self, inputs: VirtualInputs | Sequence[VirtualInputs], frame: Frame, rate_hz: float, *,
                 averaging_time_s: float = AVERAGING_TIME_S) -> None:
        self._batch = not isinstance(inputs, VirtualInputs)
        self._members = [inputs] if isinstance(inputs, VirtualInputs) else list(inputs)
        self._mass_kg = frame.mass_kg
        self.period_s = 1.0 / rate_hz
        self.learner = make_learner(inputs, frame, rate_hz, averaging_time_s)
        self._lag = MotorLag(frame.motor_time_constant_s)
        stack = (lambda name: np.array([getattr(m, name) for m in self._members])) if self._batch else (
            lambda name: getattr(self._members[0], name))
        M_v = stack("M_v")
        self._pinv = np.linalg.pinv(M_v)
        self._B = stack("B")
        # k_i (N per (rad/s)^2): the thrust row of M_T without its scale s; the moments per (rad/s)^2 (N m)
        # without D, in N through the arm (the largest roll or pitch moment over the largest thrust).
        self._k = M_v[..., 3, :] / np.asarray(stack("thrust_scale_per_N"))[..., None]
        moments = M_v[..., :3, :] / np.asarray(stack("moment_scale"))[..., :, None]
        arm_m = np.max(np.abs(moments[..., :2, :]), axis=(-2, -1)) / np.max(self._k, axis=-1)
        self._moments_N = moments / np.asarray(arm_m)[..., None, None]
        # J / (dt arm): a rate change over one step as the moment that made it, in N.
        self._rate_to_N = frame.inertia_kg_m2 / self.period_s / np.asarray(arm_m)[..., None, None]
        shape = (len(self._members),) if self._batch else ()
        l = self._k.shape[-1]
        self._eps = np.empty((*shape, self._B.shape[-1]))
        self._weight = 1.0 - math.exp(-self.period_s / WINDOW_TIME_S)
        self._theta = np.zeros((*shape, *self._pinv.shape[-2:]))
        # The window's sums, each (..., shape): the thrust rows' phi phi^T and phi T, then the moment balance's
        # w^2, dx and T, and the samples; the block being summed and the last complete blocks.
        self._sums = [np.zeros((*shape, *tail)) for tail in ((l, l), (l,), (l,), (3,), (), ())]
        self._blocks: deque[list[np.ndarray]] = deque(maxlen=max(1, round(THRUST_FIT_WINDOW_S / THRUST_FIT_BLOCK_S)))
        self._block_steps = max(1, round(THRUST_FIT_BLOCK_S * rate_hz))
        self._fit_steps = 0
        self._fitted = np.zeros(shape, dtype=bool)
        self._every = max(1, round(rate_hz / EVALUATION_HZ))
        self._steps = 0
        self._evaluations: deque[np.ndarray] = deque(maxlen=max(1, round(MEAN_S * EVALUATION_HZ)))

    def step(self, x_prev: np.ndarray, x_now: np.ndarray, speed_squared: np.ndarray,
             specific_force_z_m_s2: float | np.ndarray | None = None, *, learn: bool = True) -> None:
        """One sample interval k -> k+1.

        Parameters
        ----------
        x_prev, x_now : (..., 3)     measured rates at k and k+1 (rad/s)
        speed_squared : (..., l)     absolute squared speeds commanded at k, as sent ((rad/s)^2)
        specific_force_z_m_s2 : (...), optional   accelerometer body-z at k (m/s^2); None or NaN: not measured
        learn : bool
            False for an interval the one-step model does not hold over (a dropped sample): the lag and
            the means advance, the learner forgets its window.
        """
        w2 = self._lag.step(np.asarray(speed_squared, dtype=float), self.period_s)
        if specific_force_z_m_s2 is not None and self._mass_kg is not None:
            self._fit_thrust(w2, -self._mass_kg * np.asarray(specific_force_z_m_s2, dtype=float),
                             np.asarray(x_now, dtype=float) - x_prev)
        if np.all(self._fitted):  # the thrust fit is the estimate: the learner is not needed
            return
        if learn and np.all(np.isfinite(x_prev)) and np.all(np.isfinite(x_now)) and np.all(np.isfinite(w2)):
            learner_step(self.learner, self._pinv, self._B, x_prev, x_now, w2, self._eps)
        else:
            self.learner.interrupt()
        self._theta += self._weight * (self.learner.theta_hat - self._theta)
        self._steps += 1
        if self._steps % self._every == 0:
            self._evaluations.append(self._theta.copy())

    def _fit_thrust(self, w2: np.ndarray, thrust_N: np.ndarray, rate_change: np.ndarray) -> None:
        """One row ``T = phi . lambda``, ``phi = k w^2``, into the block's sums of ``phi phi^T`` and ``phi T``
        (a member without a finite reading or squared speeds, or commanding less than
        :data:`AIRBORNE_WEIGHT_FRACTION` of its weight, adds nothing); every block's worth of steps the block
        joins the window."""
        phi = self._k * w2
        assert self._mass_kg is not None  # the caller fits only with a mass
        airborne = phi.sum(axis=-1) >= AIRBORNE_WEIGHT_FRACTION * self._mass_kg * GRAVITY_M_S2
        measured = (np.isfinite(thrust_N) & np.all(np.isfinite(phi), axis=-1) & airborne
                    & np.all(np.isfinite(rate_change), axis=-1))
        phi = np.where(measured[..., None], phi, 0.0)
        thrust = np.where(measured, thrust_N, 0.0)
        R, r, speed_sum, rate_sum, thrust_sum, count = self._sums
        R += phi[..., :, None] * phi[..., None, :]
        r += phi * thrust[..., None]
        speed_sum += np.where(measured[..., None], w2, 0.0)
        rate_sum += np.where(measured[..., None], rate_change, 0.0)
        thrust_sum += thrust
        count += measured
        self._fitted |= measured
        self._fit_steps += 1
        if self._fit_steps % self._block_steps == 0:
            self._blocks.append(self._sums)
            self._sums = [np.zeros_like(total) for total in self._sums]

    def snapshot(self, member: int = 0) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """The arguments after ``inputs`` of :func:`health_effectiveness` for one member: the evaluations of
        ``theta_hat`` (E, l, n_v; before the first, the present mean) and the window's normal equations ``R``,
        ``r`` in ``(lambda, c)`` (None while the window holds no airborne sample with a thrust). Picklable, for a
        worker process."""
        kept = list(self._evaluations) or [self._theta.copy()]
        theta = np.array([e[member] if self._batch else e for e in kept])
        fitted = bool(self._fitted[member] if self._batch else self._fitted)
        if not fitted:
            return theta, None, None
        pick = (lambda a: a[member]) if self._batch else (lambda a: a)
        R, r, speed_sum, rate_change, thrust, total = (pick(now + sum(block[i] for block in self._blocks))
                                                       for i, now in enumerate(self._sums))
        count = float(total)
        if count <= 0.0:  # no airborne sample with a thrust left in the window (landed)
            return theta, None, None
        # The moment balance summed over the window, A (lambda, c) = b with A = [M diag(sum w^2), C sum T] / arm
        # and b = J sum(dx) / (dt arm), weighted as the n rows of the mean balance: + (A^T A, A^T b) / n; the
        # thrust rows have no c.
        A = np.hstack([pick(self._moments_N) * speed_sum, float(thrust) * np.eye(3, CG_UNKNOWNS)])
        b = pick(self._rate_to_N) @ rate_change
        weight = MOMENT_BALANCE_WEIGHT / count
        R_thrust = np.zeros((A.shape[1], A.shape[1]))
        R_thrust[: R.shape[0], : R.shape[0]] = R
        r_thrust = np.concatenate([r, np.zeros(CG_UNKNOWNS)])
        return theta, R_thrust + weight * A.T @ A, r_thrust + weight * A.T @ b

    def estimate(self) -> np.ndarray:
        """``EFF_i`` (l,), or (C, l) for a batch: 1 everywhere before the first step."""
        results = [health_effectiveness(member, *self.snapshot(c)) for c, member in enumerate(self._members)]
        return np.array(results) if self._batch else results[0]
