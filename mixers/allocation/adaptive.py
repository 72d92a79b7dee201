"""The discrete adaptive allocator of Sisson et al., eqs. (4) and (10), for any virtual input and feedback.

Registered as ``adaptive`` (:mod:`mixers.allocation.registry`). The law itself is
:mod:`mixers.allocation.update_law`; the noise-robust options (window, per-axis gain, leak) are
:mod:`mixers.allocation.noise_robust`, and with their plain values this is the paper's (10) exactly.
"""

from __future__ import annotations

import numpy as np

from ..design import check_effectiveness_matrix, check_square
from ..errors import DesignError
from . import update_law
from .learning import Filtered, FilteredLearning, LearningRule, OneStep, Windowed
from .noise_robust import NoiseRobustness

_NOTHING = np.zeros(0)


class AdaptiveAllocator:
    """``u(k) = (M_v^+ + theta_hat(k)) v(k)`` with the normalised update law (10)::

        theta_hat(k+1) = theta_hat(k) - eta0 M^T B^-1 eps(k) v(k)^T / (1 + e(k)^T P e(k))

    ``eps(k) = x(k+1) - A x(k) - B tau_d(k)`` is the one-step prediction error of the plant given
    the virtual command, which the feedback law supplies (:meth:`mixers.feedback.base.FeedbackLaw.prediction_error`;
    ``e(k+1) - A_r e(k)`` for the paper's reference model): the law needs no knowledge of Lambda and
    works behind any feedback. With ``M_v = M`` and ``v = tau_d`` it is the paper's law exactly; with
    ``M_v = M_T = [M; s k^T]`` and ``v = [tau_d; s T]`` the generalised one of :mod:`mixers.virtual_inputs`
    (``theta_hat`` l x 4, bound (19')).

    How each step becomes an update is a learning rule (:mod:`mixers.allocation.learning`): the paper's
    (10) by default, the windowed (10w)/(10l) of :mod:`mixers.allocation.noise_robust`, or the filtered
    (10f) of :mod:`mixers.allocation.learning`.

    Parameters
    ----------
    M_v : ndarray, shape (n_v, l), or (C, n_v, l) per member
        Virtual effectiveness matrix, full row rank: ``M`` (n_v = n) or ``M_T``.
    M : ndarray, shape (n, l), optional
        Moment rows that reach the rates (the gain ``M^T B^-1``); ``M_v`` by default.
    B : ndarray, shape (n, n), or (C, n, n)
        Discrete input matrix of the plant (7) in the coordinates of ``M``; invertible.
    eta0 : float, or ndarray (C,)
        Learning rate; must satisfy (19), which :func:`mixers.design.check_learning_rate` enforces
        before the registry builds an allocator. 0 for a member that does not learn.
    theta_bound : float or ndarray (C,), optional
        Projection radius (one per member for a batch): after each update ``||theta_hat||_F`` is scaled
        back to at most this value (none by default, as in the paper).
    learning : NoiseRobustness or FilteredLearning, optional
        The learning rule (:mod:`mixers.allocation.learning`): None or a plain NoiseRobustness, the
        one-step law (10); NoiseRobustness, the windowed (10w)/(10l); FilteredLearning, the filtered,
        dead-zoned, normalised (10f) that does not diverge on gyro noise (``eta0`` is then unused).

    Notes
    -----
    The update costs two small mat-vecs and one rank-1 update; all buffers are allocated once. A
    batch (``M_v`` of shape (C, n_v, l)) advances every member with the same functions.
    """

    def __init__(
        self,
        M_v: np.ndarray,
        *,
        M: np.ndarray | None = None,
        B: np.ndarray,
        eta0: float | np.ndarray,
        theta_bound: float | np.ndarray | None = None,
        learning: NoiseRobustness | FilteredLearning | None = None,
    ) -> None:
        M_v = np.asarray(M_v, dtype=float)
        shape = M_v.shape[:-2]
        members = [M_v] if not shape else list(M_v.reshape(-1, *M_v.shape[-2:]))
        for member in members:
            check_effectiveness_matrix(member)
        M = members[0] if M is None else check_effectiveness_matrix(M)
        n, l = M.shape
        if M_v.shape[-1] != l or M_v.shape[-2] < n:
            raise DesignError(f"M_v: expected n_v x {l} with n_v >= {n}, found {M_v.shape[-2]} x {M_v.shape[-1]}")
        n_v = M_v.shape[-2]
        B = np.asarray(B, dtype=float)
        for member in [B] if B.ndim == 2 else list(B):
            check_square(member, "B", n)
        eta0 = np.asarray(eta0, dtype=float)
        if not np.all(np.isfinite(eta0)) or np.any(eta0 < 0.0) or (eta0.ndim == 0 and eta0 <= 0.0):
            raise DesignError(f"eta0: learning rate must be a finite number > 0, found {eta0.tolist()!r}")
        if theta_bound is not None and not np.all(np.isfinite(theta_bound) & (np.asarray(theta_bound) > 0.0)):
            raise DesignError(f"theta_bound: must be a finite number > 0, found {np.asarray(theta_bound).tolist()!r}")
        try:
            B_inv = np.linalg.inv(B)
        except np.linalg.LinAlgError as exc:
            raise DesignError(f"B: singular input matrix {B.tolist()}") from exc
        self.eta0 = float(eta0) if eta0.ndim == 0 else eta0
        self._learns = None if eta0.ndim == 0 else eta0 > 0.0  # batch members with eta0 = 0 keep theta_hat = 0
        self.theta_bound = theta_bound
        self._pinv = np.linalg.pinv(M_v)
        self._theta = np.zeros((*shape, l, n_v))
        self._effective = np.empty((*shape, l, n_v))
        if isinstance(learning, NoiseRobustness) and learning.is_plain:
            learning = None
        self.learning = learning
        self._rule: LearningRule
        if learning is None:
            self._rule = OneStep(update_law.learning_gain(eta0, M, B_inv), theta_bound, shape, l, n_v)
        elif isinstance(learning, NoiseRobustness):
            gain = np.asarray(learning.axis_gain, dtype=float)
            if gain.shape != (n,):
                raise DesignError(f"axis_gain: expected {n} numbers, found {gain.tolist()}")
            # (..., l, n): eta0 M^T Gamma B^-1 / N^2, applied to the summed one-step prediction error.
            window_gain = update_law.learning_gain(eta0, M, gain[:, None] * B_inv) / float(learning.window_steps) ** 2
            self._rule = Windowed(window_gain, learning, theta_bound, shape, l, n, n_v)
        else:
            self._rule = Filtered(learning, M, B, theta_bound, shape, n_v)

    @property
    def desaturates(self) -> bool:
        """The controller clips ``u`` to the motor limits (see :class:`~mixers.allocation.base.Allocator`)."""
        return False

    @property
    def unallocated(self) -> np.ndarray:
        return _NOTHING

    @property
    def axis_count(self) -> int:
        return self._theta.shape[-1]

    @property
    def motor_count(self) -> int:
        return self._theta.shape[-2]

    @property
    def learning_rate(self) -> float:
        return self.eta0 if isinstance(self.eta0, float) else float(np.max(self.eta0))

    @property
    def theta_hat(self) -> np.ndarray:
        return self._theta.copy()

    def allocate(self, v_d: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Eq. (4) with ``v_d`` the virtual input v (..., n_v)."""
        np.add(self._pinv, self._theta, out=self._effective)
        if self._theta.ndim == 2:
            return self._effective.dot(v_d, out)  # np.matmul's BLAS call, half its overhead
        out[...] = np.matmul(self._effective, v_d[..., None])[..., 0]
        return out

    def adapt(self, eps: np.ndarray, v_prev: np.ndarray, normaliser: float | np.ndarray,
              where: np.ndarray | None = None) -> None:
        """One step of the learning rule from ``eps(k)`` (..., n), ``v(k)`` (..., n_v) and
        ``1 + e(k)^T P e(k)``; a batch adapts only the members in ``where`` (...) bool."""
        if self._learns is not None:
            where = self._learns if where is None else where & self._learns
        self._rule.update(self._theta, eps, v_prev, normaliser, where)

    def interrupt(self) -> None:
        """A step was not adapted (saturation, a gap): the rule forgets what would span it."""
        self._rule.restart()

    def reset(self) -> None:
        self._theta[...] = 0.0
        self._rule.restart()

    def restore(self, theta_hat: np.ndarray) -> None:
        theta_hat = np.asarray(theta_hat, dtype=float)
        if theta_hat.shape != self._theta.shape:
            raise DesignError(
                f"theta_hat: expected shape {' x '.join(map(str, self._theta.shape))}, "
                f"found {' x '.join(map(str, theta_hat.shape))}"
            )
        if not np.all(np.isfinite(theta_hat)):
            raise DesignError("theta_hat: contains non-finite values")
        self._theta[...] = theta_hat
        self._rule.restart()
