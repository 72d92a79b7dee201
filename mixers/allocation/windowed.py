"""The adaptive allocator with the update law (10) taken over windows of N control steps.

Registered under the same name as the one-step law (``adaptive``); a scenario chooses the window
with ``adaptation.window_s`` (:func:`window_steps`), and a window of one step *is* the paper's law,
built as :class:`~mixers.allocation.adaptive.AdaptiveAllocator` so its numbers stay bit for bit.

Why: gyro noise
---------------
With measured rates ``x_m = x + n`` (n white, covariance ``sigma^2 I``) the one-step prediction error
of (10) is, on the linear model (7) with ``A_r = A - B K1``, ``B_r = B K2`` and the matching of (12'),

    eps(k) = e(k+1) - A_r e(k) = Phi theta_tilde v(k) + n(k+1) - A n(k),      Phi = B M Lambda

and the moment part of the regressor ``v(k) = -K1 x_m(k) + K2 r(k)`` carries ``-K1 n(k)``. So
``E[eps v^T] = Phi theta_tilde E[v v^T] + sigma^2 A K1^T``: the gradient law settles where the
second term is cancelled, a ``theta_hat`` that makes the loop dead-beat on its own noise (the
errors-in-variables bias), which with motor lag is an unstable loop. The per-step signal in
``eps`` is one period's rate change, so at a high rate the noise dwarfs it.

The windowed law
----------------
Hold ``theta_hat`` over a window of N consecutive adapted steps ``j`` and sum:

    S_eps = sum_j eps(j) = Phi theta_tilde S_v,     S_v = sum_j v(j)                      (10w)
    theta_hat <- theta_hat - (eta0 / N^2) M^T B^-1 S_eps S_v^T / nu,   nu = max_j (1 + e(j)^T P e(j))

(``M``, ``B`` the scaled ``Mbar``, ``Bbar`` for ``moments_and_thrust``). The identity (10w) is exact
for any set of steps with ``theta_hat`` constant, so a step skipped by the controller (saturation,
resync) just leaves the sum. With noise the sums telescope:

    sum_j (n(j+1) - A n(j)) = n(k+N) - A n(k) + (I - A) sum_{0<i<N} n(k+i)

is of the size of one sample (``A`` is near ``I`` for rates), while the signal grows as N. Only the
``n(k)`` of the first step is shared with ``S_v``: the bias term is the one-step ``sigma^2 A K1^T``
once per window, against a signal N^2 times the one-step one, so relative to the signal it shrinks
as ``1/N^2``, and the zero-mean noise in an update as ``1/N``.

Bound and Lyapunov function (noise-free)
----------------------------------------
With ``a = M Lambda theta_tilde S_v`` (n,), ``M^T B^-1 S_eps = M^T a``, and
``mu = eta0 / (N^2 nu)``, for ``W = tr(theta_tilde^T Lambda theta_tilde)`` (the parameter part of
(15)) and ``0 < Lambda <= I``:

    W+ - W = -2 mu |a|^2 + mu^2 |S_v|^2 a^T M Lambda M^T a
           <= -mu |a|^2 (2 - eta0 lambda_max(M M^T) |S_v|^2 / (N^2 nu))

and ``|S_v|^2 <= N sum_j |v(j)|^2 <= N^2 m* nu`` by (29)/(29'), so under the same bound (19)/(19')

    eta0 < 2 / (lambda_max(M M^T) m*)   =>   W+ <= W - mu (2 - eta0 lambda_max m*) |a|^2 <= W

``W`` never increases from window to window, ``theta_hat`` stays bounded, and ``sum |a|^2 / nu`` is
finite, so the windowed prediction error ``S_eps`` goes to zero relative to ``sqrt(nu)``; with
``e(k+1) = A_r e(k) + eps(k)`` and ``A_r`` stable, ``e`` stays bounded as in the paper. ``eta0: auto``
and its dead-beat rule carry over unchanged (each block's normalised gain per *window* is at most 1),
and motor lag now acts within a window instead of between updates.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import DesignError
from .adaptive import AdaptiveAllocator

#: ``adaptation.window_s: auto`` for ``moments_and_thrust``: 50 ms, twice the motor time constants
#: of the shipped frames (25 ms), so a window sees a settled response; 5 steps at 100 Hz, 20 at 400 Hz.
AUTO_WINDOW_S = 0.05


def window_steps(window_s: float, rate_hz: float) -> int:
    """N = max(1, round(window_s * rate_hz)): control steps per adaptation window."""
    if not (math.isfinite(window_s) and window_s >= 0.0):
        raise DesignError(f"window_s: must be a finite number >= 0, found {window_s!r}")
    return max(1, round(window_s * rate_hz))


class WindowedAdaptiveAllocator(AdaptiveAllocator):
    """:class:`AdaptiveAllocator` whose update (10w) runs per axis over windows of adapted steps.

    Parameters are those of :class:`AdaptiveAllocator` plus ``window_steps`` (n ints >= 1, one per
    rate axis, not all 1). Axes with the same window form a group, updated together from the same
    sums; at most one group updates in a step (a group due in a step where another updated waits
    one more step, its sums grow by that step). Between its updates ``theta_hat`` is constant.
    """

    def __init__(self, M_v: np.ndarray, *, window_steps: tuple[int, ...], **kwargs: object) -> None:
        super().__init__(M_v, **kwargs)  # type: ignore[arg-type]
        n = self._A_r.shape[0]
        steps = tuple(window_steps)
        if len(steps) != n or not all(isinstance(w, int) and w >= 1 for w in steps) or max(steps) < 2:
            raise DesignError(f"window_steps: expected {n} integers >= 1, not all 1, found {window_steps!r}")
        self.window_steps = steps
        self._groups = [_Window(np.flatnonzero(np.array(steps) == w), w, self._theta.shape[1])
                        for w in sorted(set(steps))]
        self._moment_error = np.empty(n)

    def adapt(self, e_prev: np.ndarray, e_now: np.ndarray, v_d_prev: np.ndarray) -> None:
        """Add step k to every window (``B^-1 eps(k)``, ``v(k)``, ``1 + e(k)^T P e(k)``); update the
        group most overdue, if any is due."""
        prediction_error = self._work_n
        np.matmul(self._A_r, e_prev, out=prediction_error)
        np.subtract(e_now, prediction_error, out=prediction_error)
        np.matmul(self._B_inv, prediction_error, out=self._moment_error)
        normaliser = 1.0 + float(e_prev @ self._P @ e_prev)
        for group in self._groups:
            group.add(self._moment_error, v_d_prev, normaliser)
        due = [group for group in self._groups if group.count >= group.steps]
        if not due:
            return
        group = max(due, key=lambda g: g.count - g.steps)
        rate = self.eta0 / (float(group.count) ** 2 * group.normaliser)
        direction = self._M[group.axes].T @ group.sum_error
        np.multiply.outer(direction * rate, group.sum_v, out=self._rank1)
        self._theta -= self._rank1
        self._project()
        group.clear()

    def reset(self) -> None:
        super().reset()
        for group in self._groups:
            group.clear()

    def restore(self, theta_hat: np.ndarray) -> None:
        super().restore(theta_hat)
        for group in self._groups:
            group.clear()


class _Window:
    """Running sums of one group of axes: ``sum_j (B^-1 eps(j))[axes]``, ``sum_j v(j)``, ``max_j nu(j)``."""

    def __init__(self, axes: np.ndarray, steps: int, axis_count: int) -> None:
        self.axes = axes
        self.steps = steps
        self.sum_error = np.zeros(axes.size)
        self.sum_v = np.zeros(axis_count)
        self.normaliser = 1.0
        self.count = 0

    def add(self, moment_error: np.ndarray, v: np.ndarray, normaliser: float) -> None:
        self.sum_error += moment_error[self.axes]
        self.sum_v += v
        self.normaliser = max(self.normaliser, normaliser)
        self.count += 1

    def clear(self) -> None:
        self.sum_error[...] = 0.0
        self.sum_v[...] = 0.0
        self.normaliser = 1.0
        self.count = 0
