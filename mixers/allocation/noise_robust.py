"""The adaptive allocator made robust to gyro noise: windowed update, per-axis gain, leakage.

The options of :class:`~mixers.allocation.adaptive.AdaptiveAllocator` (a scenario's
``adaptation.window_s``, ``axis_gain``, ``leak_time_s``; ``auto`` resolves with
:func:`auto_noise_robustness`). With one-step windows, unit gains and no leakage the law is the
paper's (10) itself.

Why: gyro noise
---------------
With measured rates ``x_m = x + n`` (n white, covariance ``sigma^2 I``) the one-step prediction error
of (10) is, on the linear model (7) with ``A_r = A - B K1``, ``B_r = B K2`` and the matching of (12'),

    eps(k) = e(k+1) - A_r e(k) = Phi theta_tilde v(k) + n(k+1) - A n(k),      Phi = B M Lambda

Two things go wrong (measured in ``docs/thrust_allocation.md``, 'Gyro noise'):

1. *Bias of the moment columns.* The moment part of ``v(k) = [-D K1 x_m + D K2 r; s T]`` carries
   ``-D K1 n(k)``, so ``E[eps v^T]`` has the term ``sigma^2 A K1^T D`` even when ``theta_hat`` is right
   (errors in variables): the moment columns drift steadily (the feedback gain ``M (M_v^+ + theta_hat)``
   drifted from I to -2..-8 in 20 s of hover at 0.2 deg/s). In hover the moment regressor is noise
   only, so nothing holds them.
2. *Noise fed to the motors through a weak axis.* At ``eta0: auto`` (dead-beat) each update cancels
   the step's measured error, noise included: the moment ``B_ii^-1 (n(k+1) - n(k))`` on axis i. For
   yaw, ``B^-1`` is 10-25 times larger per unit of authority than for roll, and on ``paper_hexacopter``
   at 100 Hz 0.2 deg/s of noise asked for +-50 % of the hover squared speed in yaw at every step,
   saturating the motors (the thrust column alone, with a noise-free regressor, diverged).

The law
-------
Prediction error in moment units, ``y(k) = B^-1 eps(k) = M Lambda theta_tilde v(k)`` (+ noise; ``M``, ``B``
the scaled ``Mbar``, ``Bbar`` for ``moments_and_thrust``). Hold ``theta_hat`` over a window of N adapted
steps j, then, with ``Gamma = diag(gamma_i)``, ``0 < gamma_i <= 1``:

    S_y = sum_j y(j) = M Lambda theta_tilde S_v,     S_v = sum_j v(j)                          (10w)
    theta_hat <- theta_hat - (eta0 / N^2) M^T Gamma S_y S_v^T / nu,    nu = max_j (1 + e(j)^T P e(j))
    theta_hat[:, :n] <- (1 - l) theta_hat[:, :n],     l = N dt / T_leak                           (10l)

(10w) is exact for any set of steps with ``theta_hat`` constant, so a step the controller skips
(saturation, resync) just leaves the sums. Over a window the noise telescopes,
``sum_j (n(j+1) - A n(j)) = n(k+N) - A n(k) + (I - A) sum n``, the size of one sample, while the
signal grows as N. ``Gamma`` slows the axes with little moment authority (their injected noise moment
is ``gamma_i`` times smaller); (10l) pulls the moment columns (the first n, whose regressor is biased)
towards 0 with time constant ``T_leak``, which bounds their drift; the thrust column (noise-free
regressor, the column that cancels a failed rotor's trim moment) does not leak.

Bound and Lyapunov function (noise-free, ``0 < Lambda <= I``)
--------------------------------------------------------------
With ``a = M Lambda theta_tilde S_v`` (n,), ``mu = eta0 / (N^2 nu)`` and the parameter part of (15),
``W = tr(theta_tilde^T Lambda theta_tilde)``, the step (10w) gives

    W+ - W = -2 mu a^T Gamma a + mu^2 |S_v|^2 a^T Gamma M Lambda M^T Gamma a
           <= -mu a^T Gamma a (2 - eta0 lambda_max(M M^T) |S_v|^2 / (N^2 nu))

(``Gamma^2 <= Gamma``) and ``|S_v|^2 <= N sum_j |v(j)|^2 <= N^2 m* nu`` by (29)/(29'), so under the
same bound (19)/(19'), ``eta0 < 2 / (lambda_max(M M^T) m*)``: ``W`` never increases through (10w), and
``sum a^T Gamma a / nu`` is finite. The leak (10l) replaces the moment part ``X`` of ``theta_tilde`` by
``(1 - l) X - l Y`` with ``Y`` the moment part of ``theta*``; by the triangle inequality
``||(1 - l) X - l Y||_Lambda <= (1 - l) ||X||_Lambda + l ||Y||_Lambda``, which is at most ``||X||_Lambda``
when ``||X||_Lambda >= ||Y||_Lambda``. Hence at every update

    W(k+1) <= W(k)    or    ||moment part of theta_tilde(k+1)||_Lambda < ||moment part of theta*||_Lambda

so ``theta_hat`` stays bounded (sigma-modification). The price is a bias: the moment columns settle
short of ``theta*`` where the leak balances the gradient, so ``e`` tends to a small non-zero value
instead of 0 (measured final ``||e||`` 2.3e-4 to 3.8e-4 rad/s noise-free in the hover test, against
1.5e-5 to 5e-5 with the one-step law). ``tests/companion/test_gyro_noise.py`` checks both statements along
simulated runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import DesignError
from ..geometry import Frame, effectiveness_matrix, hover_speed_squared

#: ``window_s: auto`` for ``moments_and_thrust``: 5 ms, i.e. one step at 100 Hz and two at 400 Hz.
#: Measured (hover, motor at 65 %): a one-step window does not hold ``hex_x`` at 400 Hz with 0.2 deg/s
#: of noise, and a longer window costs tilt (noise-free: ``paper_hexacopter`` 0.77, 1.73, 3.07 deg with
#: 1, 2, 3 steps at 100 Hz; ``hex_x`` 1.28, 2.6 deg with 2, 3 steps at 400 Hz).
AUTO_WINDOW_S = 0.005
#: ``leak_time_s: auto`` for ``moments_and_thrust`` (s). Measured with the auto window and gains: both
#: frames hold at 0.2 deg/s with 0.3 s and 1 s; at 0.5 deg/s ``hex_x`` tilts 8.1 deg with 0.3 s, 22 deg
#: with 1 s; without a leak the moment columns drift (the feedback gain changes sign within 20 s).
AUTO_LEAK_TIME_S = 0.3


@dataclass(frozen=True, kw_only=True, slots=True)
class NoiseRobustness:
    """Resolved options of the law (10w)/(10l).

    Attributes
    ----------
    window_steps : int        N >= 1, adapted steps per update
    axis_gain : (n,)          Gamma's diagonal, each in (0, 1]
    leak_per_update : float   l in [0, 1): moment columns scaled by (1 - l) after each update
    """

    window_steps: int
    axis_gain: np.ndarray
    leak_per_update: float

    def __post_init__(self) -> None:
        if not isinstance(self.window_steps, int) or self.window_steps < 1:
            raise DesignError(f"window_steps: must be an integer >= 1, found {self.window_steps!r}")
        gain = np.asarray(self.axis_gain, dtype=float)
        if gain.ndim != 1 or not np.all((gain > 0.0) & (gain <= 1.0)):
            raise DesignError(f"axis_gain: expected numbers in (0, 1], found {gain.tolist()}")
        if not (math.isfinite(self.leak_per_update) and 0.0 <= self.leak_per_update < 1.0):
            raise DesignError(f"leak_per_update: must be in [0, 1), found {self.leak_per_update!r}")

    @property
    def is_plain(self) -> bool:
        """One-step window, unit gains, no leak: the law (10) itself."""
        return self.window_steps == 1 and bool(np.all(self.axis_gain == 1.0)) and self.leak_per_update == 0.0


def window_steps(window_s: float, rate_hz: float) -> int:
    """N = max(1, round(window_s * rate_hz)): control steps per adaptation window."""
    if not (math.isfinite(window_s) and window_s >= 0.0):
        raise DesignError(f"window_s: must be a finite number >= 0, found {window_s!r}")
    return max(1, round(window_s * rate_hz))


def leak_per_update(leak_time_s: float | None, steps: int, rate_hz: float) -> float:
    """l = min(N dt / T_leak, 0.5) per update (0 without a leak); the cap keeps one update from
    halving the moment columns more than once at low rates."""
    if leak_time_s is None:
        return 0.0
    if not (math.isfinite(leak_time_s) and leak_time_s > 0.0):
        raise DesignError(f"leak_time_s: must be a finite number > 0, found {leak_time_s!r}")
    return min(steps / (rate_hz * leak_time_s), 0.5)


def auto_axis_gain(frame: Frame) -> np.ndarray:
    """``axis_gain: auto``: ``gamma_i = sqrt(alpha_i / max_j alpha_j)`` (n,).

    ``alpha_i = sum_k |M_ik| w_h,k^2 / J_ii`` is axis i's angular acceleration authority about hover
    (rad/s^2 per unit of commanded squared speed spread of one hover trim). The noise moment a
    dead-beat update injects on axis i, relative to that authority, is ``gamma_i sigma / (dt alpha_i)``;
    ``gamma_i = alpha_i / alpha_max`` would equalise it over the axes, the square root splits the
    difference with the learning speed of the weak axis (the full ratio, 0.04 for yaw on ``hex_x``, left
    the final ``||e||`` at 0.1 rad/s with a 3-step window). Gives [0.93, 1, 0.28] for ``paper_hexacopter``
    and [1, 0.81, 0.20] for ``hex_x``. Needs ``frame.mass_kg`` (hover trim).
    """
    M = effectiveness_matrix(frame)
    alpha = (np.abs(M) @ hover_speed_squared(frame)) / np.diag(frame.inertia_kg_m2)
    return np.sqrt(alpha / alpha.max())


def auto_noise_robustness(frame: Frame, rate_hz: float) -> NoiseRobustness:
    """The defaults of ``moments_and_thrust``: :data:`AUTO_WINDOW_S`, :func:`auto_axis_gain`,
    :data:`AUTO_LEAK_TIME_S`."""
    steps = window_steps(AUTO_WINDOW_S, rate_hz)
    return NoiseRobustness(window_steps=steps, axis_gain=auto_axis_gain(frame),
                           leak_per_update=leak_per_update(AUTO_LEAK_TIME_S, steps, rate_hz))
