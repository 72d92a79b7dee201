"""The discrete adaptive allocator of Sisson et al., eqs. (4) and (10), for any virtual input.

Registered as ``adaptive`` (:mod:`mixers.allocation.registry`).
"""

from __future__ import annotations

import math

import numpy as np

from ..design import check_effectiveness_matrix, check_square
from ..errors import DesignError


class AdaptiveAllocator:
    """``u(k) = (M_v^+ + theta_hat(k)) v(k)`` with the normalised update law (10)::

        theta_hat(k+1) = theta_hat(k)
            - eta0 M^T B^-1 (e(k+1) - A_r e(k)) v(k)^T / (1 + e(k)^T P e(k))

    With ``M_v = M`` and ``v = v_d`` this is the paper's law exactly; with
    ``M_v = M_T = [M; s k^T]`` and ``v = [tau_d; s T]`` the generalised one of
    :mod:`mixers.virtual_inputs` (``theta_hat`` l x 4, bound (19')).

    Parameters
    ----------
    M_v : ndarray, shape (n_v, l)
        Virtual effectiveness matrix, full row rank: ``M`` (n_v = n) or ``M_T``.
    M : ndarray, shape (n, l), optional
        Moment rows that reach the rates (the gain ``M^T B^-1``); ``M_v`` by default.
    B : ndarray, shape (n, n)
        Discrete input matrix of the plant (7); invertible.
    A_r : ndarray, shape (n, n)
        Reference-model state matrix (8).
    P : ndarray, shape (n, n)
        Solution of ``A_r^T P A_r - P + R = 0``.
    eta0 : float
        Learning rate; must satisfy (19), which :func:`mixers.design.check_learning_rate`
        enforces before an allocator is built by the controller factory.
    theta_bound : float, optional
        Projection radius: after each update ``||theta_hat||_F`` is scaled back to at most
        this value (none by default, as in the paper).

    Notes
    -----
    ``e(k+1) - A_r e(k) = x(k+1) - A x(k) - B v_d(k)`` is the one-step prediction
    error of the plant given the virtual command, so the law needs no knowledge
    of Lambda. The update costs two small mat-vecs and one rank-1 update; all
    buffers are allocated once.
    """

    def __init__(
        self,
        M_v: np.ndarray,
        *,
        M: np.ndarray | None = None,
        B: np.ndarray,
        A_r: np.ndarray,
        P: np.ndarray,
        eta0: float,
        theta_bound: float | None = None,
    ) -> None:
        M_v = check_effectiveness_matrix(M_v)
        M = M_v if M is None else check_effectiveness_matrix(M)
        n, l = M.shape
        if M_v.shape[1] != l or M_v.shape[0] < n:
            raise DesignError(f"M_v: expected n_v x {l} with n_v >= {n}, found {M_v.shape[0]} x {M_v.shape[1]}")
        n_v = M_v.shape[0]
        B = check_square(B, "B", n)
        A_r = check_square(A_r, "A_r", n)
        P = check_square(P, "P", n)
        if not np.isfinite(eta0) or eta0 <= 0.0:
            raise DesignError(f"eta0: learning rate must be a finite number > 0, found {eta0!r}")
        if theta_bound is not None and (not np.isfinite(theta_bound) or theta_bound <= 0.0):
            raise DesignError(f"theta_bound: must be a finite number > 0, found {theta_bound!r}")
        try:
            B_inv = np.linalg.inv(B)
        except np.linalg.LinAlgError as exc:
            raise DesignError(f"B: singular input matrix {B.tolist()}") from exc
        self.eta0 = float(eta0)
        self.theta_bound = theta_bound
        self._pinv = np.linalg.pinv(M_v)
        self._gain = self.eta0 * M.T @ B_inv  # (l, n): eta0 M^T B^-1
        self._M = M.copy()
        self._B_inv = B_inv
        self._A_r = A_r.copy()
        self._P = P.copy()
        self._theta = np.zeros((l, n_v))
        self._work_n = np.empty(n)
        self._work_l = np.empty(l)
        self._rank1 = np.empty((l, n_v))
        # The update's outer product as a (l, 1) x (1, n_v) BLAS product into _rank1: each entry is
        # the one product d_i v_j (np.multiply.outer's numbers, an exact zero always +0.0), in half
        # of np.multiply.outer's time. A view of _work_l, where the update direction is computed.
        self._direction_column = self._work_l.reshape(-1, 1)
        self._effective = np.empty((l, n_v))

    @property
    def axis_count(self) -> int:
        return self._theta.shape[1]

    @property
    def motor_count(self) -> int:
        return self._theta.shape[0]

    @property
    def learning_rate(self) -> float:
        return self.eta0

    @property
    def theta_hat(self) -> np.ndarray:
        return self._theta.copy()

    def allocate(self, v_d: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Eq. (4) with ``v_d`` the virtual input v (n_v,)."""
        np.add(self._pinv, self._theta, out=self._effective)
        return self._effective.dot(v_d, out)  # np.matmul's BLAS call, half its overhead

    def adapt(self, e_prev: np.ndarray, e_now: np.ndarray, v_d_prev: np.ndarray) -> None:
        """Eq. (10) with ``e(k) = e_prev``, ``e(k+1) = e_now`` (n,), ``v(k) = v_d_prev`` (n_v,)."""
        prediction_error = self._work_n
        self._A_r.dot(e_prev, prediction_error)
        np.subtract(e_now, prediction_error, out=prediction_error)
        normaliser = 1.0 + float(e_prev.dot(self._P).dot(e_prev))
        direction = self._gain.dot(prediction_error, self._work_l)
        direction /= normaliser
        self._direction_column.dot(v_d_prev.reshape(1, -1), self._rank1)  # the outer product: see _direction_column
        self._theta -= self._rank1
        self._project()

    def _project(self) -> None:
        """Scale ``theta_hat`` back to ``||theta_hat||_F <= theta_bound`` (if a bound is set)."""
        if self.theta_bound is not None:
            flat = self._theta.ravel()  # np.linalg.norm's own arithmetic, sqrt(x . x), without its checks
            norm = math.sqrt(float(flat.dot(flat)))
            if norm > self.theta_bound:
                self._theta *= self.theta_bound / norm

    def reset(self) -> None:
        self._theta[...] = 0.0

    def restore(self, theta_hat: np.ndarray) -> None:
        theta_hat = np.asarray(theta_hat, dtype=float)
        if theta_hat.shape != self._theta.shape:
            raise DesignError(
                f"theta_hat: expected shape {self._theta.shape[0]} x {self._theta.shape[1]}, "
                f"found {' x '.join(map(str, theta_hat.shape))}"
            )
        if not np.all(np.isfinite(theta_hat)):
            raise DesignError("theta_hat: contains non-finite values")
        self._theta[...] = theta_hat
