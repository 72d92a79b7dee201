"""Per-motor effectiveness for health (``EFF_i``): a learner of its own beside the control law's.

Why not the control law's ``theta_hat``: in ``moments_and_thrust`` it is learnt to fly safely through
noise (the filtered (10f): 1 s adaptation time, a dead zone of three noise sigmas), and its weakly excited
thrust column stays short of the truth; read through :func:`mixers.estimation.effectiveness_from_thrust`
it was 0.02-0.15 off a 0.65 motor in the ``outdoor_hover`` profile (docs/noise.md). What the vehicle
did tells more: the rates ``x(k)``, ``x(k+1)`` and the squared speeds ``w^2(k)`` the motors got. This
module is the replay of ``companion identify`` (docs/identify.md) run as the samples come, the same
arithmetic live, offline and in a batch.

Learner (the prediction-error form of (10), as :mod:`companion.identify` replays a log)::

    w^2(k)     mean squared speed over k -> k+1 through the motor lag (MotorLag)
    v(k)       = G(k)^+ w^2(k),   G(k) = M_T^+ + theta_hat(k)          (the input that sent w^2)
    eps(k)     = x(k+1) - x(k) - B_v v(k)[:3]                          (B_v = B D^-1, the rate plant (7))
    theta_hat  <- theta_hat - eta0 M^T B_v^-1 eps(k) v(k)^T            ((10w) with the moment columns held)

``eta0 = eta0_auto dt / T`` with ``T`` = :data:`AVERAGING_TIME_S`, inside (19') by the margin of
``eta0: auto``. ``T`` is the time constant at the envelope's thrust ``T*`` with a one-step window; at
hover thrust ``T_h`` the thrust column's is longer, about ``T (T* / T_h)^2`` times the window's steps
(two at 400 Hz): measured, ``T`` = 1 s reads the outdoor cases best (``paper_hexacopter`` at 100 Hz
within 0.039, ``hex_x`` at 400 Hz within 0.024; 2 s: 0.038 and 0.055; 0.5 s: 0.045, and on ``hex_x``
motors 2, 4, 6 0.016). The moment columns are held at nominal (a leak of 1 per update,
:data:`MOMENT_COLUMN_LEAK`): only the thrust column is learnt, the one
:func:`~mixers.estimation.effectiveness_from_thrust` reads.

What it cannot do: ``v = G^+ w^2`` drops the part of ``w^2`` outside the range of the learner's own
``G``, and the control law's allocator (another ``theta_hat``) does not send its commands from that
range. On a noise-free one-step plant flown by the nominal ``M_T^+`` with a 0.7 motor the estimate is
0.028 high on it and 0.035 low on a neighbour (``tests/mixers/test_health.py``); a direct least-squares
fit of ``Lambda`` to the rates and the thrust read the outdoor cases within 0.02 in a trial but failed
without turbulence to excite it (docs/noise.md).

Estimate: ``theta_hat``, ``w^2`` and the body-z specific force are averaged exponentially with time
constant :data:`WINDOW_TIME_S` (the role of identify's window of :data:`mixers.estimation.ESTIMATE_WINDOW_S`);
every ``1 / EVALUATION_HZ`` those means are kept, and ``EFF_i`` is the mean over the last
:data:`MEAN_S` of :func:`~mixers.estimation.effectiveness_from_thrust` of each (thrust ``-m f_z``). The
programme is evaluated on short means and its results averaged, not run once on long means: its sparse
solution is piecewise linear in the data, and a long mean that still holds the flight before a fault
reads the failed motor high (0.72 for 0.65 with 10 s means on ``paper_hexacopter`` outdoors, against 0.69
this way). A fault shows fully after about ``AVERAGING_TIME_S + MEAN_S``.

Measured on the shipped hover scenarios with the ``outdoor_hover`` profile (seed 1, every motor at the
fault, docs/noise.md): within 0.04 of the truth on every motor of every vehicle, where the control law's
``theta_hat`` read up to 0.15 off.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

import numpy as np

from .allocation.adaptive import AdaptiveAllocator
from .allocation.noise_robust import NoiseRobustness, auto_noise_robustness
from .estimation import ESTIMATE_WINDOW_S, estimate_effectiveness
from .geometry import Frame
from .linalg import matvec
from .virtual_inputs import VirtualInputs, auto_learning_rate

#: The health learner's rate scale (s): eta0 = eta0_auto dt / T (module docstring).
AVERAGING_TIME_S = 1.0
#: Time constant of the exponential means of theta_hat, w^2 and f_z one evaluation takes (s).
WINDOW_TIME_S = ESTIMATE_WINDOW_S
#: Evaluations per second of flight (5 times the worker's 1 per 10 changed no estimate by more than 0.001).
EVALUATION_HZ = 2.0
#: EFF_i is the mean of the evaluations over this last stretch of flight (s).
MEAN_S = 10.0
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
    """The health learner: the ``moments_and_thrust`` allocator with its noise-robust window and axis gains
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


def mean_effectiveness(inputs: VirtualInputs, theta_hat: np.ndarray, speed_squared: np.ndarray | None,
                       thrust_N: np.ndarray | None) -> np.ndarray:
    """The mean of :func:`~mixers.estimation.estimate_effectiveness` over E evaluations.

    Parameters
    ----------
    inputs : VirtualInputs
    theta_hat : (E, l, n_v)
    speed_squared : (E, l), optional     mean absolute squared speeds of each ((rad/s)^2)
    thrust_N : (E,), optional            mean thrust ``-m f_z`` of each (N; NaN: none yet)

    Returns
    -------
    ndarray, shape (l,)
    """
    return np.mean([estimate_effectiveness(
        inputs, theta_hat[e], speed_squared=None if speed_squared is None else speed_squared[e],
        thrust_N=None if thrust_N is None or not math.isfinite(thrust_N[e]) else float(thrust_N[e]))
        for e in range(len(theta_hat))], axis=0)


class HealthEstimator:
    """``EFF_i`` from the rates and the squared speeds the motors got (module docstring).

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
        self._pinv = np.linalg.pinv(stack("M_v"))
        self._B = stack("B")
        shape = (len(self._members),) if self._batch else ()
        self._eps = np.empty((*shape, self._B.shape[-1]))
        self._weight = 1.0 - math.exp(-self.period_s / WINDOW_TIME_S)
        self._theta = np.zeros((*shape, *self._pinv.shape[-2:]))
        self._speed: np.ndarray | None = None
        self._force = np.full(shape, np.nan)
        self._every = max(1, round(rate_hz / EVALUATION_HZ))
        self._steps = 0
        kept = max(1, round(MEAN_S * EVALUATION_HZ))
        self._evaluations: deque[tuple[np.ndarray, np.ndarray, np.ndarray]] = deque(maxlen=kept)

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
        if learn and np.all(np.isfinite(x_prev)) and np.all(np.isfinite(x_now)) and np.all(np.isfinite(w2)):
            learner_step(self.learner, self._pinv, self._B, x_prev, x_now, w2, self._eps)
        else:
            self.learner.interrupt()
        weight = self._weight
        self._theta += weight * (self.learner.theta_hat - self._theta)
        self._speed = w2.copy() if self._speed is None else self._speed + weight * (w2 - self._speed)
        if specific_force_z_m_s2 is not None:
            force = np.asarray(specific_force_z_m_s2, dtype=float)
            measured = np.isfinite(force)
            # The first reading starts the mean; a missing one leaves it.
            start = measured & ~np.isfinite(self._force)
            self._force = np.where(measured, np.where(start, force, self._force + weight * (force - self._force)),
                                   self._force)
        self._steps += 1
        if self._steps % self._every == 0:
            self._evaluations.append((self._theta.copy(), self._speed.copy(), self._force.copy()))

    def evaluations(self) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """What ``EFF_i`` is the mean of: ``theta_hat`` (E, ..., l, 4), ``w^2`` (E, ..., l) and thrust
        ``-m f_z`` (E, ...; NaN: not measured), or None where nothing was given; before the first
        evaluation, the present means."""
        kept: list[tuple[np.ndarray, np.ndarray | None, np.ndarray]] = (
            list(self._evaluations) or [(self._theta, self._speed, self._force)])
        theta = np.array([e[0] for e in kept])
        speed = None if kept[0][1] is None else np.array([e[1] for e in kept])
        force = np.array([e[2] for e in kept])
        thrust = None if self._mass_kg is None or not np.any(np.isfinite(force)) else -self._mass_kg * force
        return theta, speed, thrust

    def estimate(self) -> np.ndarray:
        """``EFF_i`` (l,), or (C, l) for a batch: 1 everywhere before the first step."""
        theta, speed, thrust = self.evaluations()
        if not self._batch:
            return mean_effectiveness(self._members[0], theta, speed, thrust)
        return np.array([mean_effectiveness(member, theta[:, c], None if speed is None else speed[:, c],
                                            None if thrust is None else thrust[:, c])
                         for c, member in enumerate(self._members)])
