"""The rate controller that the offline simulator and the live service both run.

One :meth:`RateController.step` per control period k, given the measured rates
x(k) and the command r(k):

1. the feedback law's desired moment ``tau_d(k)`` and tracking error ``e(k)``: for the paper's
   reference model (:mod:`mixers.feedback.reference_model`) ``e(k) = x(k) - x_r(k)`` (11) and
   ``tau_d(k) = -K1 x(k) + K2 r(k)`` (9); any law of :data:`mixers.feedback.FEEDBACK_LAWS` otherwise;
2. adapt ``theta_hat`` with (10) from the one-step prediction error of the previous step,
   ``eps(k-1) = x(k) - A x(k-1) - B tau_d(k-1)``, and ``v_d(k-1)`` (skipped after a saturated step,
   after :meth:`resync`, or when ``adapt=False``);
3. the virtual input is ``v = tau_d`` (the paper) or ``v = [D tau_d; s T]`` (moments and thrust,
   :mod:`mixers.virtual_inputs`; ``T`` the step's collective thrust command, hover trim by default);
4. ``u(k) = (M_v^+ + theta_hat(k)) v(k)`` (4), clipped to the motor limits; what the clipping cut,
   as a moment, goes back to the feedback law (integrator anti-windup);
5. the feedback law settles (the reference model: ``x_r(k+1) = A_r x_r(k) + B_r r(k)`` (8)).

It knows nothing of clocks or sockets: time enters only through k. Steps 1-4 give ``u(k)``;
what only step k+1 needs (step 5 and keeping ``e(k)``, ``v_d(k)``) is
:meth:`RateController.settle`, which a live loop calls once its command has left and which
the next step (or anything that reads or resets the state) does first otherwise: the same
numbers either way, about 1 us of the 7 us paper step off a loop's answer time.

The same class advances a batch of C vehicles (``shape=(C,)``, :mod:`mixers.batch`): every law it
calls works on arrays with a leading member axis, so campaigns run exactly this code.

Building one
------------
``make_controller(design, inputs, allocator="adaptive", eta0=..., u_min=..., u_max=...)``
with ``inputs = mixers.virtual_inputs.virtual_inputs(design, frame, axes)``,
``allocator`` any name in :data:`mixers.allocation.ALLOCATORS` (``pseudo_inverse``,
``adaptive``) and optionally ``feedback`` (a :class:`mixers.feedback.base.FeedbackLaw`). The output
says what ``u`` is: :attr:`ControlOutput.speeds` is
``ABOUT_HOVER`` (the paper's (20)) or ``ABSOLUTE`` squared rotor speeds; give it to
:meth:`mixers.actuation.MotorCommandMap.to_normalised` and to the plants.
"""

from __future__ import annotations

import operator
from dataclasses import dataclass
from typing import cast

import numpy as np

from .allocation import Allocator, AllocatorRequest, build_allocator, update_law
from .allocation.base import InstrumentedAllocator
from .allocation.learning import FilteredLearning
from .allocation.noise_robust import NoiseRobustness
from .design import Design
from .errors import DesignError
from .feedback.base import FeedbackLaw
from .feedback.reference_model import ReferenceModelFeedback
from .geometry import Frame
from .linalg import matvec
from .virtual_inputs import SquaredSpeeds, VirtualInputs, moment_inputs


@dataclass(slots=True)
class ControlOutput:
    """Result of one step. The arrays are the controller's own buffers, overwritten by
    the next step: copy what you keep.

    Attributes
    ----------
    u : (l,)      actuator command, squared rotor speeds (rad/s)^2 measured as ``speeds`` says,
                  after clipping
    v_d : (n_v,)  virtual input v: tau_d (N m); D tau_d, then s T (moments_and_thrust)
    e : (n,)      tracking error x(k) - x_r(k), rad/s
    x_r : (n,)    reference-model state x_r(k), rad/s
    speeds : SquaredSpeeds  ``u`` about hover trim (the paper) or absolute
    saturated : bool  some motor was clipped (adaptation is skipped at the next step); a batch: (C,) bool
    adapted : bool    theta_hat was updated in this step (a batch: in some member)
    """

    u: np.ndarray
    v_d: np.ndarray
    e: np.ndarray
    x_r: np.ndarray
    speeds: SquaredSpeeds = SquaredSpeeds.ABOUT_HOVER
    saturated: bool | np.ndarray = False
    adapted: bool = False


class RateController:
    """A rate controller: a feedback law (what moment), an allocator (which motors), motor limits.

    Parameters
    ----------
    design : Design
        Rate design: ``M``, ``B``, ``P`` (the normaliser of (10)) and, for the default feedback,
        the reference model.
    allocator : Allocator
    feedback : FeedbackLaw, optional
        The paper's reference model (:class:`mixers.feedback.reference_model.ReferenceModelFeedback`)
        by default; any law of :data:`mixers.feedback.FEEDBACK_LAWS`.
    inputs : VirtualInputs, optional
        What is allocated; the paper's moments (:func:`mixers.virtual_inputs.moment_inputs`)
        by default.
    u_min, u_max : ndarray, shape (l,), optional
        Motor limits on ``u`` in the units ``inputs.speeds`` says
        (see :meth:`mixers.actuation.MotorCommandMap.limits`).
    shape : tuple of int
        Leading member axes: ``()`` for one vehicle, ``(C,)`` for a batch (:mod:`mixers.batch`), whose
        feedback and allocator are built for the same shape; every array then has that leading axis.
    thrust_scale_per_N : float or ndarray, optional
        The thrust scale s of ``moments_and_thrust`` (1/N), per member for a batch; ``inputs``' by default.
    """

    def __init__(
        self,
        design: Design,
        allocator: Allocator,
        *,
        feedback: FeedbackLaw | None = None,
        inputs: VirtualInputs | None = None,
        u_min: np.ndarray | None = None,
        u_max: np.ndarray | None = None,
        shape: tuple[int, ...] = (),
        thrust_scale_per_N: float | np.ndarray | None = None,
    ) -> None:
        inputs = moment_inputs(design) if inputs is None else inputs
        n, l = design.M.shape
        n_v = inputs.axis_count
        if (allocator.axis_count, allocator.motor_count) != (n_v, l):
            raise DesignError(
                f"allocator: built for {allocator.axis_count} x {allocator.motor_count}, the design is {n_v} x {l}"
            )
        self.design = design
        self.inputs = inputs
        self.allocator = allocator
        self.feedback: FeedbackLaw = ReferenceModelFeedback(design, shape) if feedback is None else feedback
        self._shape = shape
        self._u_min = None if u_min is None else np.asarray(u_min, dtype=float).copy()
        self._u_max = None if u_max is None else np.asarray(u_max, dtype=float).copy()
        self._u_min_list = [] if self._u_min is None else self._u_min.tolist()
        self._u_max_list = [] if self._u_max is None else self._u_max.tolist()
        self._P = design.P
        self._e_prev = np.zeros((*shape, n))
        self._desired_prev = np.zeros((*shape, n))
        self._v_d_prev = np.zeros((*shape, n_v))
        self._z = np.zeros((*shape, n_v))
        self._B_inv = np.linalg.inv(design.B)
        self._eps = np.zeros((*shape, n))
        self._have_prev = False
        self._prev_saturated: bool | np.ndarray = False if not shape else np.zeros(shape, dtype=bool)
        self._settled = True
        self.output = ControlOutput(u=np.zeros((*shape, l)), v_d=np.zeros((*shape, n_v)), e=np.zeros((*shape, n)),
                                    x_r=np.zeros((*shape, n)), speeds=inputs.speeds)
        self.output.saturated = False if not shape else np.zeros(shape, dtype=bool)
        self._u_wanted = np.zeros((*shape, l))
        self._unallocated = np.zeros((*shape, n))
        self._moment_scale = None if np.all(inputs.moment_scale == 1.0) else inputs.moment_scale.copy()
        # The feedback writes tau_d into the moment part of v; with a scale D, into its own buffer first.
        self._tau_d = self.output.v_d[..., :n] if self._moment_scale is None else np.zeros((*shape, n))
        self._M_v = inputs.M_v
        self._thrust_scale = inputs.thrust_scale_per_N if thrust_scale_per_N is None else thrust_scale_per_N
        if n_v > n:
            self.output.v_d[..., n] = self._thrust_scale * inputs.thrust_N

    @property
    def x_r(self) -> np.ndarray:
        """Reference-model state for the *next* step, x_r(k+1) (the default feedback's); a copy."""
        self.settle()
        return self.feedback.x_r  # type: ignore[attr-defined]

    @property
    def theta_hat(self) -> np.ndarray:
        return self.allocator.theta_hat

    def step(self, x: np.ndarray, r: np.ndarray, *, adapt: bool = True,
             thrust_N: float | None = None) -> ControlOutput:
        """Advance one control period. ``x`` and ``r`` have shape (..., n), rad/s; ``thrust_N`` is the
        collective thrust command of ``moments_and_thrust`` (N; the inputs' hover trim when None)."""
        self.settle()
        out = self.output
        feedback = self.feedback
        tau_d = feedback.step(x, r, self._tau_d)
        out.x_r[...] = feedback.desired  # slice assignment: np.copyto without its dispatch (0.08 vs 0.29 us)
        out.e[...] = feedback.error
        self._learn(adapt)
        if self._moment_scale is not None:
            np.multiply(tau_d, self._moment_scale, out=out.v_d[..., : tau_d.shape[-1]])
        if thrust_N is not None:
            out.v_d[..., -1] = self._thrust_scale * thrust_N
        self.allocator.allocate(out.v_d, out.u)
        self._clip(out)
        feedback.observe(self._unallocated)
        self._settled = False
        return out

    def _learn(self, adapt: bool) -> None:
        """Step 2 of the module docstring: (10) from the last two steps, unless skipped."""
        out = self.output
        where: np.ndarray | None = None
        if not self._shape:
            out.adapted = adapt and self._have_prev and not self._prev_saturated
            if not out.adapted:
                if self._have_prev:
                    self.allocator.interrupt()
                return
        else:
            where = np.logical_not(self._prev_saturated) if adapt and self._have_prev else None
            if where is not None and not np.all(where):
                self.allocator.interrupt(np.logical_not(where))
            out.adapted = where is not None and bool(np.any(where))
            if not out.adapted:
                return
        eps = self.feedback.prediction_error(self._eps)
        normaliser = update_law.normaliser(self._P, self._e_prev)
        allocator = self.allocator
        # getattr, not isinstance: a runtime Protocol check costs 30 us a step (0.3 us this way; timeit).
        if getattr(allocator, "instrumented", False):
            cast(InstrumentedAllocator, allocator).adapt_with_instrument(eps, self._v_d_prev, self._instrument(),
                                                                         normaliser, where=where)
        else:
            allocator.adapt(eps, self._v_d_prev, normaliser, where=where)

    def _instrument(self) -> np.ndarray:
        """``[D B^-1 (x_d(k) - x_d(k-1)); s T]``: the virtual input of step k-1 that the desired response
        alone asked for (no measured rate in it), for an instrumented learning rule."""
        z = self._z
        n = self._desired_prev.shape[-1]
        matvec(self._B_inv, self.feedback.desired - self._desired_prev, z[..., :n])
        if self._moment_scale is not None:
            z[..., :n] *= self._moment_scale
        z[..., n:] = self._v_d_prev[..., n:]
        return z

    def _clip(self, out: ControlOutput) -> None:
        """Clip ``u`` to the motor limits; what was cut, as a moment, goes to :attr:`_unallocated`
        (a desaturating allocator says itself what it could not give)."""
        if self.allocator.desaturates:
            unallocated = self.allocator.unallocated
            out.saturated = bool(np.any(unallocated != 0.0)) if not self._shape else np.any(unallocated != 0.0, axis=-1)
            np.divide(unallocated, 1.0 if self._moment_scale is None else self._moment_scale, out=self._unallocated)
            return
        if self._u_min is None or self._u_max is None:
            return
        if not self._shape:
            # Compare first, clip only when needed: the same u as np.clip, a third cheaper per step.
            # l floats compared in Python cost a third of two numpy comparisons and reductions.
            u = out.u.tolist()
            out.saturated = any(map(operator.lt, u, self._u_min_list)) or any(map(operator.gt, u, self._u_max_list))
            if not out.saturated:
                if self._prev_saturated:
                    self._unallocated[...] = 0.0
                return
            self._u_wanted[...] = out.u
            np.minimum(np.maximum(out.u, self._u_min, out=out.u), self._u_max, out=out.u)
        else:
            self._u_wanted[...] = out.u
            np.minimum(np.maximum(out.u, self._u_min, out=out.u), self._u_max, out=out.u)
            out.saturated = np.any(out.u != self._u_wanted, axis=-1)
        n = self._unallocated.shape[-1]
        matvec(self._M_v[..., :n, :], self._u_wanted - out.u, self._unallocated)
        if self._moment_scale is not None:
            self._unallocated /= self._moment_scale

    def settle(self) -> None:
        """What step k leaves for step k+1: keep ``e(k)``, ``v_d(k)`` and whether ``u(k)`` was
        clipped, and settle the feedback (the reference model (8)). Idempotent; see the module docstring."""
        if self._settled:
            return
        out = self.output
        self._e_prev[...] = out.e
        self._desired_prev[...] = self.feedback.desired
        self._v_d_prev[...] = out.v_d
        self._have_prev = True
        self._prev_saturated = np.copy(out.saturated) if self._shape else out.saturated
        self.feedback.settle()
        self._settled = True

    def resync(self, x: np.ndarray) -> None:
        """Restart tracking from the measured state after a gap (x_r = x, no adaptation
        across the gap); ``theta_hat`` is kept, so a resume causes no jump in it."""
        self.settle()
        self.feedback.resync(x)
        self._have_prev = False
        self.allocator.interrupt()

    def reset(self) -> None:
        """Back to k = 0: x_r = 0 and theta_hat = 0."""
        self._settled = True  # nothing of the last step is kept
        self.feedback.reset()
        self._have_prev = False
        self._prev_saturated = False if not self._shape else np.zeros(self._shape, dtype=bool)
        self._unallocated[...] = 0.0
        self.allocator.reset()


def make_controller(
    design: Design,
    inputs: VirtualInputs | None = None,
    *,
    allocator: str = "adaptive",
    eta0: float | None = None,
    eta0_override: bool = False,
    theta_bound: float | None = None,
    learning: NoiseRobustness | FilteredLearning | None = None,
    u_min: np.ndarray | None = None,
    u_max: np.ndarray | None = None,
    feedback: FeedbackLaw | None = None,
    frame: Frame | None = None,
    desaturate: bool = False,
) -> RateController:
    """A controller with the allocator registered as ``allocator`` (:data:`mixers.allocation.ALLOCATORS`)
    behind ``feedback`` (the paper's reference model by default).

    ``inputs`` chooses moments (the paper, the default) or moments and thrust; an adaptive
    allocator checks ``eta0`` against ``inputs.eta0_max`` (bound (19) or (19')), a static one
    ignores it. ``learning`` selects the learning rule (:mod:`mixers.allocation.learning`: windowed or
    filtered); None or a plain NoiseRobustness is the one-step law (10).
    """
    inputs = moment_inputs(design) if inputs is None else inputs
    request = AllocatorRequest(design=design, inputs=inputs, frame=frame, u_min=u_min, u_max=u_max,
                               desaturate=desaturate, eta0=eta0, eta0_override=eta0_override,
                               theta_bound=theta_bound, learning=learning)
    return RateController(design, build_allocator(allocator, request), feedback=feedback, inputs=inputs,
                          u_min=u_min, u_max=u_max)
