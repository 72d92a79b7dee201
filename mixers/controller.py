"""The rate controller that the offline simulator and the live service both run.

One :meth:`RateController.step` per control period k, given the measured rates
x(k) and the command r(k):

1. ``e(k) = x(k) - x_r(k)`` (11);
2. adapt ``theta_hat`` with (10) from the previous step's ``e(k-1)``, ``v_d(k-1)``
   (skipped after a saturated step, after :meth:`resync`, or when ``adapt=False``);
3. ``tau_d(k) = -K1 x(k) + K2 r(k)`` (9); the virtual input is ``v = tau_d`` (the paper)
   or ``v = [D tau_d; s T]`` (moments and thrust, :mod:`mixers.virtual_inputs`);
4. ``u(k) = (M_v^+ + theta_hat(k)) v(k)`` (4), clipped to the motor limits;
5. ``x_r(k+1) = A_r x_r(k) + B_r r(k)`` (8).

It knows nothing of clocks or sockets: time enters only through k. Steps 1-4 give ``u(k)``;
what only step k+1 needs (step 5 and keeping ``e(k)``, ``v_d(k)``) is
:meth:`RateController.settle`, which a live loop calls once its command has left and which
the next step (or anything that reads or resets the state) does first otherwise: the same
numbers either way, about 1 us of the 7 us paper step off a loop's answer time.

Building one
------------
``make_controller(design, inputs, allocator="adaptive", eta0=..., u_min=..., u_max=...)``
with ``inputs = mixers.virtual_inputs.virtual_inputs(design, frame, axes)`` and
``allocator`` any name in :data:`mixers.allocation.ALLOCATORS` (``pseudo_inverse``,
``adaptive``). The output says what ``u`` is: :attr:`ControlOutput.speeds` is
``ABOUT_HOVER`` (the paper's (20)) or ``ABSOLUTE`` squared rotor speeds; give it to
:meth:`mixers.actuation.MotorCommandMap.to_normalised` and to the plants.
"""

from __future__ import annotations

import operator
from dataclasses import dataclass

import numpy as np

from .allocation import Allocator, AllocatorRequest, build_allocator
from .allocation.noise_robust import NoiseRobustness
from .design import Design
from .errors import DesignError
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
    saturated : bool  some motor was clipped (adaptation is skipped at the next step)
    adapted : bool    theta_hat was updated in this step
    """

    u: np.ndarray
    v_d: np.ndarray
    e: np.ndarray
    x_r: np.ndarray
    speeds: SquaredSpeeds = SquaredSpeeds.ABOUT_HOVER
    saturated: bool = False
    adapted: bool = False


class RateController:
    """Model-reference rate controller with a pluggable allocator.

    Parameters
    ----------
    design : Design
    allocator : Allocator
    inputs : VirtualInputs, optional
        What is allocated; the paper's moments (:func:`mixers.virtual_inputs.moment_inputs`)
        by default.
    u_min, u_max : ndarray, shape (l,), optional
        Motor limits on ``u`` in the units ``inputs.speeds`` says
        (see :meth:`mixers.actuation.MotorCommandMap.limits`).
    """

    def __init__(
        self,
        design: Design,
        allocator: Allocator,
        *,
        inputs: VirtualInputs | None = None,
        u_min: np.ndarray | None = None,
        u_max: np.ndarray | None = None,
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
        self._u_min = None if u_min is None else np.asarray(u_min, dtype=float).copy()
        self._u_max = None if u_max is None else np.asarray(u_max, dtype=float).copy()
        self._u_min_list = [] if self._u_min is None else self._u_min.tolist()
        self._u_max_list = [] if self._u_max is None else self._u_max.tolist()
        self._K1 = design.K1
        self._K2 = design.K2
        self._A_r = design.A_r
        self._B_r = design.B_r
        self._x_r = np.zeros(n)
        self._x_r_next = np.zeros(n)
        self._e_prev = np.zeros(n)
        self._v_d_prev = np.zeros(n_v)
        self._have_prev = False
        self._prev_saturated = False
        self._work_n = np.empty(n)
        self._r = np.zeros(n)  # r(k), kept for settle()
        self._settled = True
        self.output = ControlOutput(u=np.zeros(l), v_d=np.zeros(n_v), e=np.zeros(n), x_r=np.zeros(n),
                                    speeds=inputs.speeds)
        # The moment part of v is a view: with n_v = n it is v itself (the paper's arithmetic, unchanged).
        self._tau_d = self.output.v_d[:n]
        self._moment_scale = None if np.all(inputs.moment_scale == 1.0) else inputs.moment_scale.copy()
        if n_v > n:
            self.output.v_d[n] = inputs.thrust_scale_per_N * inputs.thrust_N

    @property
    def x_r(self) -> np.ndarray:
        """Reference-model state for the *next* step, x_r(k+1); a copy."""
        self.settle()
        return self._x_r.copy()

    @property
    def theta_hat(self) -> np.ndarray:
        return self.allocator.theta_hat

    def step(self, x: np.ndarray, r: np.ndarray, *, adapt: bool = True) -> ControlOutput:
        """Advance one control period. ``x`` and ``r`` have shape (n,), rad/s."""
        self.settle()
        out = self.output
        out.x_r[...] = self._x_r  # slice assignment: np.copyto without its dispatch (0.08 vs 0.29 us)
        np.subtract(x, self._x_r, out=out.e)
        out.adapted = adapt and self._have_prev and not self._prev_saturated
        if out.adapted:
            self.allocator.adapt(self._e_prev, out.e, self._v_d_prev)
        # ndarray.dot: the same BLAS call as np.matmul (bit for bit), at half the call overhead.
        self._K2.dot(r, self._tau_d)
        self._tau_d -= self._K1.dot(x, self._work_n)
        if self._moment_scale is not None:
            self._tau_d *= self._moment_scale
        self.allocator.allocate(out.v_d, out.u)
        out.saturated = False
        if self._u_min is not None and self._u_max is not None:
            # Compare first, clip only when needed: the same u as np.clip, a third cheaper per step.
            # l floats compared in Python cost a third of two numpy comparisons and reductions.
            u = out.u.tolist()
            out.saturated = any(map(operator.lt, u, self._u_min_list)) or any(map(operator.gt, u, self._u_max_list))
            if out.saturated:
                np.minimum(np.maximum(out.u, self._u_min, out=out.u), self._u_max, out=out.u)
        self._r[...] = r
        self._settled = False
        return out

    def settle(self) -> None:
        """What step k leaves for step k+1: keep ``e(k)``, ``v_d(k)`` and whether ``u(k)`` was
        clipped, and advance the reference model (8). Idempotent; see the module docstring."""
        if self._settled:
            return
        out = self.output
        self._e_prev[...] = out.e
        self._v_d_prev[...] = out.v_d
        self._have_prev = True
        self._prev_saturated = out.saturated
        self._A_r.dot(self._x_r, self._x_r_next)
        self._x_r_next += self._B_r.dot(self._r, self._work_n)
        self._x_r, self._x_r_next = self._x_r_next, self._x_r
        self._settled = True

    def resync(self, x: np.ndarray) -> None:
        """Restart tracking from the measured state after a gap (x_r = x, no adaptation
        across the gap); ``theta_hat`` is kept, so a resume causes no jump in it."""
        self.settle()
        self._x_r[...] = x
        self._have_prev = False

    def reset(self) -> None:
        """Back to k = 0: x_r = 0 and theta_hat = 0."""
        self._settled = True  # nothing of the last step is kept
        self._x_r[...] = 0.0
        self._have_prev = False
        self._prev_saturated = False
        self.allocator.reset()


def make_controller(
    design: Design,
    inputs: VirtualInputs | None = None,
    *,
    allocator: str = "adaptive",
    eta0: float | None = None,
    eta0_override: bool = False,
    theta_bound: float | None = None,
    robustness: NoiseRobustness | None = None,
    u_min: np.ndarray | None = None,
    u_max: np.ndarray | None = None,
) -> RateController:
    """A controller with the allocator registered as ``allocator`` (:data:`mixers.allocation.ALLOCATORS`).

    ``inputs`` chooses moments (the paper, the default) or moments and thrust; an adaptive
    allocator checks ``eta0`` against ``inputs.eta0_max`` (bound (19) or (19')), a static one
    ignores it. ``robustness`` selects the noise-robust update law (window, axis gains, leak,
    :mod:`mixers.allocation.noise_robust`); None or plain is the one-step law (10).
    """
    inputs = moment_inputs(design) if inputs is None else inputs
    request = AllocatorRequest(design=design, inputs=inputs, eta0=eta0, eta0_override=eta0_override,
                               theta_bound=theta_bound, robustness=robustness)
    return RateController(design, build_allocator(allocator, request), inputs=inputs, u_min=u_min, u_max=u_max)
