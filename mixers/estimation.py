"""Per-motor effectiveness implied by an allocator estimate (the ``EFF_i`` health values)."""

from __future__ import annotations

import math
from collections import deque

import numpy as np

# At import, not at the first estimate: importing scipy.optimize takes ~0.2 s, which stalled
# the live loop at its first EFF_i health message.
import scipy.optimize

from .virtual_inputs import VirtualInputs

#: An ``EFF_i`` evaluation of ``moments_and_thrust`` averages the squared speeds and the measured thrust
#: over this last stretch of flight (s): a window in identify's replay, a time constant in mixers.health.
ESTIMATE_WINDOW_S = 1.0


def effectiveness_from_theta(M: np.ndarray, theta_hat: np.ndarray) -> np.ndarray:
    """Least-squares Lambda diagonal from ``M Lambda (M^+ + theta_hat) = I``.

    With ``G = M^+ + theta_hat`` (l x n), ``M Lambda G = sum_i lambda_i m_i g_i^T``
    (m_i column i of M, g_i row i of G) is linear in lambda, so the n^2
    equations are solved for the l unknowns by least squares (minimum norm
    where the data do not determine every motor, e.g. opposite rotors of a
    hexacopter whose columns of M are negatives of each other).

    Parameters
    ----------
    M : ndarray, shape (n, l)
    theta_hat : ndarray, shape (l, n), or (C, l, n)

    Returns
    -------
    ndarray, shape (l,) or (C, l)
        Estimated effectiveness per motor (1 = nominal).
    """
    return effectiveness_from_allocation(M, np.linalg.pinv(M) + theta_hat)


def effectiveness_from_allocation(M: np.ndarray, G: np.ndarray) -> np.ndarray:
    """Least-squares Lambda diagonal from ``M Lambda G = I`` for any allocation matrix G.

    Minimum norm where the data leave motors undetermined, with the rank cut-off of
    ``numpy.linalg.lstsq``; NaN for a member whose G is not finite.

    Parameters
    ----------
    M : ndarray, shape (n, l)
    G : ndarray, shape (l, n), or (C, l, n) for C members
        E.g. ``M^+ + theta_hat``, or an autopilot's factor table in its normalised units.

    Returns
    -------
    ndarray, shape (l,) or (C, l)
    """
    n, l = M.shape
    G = np.asarray(G, dtype=float)
    finite = np.all(np.isfinite(G), axis=(-2, -1))
    G = np.where(finite[..., None, None], G, 0.0)
    # basis[..., a * n + b, i] = M[a, i] G[..., i, b]: column i is vec(m_i g_i^T)
    basis = np.einsum("ai,...ib->...abi", M, G).reshape(*G.shape[:-2], n * n, l)
    solution = np.linalg.pinv(basis, rcond=np.finfo(float).eps * max(n * n, l)) @ np.eye(n).ravel()
    return np.where(finite[..., None], solution, np.nan)


def effectiveness_from_thrust(inputs: VirtualInputs, theta_hat: np.ndarray, *, speed_squared: np.ndarray | None,
                              thrust_N: float | None) -> np.ndarray:
    """Per-motor effectiveness for ``moments_and_thrust``: the sparsest explanation of the data.

    Two facts are used, each linear in ``lambda``:

    - moments: the learnt thrust column ``g = (M_T^+ + theta_hat)[:, 3]`` must produce no
      moment, ``sum_i lambda_i m_i g_i = 0`` (3 equations; the law drives
      ``M Lambda (M_T^+ + theta_hat) -> [I 0]``, and the thrust column is learnt whenever the
      vehicle flies, where the moment columns are learnt only along excited directions);
    - thrust: the accelerometer's body-z specific force ``f_z = -T / m`` gives the thrust
      produced by the commanded squared speeds ``w^2``: ``sum_i lambda_i k_i w_i^2 = T``.

    Moments alone tell only how rotors differ (opposite rotors trade against each other);
    the thrust fixes the level. With 4 equations and l > 4 motors, the estimate is the one
    with the fewest and smallest departures from nominal: ``min sum |lambda_i - 1|`` subject
    to the equations and ``0 <= lambda_i <= 1.5`` (a linear programme), which recovers a
    single failed motor exactly where least squares (minimum ``||lambda - 1||``) spreads the
    loss over its neighbours. Without a thrust measurement the moment equations are used alone;
    if the bounds make the equations infeasible, the least-squares departure is returned.

    Parameters
    ----------
    inputs : VirtualInputs
        ``moments_and_thrust`` inputs (``M_T`` 4 x l, moment rows ``M``).
    theta_hat : ndarray, shape (l, 4)
    speed_squared : ndarray, shape (l,), optional
        Commanded absolute squared rotor speeds ((rad/s)^2), averaged as the thrust is.
    thrust_N : float, optional
        Measured collective thrust ``-m f_z`` (N).

    Returns
    -------
    ndarray, shape (l,)
        Estimated effectiveness per motor (1 = nominal).
    """
    G = np.linalg.pinv(inputs.M_v) + theta_hat
    M = inputs.M
    rows = [M * G[:, 3]]  # (3, l): column i is m_i g_i
    targets = [np.zeros(M.shape[0])]
    if speed_squared is not None and thrust_N is not None and np.isfinite(thrust_N):
        k = inputs.M_v[3] / inputs.thrust_scale_per_N
        rows.append((k * np.asarray(speed_squared, dtype=float))[None, :])
        targets.append(np.array([thrust_N]))
    A = np.vstack(rows)
    b = np.concatenate(targets)
    scale = np.linalg.norm(A, axis=1)
    scale[scale == 0.0] = 1.0
    A, b = A / scale[:, None], b / scale
    departure = sparsest_departure(A, b - A.sum(axis=1))
    if departure is None:  # inconsistent data beyond the bounds: the least-squares departure instead
        departure, *_ = np.linalg.lstsq(A, b - A.sum(axis=1), rcond=None)
    return 1.0 + departure


def sparsest_departure(A: np.ndarray, b: np.ndarray, *, unbounded: int = 0,
                       unbounded_cost: float = 1.0) -> np.ndarray | None:
    """The departure ``d`` from nominal with the least weighted l1 norm that the equations allow (a linear
    programme, HiGHS): ``min sum |d_i|`` subject to ``A d = b``, ``-1 <= d_i <= 0.5`` on the effectiveness
    entries (lambda in [0, 1.5]); the last ``unbounded`` entries are other unknowns, free, each ``|d_j|`` at
    ``unbounded_cost``. None when the equations cannot be met within the bounds.

    Parameters
    ----------
    A : (m, n)   b : (m,)

    Returns
    -------
    ndarray, shape (n,), or None
    """
    n = A.shape[1]
    l = n - unbounded
    cost = np.concatenate([np.ones(l), np.full(unbounded, unbounded_cost)])
    free = [(0.0, None)] * unbounded
    # d = p - q, p, q >= 0: minimise cost . (p + q) subject to A (p - q) = b.
    result = scipy.optimize.linprog(np.concatenate([cost, cost]), A_eq=np.hstack([A, -A]), b_eq=b,
                                    bounds=[(0.0, 0.5)] * l + free + [(0.0, 1.0)] * l + free, method="highs")
    return result.x[:n] - result.x[n:] if result.success else None


def estimate_effectiveness(inputs: VirtualInputs, theta_hat: np.ndarray, *, speed_squared: np.ndarray | None = None,
                           thrust_N: float | None = None) -> np.ndarray:
    """The ``EFF_i`` health values for either form: :func:`effectiveness_from_theta` for
    ``moments`` (thrust data unused), :func:`effectiveness_from_thrust` for ``moments_and_thrust``."""
    if inputs.axis_count == inputs.M.shape[0]:
        return effectiveness_from_theta(inputs.M, theta_hat)
    if not np.all(np.isfinite(theta_hat)):
        return np.full(theta_hat.shape[0], np.nan)
    return effectiveness_from_thrust(inputs, theta_hat, speed_squared=speed_squared, thrust_N=thrust_N)


class EffectivenessWindow:
    """What an ``EFF_i`` evaluation of ``companion identify`` averages: the absolute squared rotor speeds
    and the measured body-z specific force over the last :data:`ESTIMATE_WINDOW_S` of a log, the oldest
    leaving as a new one comes. (The live loop, the simulator and the batch average exponentially over
    the same time instead, in :class:`mixers.health.HealthEstimator`.)

    Parameters
    ----------
    capacity : int
        Steps kept.
    """

    def __init__(self, capacity: int) -> None:
        self._speeds: deque[np.ndarray] = deque(maxlen=capacity)
        self._forces: deque[float] = deque(maxlen=capacity)

    @staticmethod
    def steps(window_s: float, rate_hz: float) -> int:
        """Steps in a window of ``window_s`` at ``rate_hz`` (at least 1)."""
        return max(1, round(window_s * rate_hz))

    def add(self, speed_squared: np.ndarray, specific_force_z_m_s2: float | None = None) -> None:
        """One step: absolute squared speeds ((rad/s)^2, (l,)) and, if measured, ``f_z`` (m/s^2;
        a non-finite reading is left out)."""
        self._speeds.append(np.array(speed_squared, dtype=float))
        if specific_force_z_m_s2 is not None and math.isfinite(specific_force_z_m_s2):
            self._forces.append(float(specific_force_z_m_s2))

    def estimate(self, inputs: VirtualInputs, theta_hat: np.ndarray, *, mass_kg: float | None) -> np.ndarray:
        """``EFF_i`` (l,) from ``theta_hat`` (l, n_v) and the window's means (thrust ``-m f_z``)."""
        speed_squared = np.mean(self._speeds, axis=0) if self._speeds else None
        thrust_N = -mass_kg * float(np.mean(self._forces)) if self._forces and mass_kg is not None else None
        return estimate_effectiveness(inputs, theta_hat, speed_squared=speed_squared, thrust_N=thrust_N)
