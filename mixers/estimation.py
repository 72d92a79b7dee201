"""Per-motor effectiveness implied by an allocator estimate (the ``EFF_i`` health values)."""

from __future__ import annotations

import numpy as np

# At import, not at the first estimate: importing scipy.optimize takes ~0.2 s, which stalled
# the live loop at its first EFF_i health message.
import scipy.optimize

from .virtual_inputs import VirtualInputs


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
    theta_hat : ndarray, shape (l, n)

    Returns
    -------
    ndarray, shape (l,)
        Estimated effectiveness per motor (1 = nominal).
    """
    return effectiveness_from_allocation(M, np.linalg.pinv(M) + theta_hat)


def effectiveness_from_allocation(M: np.ndarray, G: np.ndarray) -> np.ndarray:
    """Least-squares Lambda diagonal from ``M Lambda G = I`` for any allocation matrix G.

    Parameters
    ----------
    M : ndarray, shape (n, l)
    G : ndarray, shape (l, n)
        E.g. ``M^+ + theta_hat``, or an autopilot's factor table in its normalised units.

    Returns
    -------
    ndarray, shape (l,)
    """
    n, l = M.shape
    basis = np.empty((n * n, l))
    for i in range(l):
        basis[:, i] = np.outer(M[:, i], G[i]).ravel()
    solution, *_ = np.linalg.lstsq(basis, np.eye(n).ravel(), rcond=None)
    return solution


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
    l = M.shape[1]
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
    # lambda = 1 + p - q, p, q >= 0: minimise sum(p + q) subject to A (1 + p - q) = b.
    result = scipy.optimize.linprog(
        np.ones(2 * l), A_eq=np.hstack([A, -A]), b_eq=b - A.sum(axis=1),
        bounds=[(0.0, 0.5)] * l + [(0.0, 1.0)] * l, method="highs",
    )
    if not result.success:  # inconsistent data beyond the bounds: the least-squares departure instead
        departure, *_ = np.linalg.lstsq(A, b - A.sum(axis=1), rcond=None)
        return 1.0 + departure
    return 1.0 + result.x[:l] - result.x[l:]


def estimate_effectiveness(inputs: VirtualInputs, theta_hat: np.ndarray, *, speed_squared: np.ndarray | None = None,
                           thrust_N: float | None = None) -> np.ndarray:
    """The ``EFF_i`` health values for either form: :func:`effectiveness_from_theta` for
    ``moments`` (thrust data unused), :func:`effectiveness_from_thrust` for ``moments_and_thrust``."""
    if inputs.axis_count == inputs.M.shape[0]:
        return effectiveness_from_theta(inputs.M, theta_hat)
    return effectiveness_from_thrust(inputs, theta_hat, speed_squared=speed_squared, thrust_N=thrust_N)
