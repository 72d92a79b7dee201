"""Design tools: plant, reference model, gains, Lyapunov P and the learning-rate bound.

Equation numbers are those of Sisson, Sarioglu, Dogan and Gruenwald,
"Generalized Discrete Adaptive Control Allocation for Over-Actuated Systems".
All quantities are SI: rates in rad/s, moments in N m, time in s. Matrix norms
are spectral (2-norm), as in the paper.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .errors import DesignError

#: ``eta0: max`` in a scenario means this fraction of the bound (19), i.e. just under it.
ETA0_MAX_FRACTION = 1.0 - 1e-6
#: An explicit override admits eta0 up to this multiple of the bound and no further: enough for
#: the paper's 8.3585e5 (0.11 % above its recomputed bound), never a 10x larger envelope.
ETA0_OVERRIDE_MAX_RATIO = 1.01


def _finite_array(value: np.ndarray, name: str) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(array)):
        raise DesignError(f"{name}: contains non-finite values {array.tolist()}")
    return array


def check_square(value: np.ndarray, name: str, n: int | None = None) -> np.ndarray:
    """A finite square matrix, optionally n x n."""
    matrix = _finite_array(value, name)
    if matrix.ndim != 2 or matrix.shape[0] != matrix.shape[1]:
        raise DesignError(f"{name}: expected a square matrix, found shape {matrix.shape}")
    if n is not None and matrix.shape[0] != n:
        raise DesignError(f"{name}: expected shape {n} x {n}, found {matrix.shape[0]} x {matrix.shape[1]}")
    return matrix


def check_effectiveness_matrix(M: np.ndarray) -> np.ndarray:
    """M must be finite, n x l with n <= l, and of full row rank n."""
    matrix = _finite_array(M, "M")
    if matrix.ndim != 2:
        raise DesignError(f"M: expected a 2-D matrix, found shape {matrix.shape}")
    n, l = matrix.shape
    if n > l:
        raise DesignError(f"M: expected n <= l (more actuators than axes), found {n} x {l}")
    rank = np.linalg.matrix_rank(matrix)
    if rank < n:
        raise DesignError(f"M: not full row rank (rank {rank}, need {n}); some axis cannot be controlled")
    return matrix


def check_effectiveness(values: np.ndarray, motor_count: int, name: str = "effectiveness") -> np.ndarray:
    """Diagonal of Lambda: l entries, each in (0, 1] (the paper's degradation set)."""
    array = _finite_array(values, name).reshape(-1)
    if array.size != motor_count:
        raise DesignError(f"{name}: has {array.size} entries, the frame has {motor_count} motors")
    for i, value in enumerate(array):
        if not 0.0 < value <= 1.0:
            raise DesignError(f"{name}[{i}] (motor {i + 1}): {float(value)!r} is outside (0, 1]")
    return array


def plant_matrices(inertia_kg_m2: np.ndarray, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Discrete rate dynamics (7) of a rigid body, gyroscopic terms neglected.

    ``x(k+1) = A x(k) + B v(k)`` with ``A = I`` and ``B = dt J^-1``; for the
    paper's Table I at 10 Hz, ``B = diag(0.01, 0.01, 0.0071429)`` (eq. (20)). ``J`` is the 3 x 3
    inertia of a body, or any n x n generalised inertia (a mass for a thrust axis, for instance).

    Returns
    -------
    A, B : ndarray, shape (n, n)
    """
    if not np.isfinite(period_s) or period_s <= 0.0:
        raise DesignError(f"period_s: must be a finite number > 0, found {period_s!r}")
    inertia = check_square(inertia_kg_m2, "inertia_kg_m2")
    return np.eye(inertia.shape[0]), period_s * np.linalg.inv(inertia)


def discrete_reference_model(continuous_A: np.ndarray, period_s: float) -> np.ndarray:
    """Zero-order-hold discretisation ``A_r = expm(A_m dt)`` (gives eq. (22) at 10 Hz).

    Raises
    ------
    DesignError
        A_r is not Schur (spectral radius >= 1).
    """
    A_m = check_square(continuous_A, "reference_model.continuous_A")
    A_r = scipy.linalg.expm(A_m * period_s)
    check_schur(A_r)
    return A_r


def check_schur(A_r: np.ndarray) -> None:
    radius = float(np.max(np.abs(np.linalg.eigvals(A_r))))
    if radius >= 1.0:
        raise DesignError(f"A_r: not Schur (spectral radius {radius:.6g} >= 1); the reference model must be stable")


def feedback_gains(A: np.ndarray, B: np.ndarray, A_r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gains of the desired virtual command (9) and the reference input matrix.

    ``K1 = B^-1 (A - A_r)`` so that ``A_r = A - B K1`` (eq. (23)); ``K2`` is chosen
    for unit DC gain of the reference model, ``B_r = B K2 = I - A_r``. With the
    paper's integrator plant (A = I) this gives ``K2 = K1`` (eq. (24)).

    Returns
    -------
    K1, K2, B_r : ndarray, shape (n, n)
    """
    n = A.shape[0]
    A = check_square(A, "A", n)
    B = check_square(B, "B", n)
    A_r = check_square(A_r, "A_r", n)
    if np.linalg.matrix_rank(B) < n:
        raise DesignError(f"B: singular input matrix {B.tolist()}")
    K1 = np.linalg.solve(B, A - A_r)
    K2 = np.linalg.solve(B, np.eye(n) - A_r)
    return K1, K2, B @ K2


def lyapunov_P(A_r: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Solve ``A_r^T P A_r - P + R = 0`` for symmetric positive-definite P."""
    n = A_r.shape[0]
    R = check_square(R, "R", n)
    if not np.allclose(R, R.T, rtol=0.0, atol=1e-12 * max(1.0, np.abs(R).max())):
        raise DesignError(f"R: must be symmetric, found {R.tolist()}")
    if np.linalg.eigvalsh(R).min() <= 0.0:
        raise DesignError(f"R: must be positive definite, found {R.tolist()}")
    check_schur(A_r)
    P = scipy.linalg.solve_discrete_lyapunov(A_r.T, R)
    return 0.5 * (P + P.T)


def m_star(K1: np.ndarray, K2: np.ndarray, P: np.ndarray, r_star: float, x_r_star: float) -> float:
    """Upper bound ``m*`` on ``v_d^T v_d / (1 + e^T P e)``, eq. (29).

    Parameters
    ----------
    r_star : float
        Bound on ``||r(k)||`` (rad/s).
    x_r_star : float
        Bound on ``||x_r(k)||`` (rad/s).
    """
    k11 = np.linalg.norm(K1.T @ K1, 2)
    k12 = np.linalg.norm(K1.T @ K2, 2)
    k22 = np.linalg.norm(K2.T @ K2, 2)
    lam = float(np.linalg.eigvalsh(P).min())
    return float(
        k11 / lam
        + (k11 * x_r_star + k12 * r_star) / np.sqrt(lam)
        + k11 * x_r_star**2
        + k22 * r_star**2
        + 2.0 * x_r_star * r_star * k12
    )


def learning_rate_bound(M: np.ndarray, m_star_value: float) -> float:
    """Largest admissible learning rate, eq. (19): ``eta0 < 2 / (lambda_max(M M^T) m*)``."""
    M = check_effectiveness_matrix(M)
    return float(2.0 / (np.linalg.eigvalsh(M @ M.T).max() * m_star_value))


def check_learning_rate(eta0: float, eta0_max: float, *, override: bool = False) -> None:
    """Refuse ``eta0 >= eta0_max`` (bound (19)) unless the user explicitly overrides, and
    refuse even then beyond :data:`ETA0_OVERRIDE_MAX_RATIO` times the bound."""
    if not np.isfinite(eta0) or eta0 <= 0.0:
        raise DesignError(f"eta0: learning rate must be a finite number > 0, found {eta0!r}")
    if override and eta0 > ETA0_OVERRIDE_MAX_RATIO * eta0_max:
        raise DesignError(
            f"eta0: {eta0:.6g} is {eta0 / eta0_max:.3g} times the learning-rate bound (19) eta0_max = "
            f"{eta0_max:.6g} for this command envelope; eta0_override admits at most "
            f"{ETA0_OVERRIDE_MAX_RATIO:g} times the bound"
        )
    if eta0 >= eta0_max and not override:
        raise DesignError(
            f"eta0: {eta0:.6g} is at or above the learning-rate bound (19) eta0_max = {eta0_max:.6g} "
            f"for this command envelope; lower it, use 'max', or set eta0_override: true"
        )


#: Steps of the reference run held at once by :func:`reference_envelope` (bounds its memory for C references).
_CHUNK_STEPS = 1024


def reference_envelope(A_r: np.ndarray, B_r: np.ndarray, r: Iterable[np.ndarray],
                       x_r0: np.ndarray | None = None) -> tuple[float | np.ndarray, float | np.ndarray]:
    """``r* = max ||r(k)||`` and ``x_r* = max ||x_r(k)||`` along a reference run of (8).

    Parameters
    ----------
    r : array of shape (N, n), or any iterable of r(k) of shape (n,) or (C, n) (C references at once)
        The reference command at each step (rad/s).

    Returns
    -------
    r_star, x_r_star : float, or ndarray (C,)
        ``x_r*`` is the supremum over k = 0..N (the state after the last command included).
    """
    x_r: np.ndarray | None = None if x_r0 is None else np.asarray(x_r0, dtype=float)
    r_star: float | np.ndarray = 0.0
    x_r_star: float | np.ndarray = 0.0 if x_r is None else np.linalg.norm(x_r, axis=-1)
    commands = iter(r)
    # In chunks: the recursion steps one matrix product at a time, the norms and maxima once per chunk.
    while len(chunk := np.array([np.array(r_k, dtype=float) for r_k in itertools.islice(commands, _CHUNK_STEPS)])):
        forcing = chunk @ B_r.T
        states = np.empty_like(forcing)
        x = np.zeros(chunk.shape[1:]) if x_r is None else x_r
        for k, force in enumerate(forcing):
            x = x @ A_r.T + force
            states[k] = x
        x_r = x
        r_star = np.maximum(r_star, np.linalg.norm(chunk, axis=-1).max(axis=0))
        x_r_star = np.maximum(x_r_star, np.linalg.norm(states, axis=-1).max(axis=0))
    if np.ndim(r_star) == 0:
        return float(r_star), float(x_r_star)
    return np.asarray(r_star), np.asarray(x_r_star)


def with_envelope(design: Design, r_star: float, x_r_star: float) -> Design:
    """``design`` for another command envelope: ``m*`` (29) and the bound (19) recomputed."""
    m = m_star(design.K1, design.K2, design.P, r_star, x_r_star)
    return dataclasses.replace(design, r_star=float(r_star), x_r_star=float(x_r_star), m_star=m,
                               eta0_max=learning_rate_bound(design.M, m))


#: Terms of :func:`worst_case_envelope`'s sum at most (a slow pole at a high rate needs many: -0.1 1/s at 400 Hz
#: decays by 1e-12 only after 1.1e5 steps), and the terms computed at once.
_ENVELOPE_TERMS = 100_000
_ENVELOPE_BLOCK = 512


def worst_case_envelope(A_r: np.ndarray, B_r: np.ndarray, r_star: float) -> float:
    """``x_r*`` for *any* command with ``||r(k)|| <= r*`` starting from rest.

    ``||x_r(k)|| <= sum_j ||A_r^j B_r|| r*`` (the l1 norm of the impulse response, spectral norms),
    for live operator commands whose trajectory is not known in advance. The sum stops at the first
    term below 1e-12 of the sum so far, or after :data:`_ENVELOPE_TERMS` terms. Computed in blocks of
    :data:`_ENVELOPE_BLOCK` terms, ``A_r^(i + b) B_r = A_r^b (A_r^i B_r)``, each block's spectral norms
    in one batched SVD (a slow reference model at 400 Hz takes all 1e5 terms: 2 s one at a time).
    """
    n = A_r.shape[0]
    head = np.empty((_ENVELOPE_BLOCK, n, B_r.shape[1]))  # A_r^i B_r for i < block
    head[0] = B_r
    for i in range(1, _ENVELOPE_BLOCK):
        np.matmul(A_r, head[i - 1], out=head[i])
    block_power = np.linalg.matrix_power(A_r, _ENVELOPE_BLOCK)
    base = np.eye(n)  # A_r^(first term of the block)
    total = 0.0
    for first in range(0, _ENVELOPE_TERMS, _ENVELOPE_BLOCK):
        count = min(_ENVELOPE_BLOCK, _ENVELOPE_TERMS - first)
        terms = np.linalg.svd(base @ head[:count], compute_uv=False)[:, 0]
        sums = total + np.cumsum(terms)
        small = np.flatnonzero(terms < 1e-12 * sums)
        if small.size:
            return float(sums[small[0]]) * r_star
        total = float(sums[-1])
        base = base @ block_power
    return total * r_star


@dataclass(frozen=True, kw_only=True, slots=True)
class Design:
    """Everything the controller needs, computed once (SI units, n axes, l motors).

    Attributes
    ----------
    M : (n, l)      effectiveness, eq. (1)
    A, B : (n, n)   plant (7)
    A_r, B_r : (n, n) reference model (8)
    K1, K2 : (n, n) gains of (9)
    P, R : (n, n)   Lyapunov pair
    m_star : float  eq. (29) for the envelope (r_star, x_r_star)
    eta0_max : float bound (19)
    """

    period_s: float
    M: np.ndarray
    A: np.ndarray
    B: np.ndarray
    A_r: np.ndarray
    B_r: np.ndarray
    K1: np.ndarray
    K2: np.ndarray
    R: np.ndarray
    P: np.ndarray
    r_star: float
    x_r_star: float
    m_star: float
    eta0_max: float

    def as_dict(self) -> dict[str, object]:
        """JSON-ready summary (matrices as lists of rows)."""
        return {
            "period_s": self.period_s,
            "M": self.M.tolist(),
            "A": self.A.tolist(),
            "B": self.B.tolist(),
            "A_r": self.A_r.tolist(),
            "B_r": self.B_r.tolist(),
            "K1": self.K1.tolist(),
            "K2": self.K2.tolist(),
            "R": self.R.tolist(),
            "P": self.P.tolist(),
            "r_star": self.r_star,
            "x_r_star": self.x_r_star,
            "m_star": self.m_star,
            "eta0_max": self.eta0_max,
        }


def make_design(
    *,
    M: np.ndarray,
    inertia_kg_m2: np.ndarray,
    period_s: float,
    continuous_A: np.ndarray,
    R: np.ndarray,
    reference_r: np.ndarray | None = None,
    r_star: float | None = None,
) -> Design:
    """Build a :class:`Design`, validating every input.

    The command envelope comes either from a known reference trajectory
    ``reference_r`` (shape (N, n), rad/s; the paper's convention) or, for live
    commands, from a bound ``r_star`` with :func:`worst_case_envelope`.
    """
    M = check_effectiveness_matrix(M)
    A, B = plant_matrices(inertia_kg_m2, period_s)
    if M.shape[0] != A.shape[0]:
        raise DesignError(f"M: has {M.shape[0]} rows, the plant has {A.shape[0]} states")
    A_r = discrete_reference_model(continuous_A, period_s)
    if A_r.shape != A.shape:
        raise DesignError(f"reference_model.continuous_A: expected {A.shape[0]} x {A.shape[0]}, found {A_r.shape}")
    K1, K2, B_r = feedback_gains(A, B, A_r)
    P = lyapunov_P(A_r, R)
    if reference_r is not None:
        envelope_r, envelope_x = (float(value) for value in
                                  reference_envelope(A_r, B_r, np.asarray(reference_r, dtype=float)))
    elif r_star is not None:
        envelope_r, envelope_x = float(r_star), worst_case_envelope(A_r, B_r, float(r_star))
    else:
        raise DesignError("command envelope: give a reference trajectory or r_star")
    m = m_star(K1, K2, P, envelope_r, envelope_x)
    return Design(
        period_s=float(period_s), M=M, A=A, B=B, A_r=A_r, B_r=B_r, K1=K1, K2=K2, R=np.asarray(R, dtype=float),
        P=P, r_star=envelope_r, x_r_star=envelope_x, m_star=m, eta0_max=learning_rate_bound(M, m),
    )
