"""What the allocator allocates: moments only (the paper) or moments and collective thrust.

A scenario chooses with ``allocation: {axes: moments}`` (default) or
``allocation: {axes: moments_and_thrust}``; :func:`virtual_inputs` turns that choice and a
:class:`~mixers.design.Design` into a :class:`VirtualInputs`, the pure description every
allocator, the controller, the command mapping and the health estimate share.

``moments`` (the paper, eqs. (1)-(4))
    ``v = tau_d`` (3, N m), ``M_v = M`` (3 x l), ``u`` squared rotor speeds *about hover*
    ((rad/s)^2), ``theta_hat`` l x 3, bound (19) with ``m*`` of (29). Every number is the
    paper's.

``moments_and_thrust``
    ``v = [D tau_d; s T]`` (4), ``M_v = M_T = [D M; s k^T]`` (4 x l, ``k`` the thrust per
    squared rotor speed, N/(rad/s)^2), ``u`` *absolute* squared rotor speeds, ``theta_hat``
    l x 4. ``T`` is the collective thrust command (N; hover trim ``m g`` until a thrust command
    is given), ``D = diag(max_j ||M_j|| / ||M_i||)`` scales the moment rows to one length
    and ``s`` (1/N) scales the thrust.

Derivation (details and the proof step in ``docs/thrust_allocation.md``)
-------------------------------------------------------------------------
With ``Mbar = D M`` and ``Bbar = B D^-1`` (the same plant, ``Bbar Mbar = B M``) the rate
error obeys ``e(k+1) = A_r e(k) + Bbar Mbar Lambda theta_tilde(k) v(k)`` with
``theta_tilde = theta_hat - theta*`` for any ``theta*`` with
``Mbar Lambda (M_T^+ + theta*) = [I_3 0]`` (moments as commanded, whatever the thrust); it
exists because ``Mbar Lambda`` has full row rank, and its thrust column cancels the moment
``M (Lambda - I) w_h^2`` a degraded rotor's lost hover thrust puts on the body. The update
law (10) keeps its form with ``v`` as regressor and ``Mbar^T Bbar^-1`` as gain, and the proof
of (18) goes through unchanged except for the one bound where the regressor enters,
``v^T v / (1 + e^T P e) <= m*``. With ``|T| <= T*``, ``v^T v = (D tau_d)^T (D tau_d) + s^2 T^2``
and (27)-(29) with ``D K1``, ``D K2`` (giving ``m*_D``) yield::

    m*_T = m*_D + s^2 T*^2,        eta0 < 2 / (lambda_max(Mbar Mbar^T) m*_T)        (19')

``Mbar`` is the 3 x l moment matrix: only the moments reach the rates. The thrust scale is
chosen so that the thrust entry of the regressor weighs as much in the bound as the moments
may::

    s = sqrt(m*_D) / T*   =>   s T* = sqrt(m*_D),   m*_T = 2 m*_D

so the learning rate loses a factor of two (not the factor ``(m* + T*^2) / m*``, about 1e7
for a 1.5 kg vehicle, that an unscaled thrust in newtons would cost), and the normalised gain
along the thrust column at hover reaches at most 1 (dead-beat) at the bound. ``D`` lets yaw
(moment arm ``k_d``, some 90 times weaker than roll in ``M M^T``) learn as fast as roll.

Public API
----------
:func:`virtual_inputs` (scenario choice -> :class:`VirtualInputs`),
:func:`thrust_inputs` (the generalised design for a design and frame: ``M_T``, ``D``, ``s``,
``m*_T``, ``eta0_max_T``), :func:`moment_inputs` (the paper's), :func:`auto_learning_rate`
(``eta0: auto``). What an allocator output
``u`` is measured from is :class:`mixers.actuation.SquaredSpeeds`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .actuation import SquaredSpeeds
from .design import ETA0_MAX_FRACTION, Design, learning_rate_bound, m_star
from .errors import DesignError
from .geometry import GRAVITY_M_S2, Frame, thrust_vector

AXES_CHOICES = ("moments", "moments_and_thrust")

__all__ = ["AXES_CHOICES", "SquaredSpeeds", "VirtualInputs", "auto_learning_rate", "moment_inputs", "thrust_inputs",
           "virtual_inputs"]


@dataclass(frozen=True, kw_only=True, slots=True)
class VirtualInputs:
    """The allocated virtual input (in scaled coordinates) and its learning-rate bound.

    Attributes
    ----------
    axes : str                  ``moments`` or ``moments_and_thrust``
    moment_scale : (n,)         D, the scale of each moment entry of v (1 for ``moments``)
    thrust_scale_per_N : float  s (1/N); 0 for ``moments``
    M_v : (n_v, l)              virtual effectiveness: M (n_v = 3) or M_T = [D M; s k^T] (n_v = 4)
    M : (n, l)                  moment rows of M_v (D M): the gain ``M^T B^-1`` of the law (10)
    B : (n, n)                  plant input matrix in the same coordinates, ``B D^-1``
    speeds : SquaredSpeeds      what ``u`` is measured from
    thrust_N : float            collective thrust command T (N) put in ``v``; 0 for ``moments``
    thrust_star_N : float       T*, bound on |T| used in m*_T (N); 0 for ``moments``
    m_star_moments : float      bound on ``(D tau_d)^T (D tau_d) / (1 + e^T P e)``: m* (29) with D K1, D K2
    m_star : float              m* (29), or m*_T = m*_D + s^2 T*^2 (29')
    eta0_max : float            bound (19), or (19') with m*_T
    """

    axes: str
    moment_scale: np.ndarray
    thrust_scale_per_N: float
    M_v: np.ndarray
    M: np.ndarray
    B: np.ndarray
    speeds: SquaredSpeeds
    thrust_N: float
    thrust_star_N: float
    m_star_moments: float
    m_star: float
    eta0_max: float

    @property
    def axis_count(self) -> int:
        """n_v, the number of virtual inputs."""
        return int(self.M_v.shape[0])

    def as_dict(self) -> dict[str, object]:
        """JSON-ready (``design --json``): ``M_T``, the scales and the generalised bound."""
        return {
            "M_T": self.M_v.tolist(),
            "moment_scale": self.moment_scale.tolist(),
            "thrust_scale_per_N": self.thrust_scale_per_N,
            "thrust_N": self.thrust_N,
            "thrust_star_N": self.thrust_star_N,
            "m_star_T": self.m_star,
            "eta0_max_T": self.eta0_max,
        }


def moment_inputs(design: Design) -> VirtualInputs:
    """The paper's form: ``v = tau_d``, ``M_v = M``, bound (19) exactly as ``design`` has it."""
    return VirtualInputs(
        axes="moments", moment_scale=np.ones(design.M.shape[0]), thrust_scale_per_N=0.0, M_v=design.M, M=design.M,
        B=design.B, speeds=SquaredSpeeds.ABOUT_HOVER, thrust_N=0.0, thrust_star_N=0.0,
        m_star_moments=design.m_star, m_star=design.m_star, eta0_max=design.eta0_max,
    )


def thrust_inputs(design: Design, frame: Frame, *, thrust_N: float | None = None,
                  thrust_star_N: float | None = None) -> VirtualInputs:
    """The generalised design for ``moments_and_thrust`` (pure).

    Parameters
    ----------
    design : Design
        The rate design (M, B, A_r, P, K1, K2, the envelope r*, x_r*) for the frame and rate.
    frame : Frame
        Gives ``k`` (thrust per squared rotor speed) and, for the defaults, ``m g``.
    thrust_N : float, optional
        Collective thrust command T (N); hover trim ``m g`` by default.
    thrust_star_N : float, optional
        Bound T* on |T| over the run (N); T by default (a constant command).

    Returns
    -------
    VirtualInputs
        ``D_i = max_j ||M_j|| / ||M_i||`` (rows of M), ``M_T = [D M; s k^T]`` (4 x l),
        ``m*_D`` = (29) with ``D K1``, ``D K2``; ``s = sqrt(m*_D) / T*`` (1/N);
        ``m*_T = m*_D + s^2 T*^2 = 2 m*_D``; ``eta0_max_T = 2 / (lambda_max(D M M^T D) m*_T)``.
    """
    if thrust_N is None:
        if frame.mass_kg is None:
            raise DesignError(f"frame '{frame.name}': mass_kg is needed for the hover thrust of moments_and_thrust")
        thrust_N = frame.mass_kg * GRAVITY_M_S2
    if not (math.isfinite(thrust_N) and thrust_N > 0.0):
        raise DesignError(f"thrust_N: must be a finite number > 0, found {thrust_N!r}")
    thrust_star_N = thrust_N if thrust_star_N is None else thrust_star_N
    if not (math.isfinite(thrust_star_N) and thrust_star_N >= thrust_N):
        raise DesignError(f"thrust_star_N: must be finite and >= thrust_N = {thrust_N!r}, found {thrust_star_N!r}")
    row_norms = np.linalg.norm(design.M, axis=1)
    D = row_norms.max() / row_norms
    M_scaled = D[:, None] * design.M
    m_star_moments = m_star(D[:, None] * design.K1, D[:, None] * design.K2, design.P, design.r_star,
                            design.x_r_star)
    scale = math.sqrt(m_star_moments) / thrust_star_N
    m_star_T = m_star_moments + (scale * thrust_star_N) ** 2
    return VirtualInputs(
        axes="moments_and_thrust", moment_scale=D, thrust_scale_per_N=scale,
        M_v=np.vstack([M_scaled, scale * thrust_vector(frame)]), M=M_scaled, B=design.B / D[None, :],
        speeds=SquaredSpeeds.ABSOLUTE, thrust_N=float(thrust_N), thrust_star_N=float(thrust_star_N),
        m_star_moments=m_star_moments, m_star=m_star_T, eta0_max=learning_rate_bound(M_scaled, m_star_T),
    )


def virtual_inputs(design: Design, frame: Frame, axes: str) -> VirtualInputs:
    """The :class:`VirtualInputs` a scenario's ``allocation.axes`` names."""
    if axes == "moments":
        return moment_inputs(design)
    if axes == "moments_and_thrust":
        return thrust_inputs(design, frame)
    raise DesignError(f"allocation.axes: expected one of {', '.join(AXES_CHOICES)}, found {axes!r}")


def auto_learning_rate(inputs: VirtualInputs) -> float:
    """``eta0: auto``: the largest rate at which no block of the regressor takes more than a
    dead-beat step.

    Along a direction of ``theta_tilde`` the law (10) multiplies the error by ``1 - g`` per step,
    ``g = eta0 lambda(M M^T) v_b^T v_b / (1 + e^T P e)`` for the block ``v_b`` of v that excites it
    (the moments, or the thrust). ``g = 1`` is dead-beat under the one-step model; the bound (19)
    admits up to ``g = 2`` summed over the blocks, where ``|1 - g| = 1`` leaves no damping, and
    motor lag (outside the one-step model) turns that edge into a sustained oscillation. So::

        eta0_auto = min(eta0_max (1 - 1e-6), 1 / (lambda_max(M M^T) max(m*_D, s^2 T*^2)))

    For ``moments_and_thrust`` (``s^2 T*^2 = m*_D``) this is just under (19'); for the paper's
    ``moments`` it is half of (19). Motor lag ``T_m`` spreads a step's effect over the next
    ``T_m / dt`` steps; for a first-order lag the scalar loop stays stable up to
    ``g_lag(dt / T_m) >= 2`` (``docs/thrust_allocation.md``), so ``g <= 1`` keeps a gain margin of at
    least 2 at every rate and time constant, and needs no tuning per vehicle.
    """
    lam = float(np.linalg.eigvalsh(inputs.M @ inputs.M.T).max())
    block = max(inputs.m_star_moments, (inputs.thrust_scale_per_N * inputs.thrust_star_N) ** 2)
    return min(ETA0_MAX_FRACTION * inputs.eta0_max, 1.0 / (lam * block))
