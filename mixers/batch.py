"""Many scenarios that share a frame and a rate, advanced together as arrays.

A batch of C scenarios runs the same loop as :func:`companion.simulation.simulate`
(the reference), one control step for all members at once:

1. ``e(k) = x(k) - x_r(k)`` (11);
2. update law (10) for members that adapt and did not saturate at k - 1;
3. ``tau_d(k) = K2 r(k) - K1 x(k)`` (9); the virtual input is ``v = tau_d`` (``moments``,
   the paper) or ``v = [D tau_d; s T]`` (``moments_and_thrust``, :mod:`mixers.virtual_inputs`);
4. ``u(k) = (M_v^+ + theta_hat(k)) v(k)`` (4), clipped to the motor limits (squared speeds
   about hover, or absolute in the thrust form);
5. ``x_r(k+1) = A_r x_r(k) + B_r r(k)`` (8);
6. the plant advances: the linear model ``x(k+1) = A x(k) + B M Lambda u(k)`` (7), (20),
   or the rigid body with motor lag of :mod:`mixers.plants.rigid_body`, member by member
   the same floating-point operations in the same order as the single-scenario classes.

Members differ in their reference amplitude and frequency, degradation, faults,
learning rate and allocator (adaptive or pseudo-inverse: the pseudo-inverse is the
adaptive form with no update); everything in :func:`group_key` (frame, model, allocation
form, rate, ...) is shared. Each member's virtual inputs and bound (19) / (19') follow its
own reference envelope, through the functions the single run uses.
Agreement with the single runs is to rounding (a few ulp per step from the order of
the sums inside small matrix products), which tests hold to 1e-12.

Pure numpy: no I/O, no clocks, no global random state.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .actuation import SquaredSpeeds
from .allocation.noise_robust import NoiseRobustness
from .design import Design, check_learning_rate, learning_rate_bound, m_star, make_design
from .errors import DesignError
from .estimation import estimate_effectiveness
from .geometry import effectiveness_matrix, hover_speed_squared, thrust_vector
from .plants.rigid_body import stage_basis
from .references import ConstantReference, SineReference, SquareReference
from .scenario import AXES, Scenario
from .virtual_inputs import VirtualInputs

#: Allocators (registry names, :data:`mixers.allocation.ALLOCATORS`) that have a batch form here.
BATCH_ALLOCATORS = ("adaptive", "pseudo_inverse")
#: Steps of gyro noise drawn per generator call (memory: C x block x 3 floats).
_NOISE_BLOCK_STEPS = 256


def group_key(scenario: Scenario) -> tuple:
    """What members of one batch must share (hashable)."""
    sim = scenario.simulation
    return (
        scenario.vehicle, scenario.frame.name, scenario.model, scenario.allocation.axes, scenario.rate_hz,
        scenario.duration_s,
        scenario.continuous_A.tobytes(), scenario.adaptation.R.tobytes(), scenario.adaptation.theta_bound,
        type(scenario.reference).__name__, sim.physics_rate_hz, sim.gyro_noise_rad_s, sim.gyro_bias_rad_s.tobytes(),
        sim.accel_noise_m_s2, _robustness_key(scenario.noise_robustness()),
    )


def _robustness_key(robustness: NoiseRobustness) -> tuple:
    return robustness.window_steps, np.asarray(robustness.axis_gain, dtype=float).tobytes(), robustness.leak_per_update


@dataclass(frozen=True, kw_only=True, slots=True)
class BatchReference:
    """r(t) for C members of one reference type (rad/s).

    ``kind`` is ``constant`` (``amplitude`` holds the value), ``sine``
    (``r = A sin(2 pi f t + phi)``) or ``square`` (``+A`` while ``floor(2 f t)`` is even).
    Arrays have shape (C, 3).
    """

    kind: str
    amplitude_rad_s: np.ndarray
    frequency_hz: np.ndarray
    phase_rad: np.ndarray

    @classmethod
    def from_scenarios(cls, scenarios: Sequence[Scenario]) -> BatchReference:
        first = scenarios[0].reference
        zeros = np.zeros((len(scenarios), AXES))
        if isinstance(first, ConstantReference):
            return cls(kind="constant", amplitude_rad_s=np.array([s.reference.value_rad_s for s in scenarios]),  # type: ignore[attr-defined]
                       frequency_hz=zeros, phase_rad=zeros)
        amplitude = np.array([s.reference.amplitude_rad_s for s in scenarios])  # type: ignore[attr-defined]
        frequency = np.array([s.reference.frequency_hz for s in scenarios])  # type: ignore[attr-defined]
        if isinstance(first, SineReference):
            return cls(kind="sine", amplitude_rad_s=amplitude, frequency_hz=frequency,
                       phase_rad=np.array([s.reference.phase_rad for s in scenarios]))  # type: ignore[attr-defined]
        if isinstance(first, SquareReference):
            return cls(kind="square", amplitude_rad_s=amplitude, frequency_hz=frequency, phase_rad=zeros)
        raise DesignError(f"reference: no batch form for {type(first).__name__}")

    def value_at(self, t_s: float) -> np.ndarray:
        """r(t_s), shape (C, 3); the operations of :mod:`mixers.references`, element by element."""
        if self.kind == "constant":
            return self.amplitude_rad_s
        if self.kind == "sine":
            angle = self.frequency_hz * (2.0 * math.pi * t_s)
            angle += self.phase_rad
            np.sin(angle, out=angle)
            angle *= self.amplitude_rad_s
            return angle
        # floor(2 f t) is a whole number n >= 0; n % 2 == 0 exactly when n / 2 is whole.
        half = np.floor(2.0 * self.frequency_hz * t_s) * 0.5
        return np.where(np.floor(half) == half, self.amplitude_rad_s, -self.amplitude_rad_s)

    def subset(self, index: np.ndarray) -> BatchReference:
        return BatchReference(kind=self.kind, amplitude_rad_s=self.amplitude_rad_s[index],
                              frequency_hz=self.frequency_hz[index], phase_rad=self.phase_rad[index])


class BatchFaults:
    """Lambda diagonal over time for C members, as :class:`mixers.scenario.FaultSchedule`.

    Faults are padded to the largest count F with never-reached times; each
    member's faults are applied in time order (stable, as ``sorted``).
    """

    def __init__(self, scenarios: Sequence[Scenario]) -> None:
        count, l = len(scenarios), scenarios[0].frame.motor_count
        width = max((len(s.faults) for s in scenarios), default=0)
        self.initial = np.array([s.effectiveness for s in scenarios], dtype=float).reshape(count, l)
        self.time_s = np.full((count, width), np.inf)
        self.motor = np.zeros((count, width), dtype=np.intp)
        self.value = np.ones((count, width))
        self.ramp_s = np.zeros((count, width))
        for c, scenario in enumerate(scenarios):
            for f, fault in enumerate(sorted(scenario.faults, key=lambda item: item.time_s)):
                self.time_s[c, f] = fault.time_s
                self.motor[c, f] = fault.motor - 1
                self.value[c, f] = fault.effectiveness
                self.ramp_s[c, f] = fault.ramp_s
        self._rows = np.arange(count)
        # Padding (time inf) and steps (ramp 0) are never ramping: finite stand-ins keep the arithmetic quiet.
        self._safe_ramp = np.where(self.ramp_s > 0.0, self.ramp_s, 1.0)
        self._safe_time = np.where(np.isfinite(self.time_s), self.time_s, 0.0)

    def effectiveness_at(self, t_s: float) -> np.ndarray:
        """Lambda diagonal at ``t_s``, shape (C, l)."""
        values = self.initial.copy()
        for f in range(self.time_s.shape[1]):
            active = t_s >= self.time_s[:, f]
            if not active.any():
                continue
            motor = self.motor[:, f]
            current = values[self._rows, motor]
            target = self.value[:, f]
            ramping = (self.ramp_s[:, f] > 0.0) & (t_s < self.time_s[:, f] + self.ramp_s[:, f])
            fraction = (t_s - self._safe_time[:, f]) / self._safe_ramp[:, f]
            ramped = current + fraction * (target - current)
            values[self._rows, motor] = np.where(active, np.where(ramping, ramped, target), current)
        return values


@dataclass(frozen=True, kw_only=True, slots=True)
class MemberInputs:
    """Per-member allocation data (C members, l motors, n rate axes, n_v virtual inputs).

    Attributes
    ----------
    inputs : list of VirtualInputs, length C   (:mod:`mixers.virtual_inputs`) for the member's envelope
    eta0, eta0_max : (C,)   learning rate (0: pseudo-inverse) and bound (19) or (19')
    pinv : (C, l, n_v)      M_v^+
    gain : (C, l, n)        eta0 M^T B^-1 of the update law (10), with the inputs' M and B
    thrust_entry : (C,)     s T, the constant last entry of v (moments_and_thrust only)
    """

    inputs: list[VirtualInputs]
    eta0: np.ndarray
    eta0_max: np.ndarray
    pinv: np.ndarray
    gain: np.ndarray
    thrust_entry: np.ndarray


def member_inputs(scenarios: Sequence[Scenario], design: Design, reference: BatchReference, *,
                  eta0_fraction: np.ndarray | None = None) -> MemberInputs:
    """What each member allocates and how fast it learns, for its own reference envelope.

    The envelope ``(r*, x_r*)`` of (29) comes from one run of the reference model (8) per distinct
    reference; the inputs, the bound and ``eta0`` (``max``, ``auto``, a number, or
    ``eta0_fraction`` (C,) of the bound where not NaN) then come from the functions the single
    run uses (:meth:`Scenario.virtual_inputs`, :meth:`Scenario.learning_rate`).

    Raises
    ------
    DesignError
        A member's allocator has no batch form, or its eta0 violates the bound
        (:func:`mixers.design.check_learning_rate`).
    """
    steps, rate_hz = scenarios[0].step_count, scenarios[0].rate_hz
    signature = np.hstack([reference.amplitude_rad_s, reference.frequency_hz, reference.phase_rad])
    unique, inverse = np.unique(signature, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    first = np.array([np.flatnonzero(inverse == u)[0] for u in range(len(unique))])
    unique_reference = reference.subset(first)
    x_r = np.zeros((len(unique), AXES))
    x_r_star = np.zeros(len(unique))
    r_star = np.zeros(len(unique))
    for k in range(steps):
        r = unique_reference.value_at(k / rate_hz)
        np.maximum(r_star, np.linalg.norm(r, axis=1), out=r_star)
        x_r = x_r @ design.A_r.T + r @ design.B_r.T
        np.maximum(x_r_star, np.linalg.norm(x_r, axis=1), out=x_r_star)
    designs, unique_inputs = [], []
    for u, first_member in enumerate(first):
        m = m_star(design.K1, design.K2, design.P, float(r_star[u]), float(x_r_star[u]))
        designs.append(dataclasses.replace(design, r_star=float(r_star[u]), x_r_star=float(x_r_star[u]), m_star=m,
                                           eta0_max=learning_rate_bound(design.M, m)))
        unique_inputs.append(scenarios[first_member].virtual_inputs(designs[-1]))
    unique_pinv = np.array([np.linalg.pinv(inputs.M_v) for inputs in unique_inputs])
    inputs_of = [unique_inputs[u] for u in inverse]
    eta0 = np.zeros(len(scenarios))
    for c, scenario in enumerate(scenarios):
        name, inputs = scenario.allocator_name, inputs_of[c]
        if name == "pseudo_inverse":
            continue
        if name not in BATCH_ALLOCATORS:
            raise DesignError(f"member {c}: allocator '{name}' has no batch form ({', '.join(BATCH_ALLOCATORS)})")
        if eta0_fraction is not None and not math.isnan(eta0_fraction[c]):
            eta0[c] = eta0_fraction[c] * inputs.eta0_max
        else:
            eta0[c] = scenario.learning_rate(designs[inverse[c]], inputs)
        try:
            check_learning_rate(float(eta0[c]), inputs.eta0_max, override=scenario.adaptation.eta0_override)
        except DesignError as exc:
            raise DesignError(f"member {c} ({scenario.name}): {exc}") from exc
    # As AdaptiveAllocator: (eta0 M^T) B^-1, member by member.
    gain = np.array([(eta0[c] * inputs.M.T) @ np.linalg.inv(inputs.B) for c, inputs in enumerate(inputs_of)])
    return MemberInputs(
        inputs=inputs_of, eta0=eta0, eta0_max=np.array([inputs.eta0_max for inputs in inputs_of]),
        pinv=unique_pinv[inverse], gain=gain,
        thrust_entry=np.array([inputs.thrust_scale_per_N * inputs.thrust_N for inputs in inputs_of]),
    )


class BatchController:
    """:class:`mixers.controller.RateController` for C members at once.

    Parameters
    ----------
    design : Design
        Shared rate matrices (A_r, B_r, K1, K2, P).
    members : MemberInputs
        Per-member M_v^+, gain and eta0 (0 for the pseudo-inverse baseline: no update).
    moment_scale : ndarray, shape (n,)
        D, the scale of the moment entries of v (ones for the paper's form).
    theta_bound : float or None
        Projection radius on ``||theta_hat||_F``.
    robustness : NoiseRobustness
        Window N, axis gains Gamma and leak of the update law, shared by the batch
        (:class:`mixers.allocation.noise_robust.NoiseRobustAdaptiveAllocator`; plain: (10) itself).
    u_min, u_max : ndarray, shape (l,), optional
        Motor limits on ``u`` (in the units the inputs' ``speeds`` says).
    """

    def __init__(self, design: Design, members: MemberInputs, *, moment_scale: np.ndarray,
                 theta_bound: float | None, u_min: np.ndarray | None, u_max: np.ndarray | None,
                 robustness: NoiseRobustness) -> None:
        count, l, n_v = members.pinv.shape
        n = design.M.shape[0]
        self.count = count
        self._n = n
        self._K1T, self._K2T = design.K1.T.copy(), design.K2.T.copy()
        self._A_rT, self._B_rT = design.A_r.T.copy(), design.B_r.T.copy()
        self._P = design.P
        self._pinv = members.pinv
        self._gain = members.gain
        self._moment_scale = None if np.all(moment_scale == 1.0) else np.asarray(moment_scale, dtype=float)
        self._thrust_entry = members.thrust_entry if n_v > n else None
        self.adaptive = members.eta0 > 0.0
        self._theta_bound = theta_bound
        self._u_min, self._u_max = u_min, u_max
        self.theta = np.zeros((count, l, n_v))
        self.x_r = np.zeros((count, n))
        self._e_prev = np.zeros((count, n))
        self._v_prev = np.zeros((count, n_v))
        self._may_adapt = np.zeros(count, dtype=bool)
        self._windowed = not robustness.is_plain
        if self._windowed:
            steps = robustness.window_steps
            gain = np.asarray(robustness.axis_gain, dtype=float)
            # As NoiseRobustAdaptiveAllocator: eta0 M^T Gamma B^-1 / N^2, member by member.
            self._window_gain = np.array([(eta0 * inputs.M.T) @ (gain[:, None] * np.linalg.inv(inputs.B))
                                          / float(steps) ** 2
                                          for eta0, inputs in zip(members.eta0, members.inputs, strict=True)])
            self._window_steps = steps
            self._keep = 1.0 - robustness.leak_per_update
            self._sum_error = np.zeros((count, n))
            self._sum_v = np.zeros((count, n_v))
            self._window_normaliser = np.ones(count)
            self._window_count = np.zeros(count, dtype=int)

    def _update(self, adapt: np.ndarray, prediction_error: np.ndarray, normaliser: np.ndarray) -> np.ndarray:
        """theta_hat after (10) for the members in ``adapt`` (or, windowed, (10w)/(10l) for those
        whose window ends now); shape (C, l, n_v)."""
        if not self._windowed:
            direction = np.einsum("cln,cn->cl", self._gain, prediction_error)
            direction /= normaliser[:, None]
            return self.theta - direction[:, :, None] * self._v_prev[:, None, :]
        mask = adapt[:, None]
        self._sum_error += np.where(mask, prediction_error, 0.0)
        self._sum_v += np.where(mask, self._v_prev, 0.0)
        self._window_normaliser = np.where(adapt, np.maximum(self._window_normaliser, normaliser),
                                           self._window_normaliser)
        self._window_count += adapt
        ends = self._window_count >= self._window_steps
        direction = np.einsum("cln,cn->cl", self._window_gain, self._sum_error)
        direction /= self._window_normaliser[:, None]
        updated = self.theta - direction[:, :, None] * self._sum_v[:, None, :]
        if self._keep != 1.0:
            updated[:, :, :self._n] *= self._keep
        adapt &= ends  # only members whose window ends are updated (in place: the caller's mask)
        self._sum_error[ends] = 0.0
        self._sum_v[ends] = 0.0
        self._window_normaliser[ends] = 1.0
        self._window_count[ends] = 0
        return updated

    def step(self, x: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One control period; ``x``, ``r`` of shape (C, n) in rad/s.

        Returns ``(u, e, saturated)`` with shapes (C, l), (C, n), (C,).
        """
        e = x - self.x_r
        adapt = self._may_adapt & self.adaptive
        if adapt.any():
            prediction_error = e - self._e_prev @ self._A_rT
            normaliser = 1.0 + np.einsum("cn,cn->c", self._e_prev @ self._P, self._e_prev)
            updated = self._update(adapt, prediction_error, normaliser)
            if self._theta_bound is not None:
                norm = np.sqrt(np.einsum("clv,clv->c", updated, updated))
                over = norm > self._theta_bound
                if over.any():
                    updated[over] *= (self._theta_bound / norm[over])[:, None, None]
            self.theta = np.where(adapt[:, None, None], updated, self.theta)
        tau_d = r @ self._K2T
        tau_d -= x @ self._K1T
        if self._moment_scale is not None:
            tau_d *= self._moment_scale
        v = tau_d if self._thrust_entry is None else np.column_stack([tau_d, self._thrust_entry])
        u = np.einsum("clv,cv->cl", self._pinv + self.theta, v)
        if self._u_min is not None and self._u_max is not None:
            clipped = np.clip(u, self._u_min, self._u_max)
            saturated = np.any(clipped != u, axis=1)
            u = clipped
        else:
            saturated = np.zeros(self.count, dtype=bool)
        self._e_prev = e
        self._v_prev = v
        self._may_adapt = ~saturated
        self.x_r = self.x_r @ self._A_rT + r @ self._B_rT
        return u, e, saturated


class BatchLinearPlant:
    """``x(k+1) = A x(k) + B M (Lambda u(k))`` (7), (20) for C members; x of shape (C, n)."""

    def __init__(self, design: Design, count: int) -> None:
        self._AT, self._BT, self._MT = design.A.T.copy(), design.B.T.copy(), design.M.T.copy()
        self.rates_rad_s = np.zeros((count, design.A.shape[0]))

    specific_force_z_m_s2 = None  # not modelled

    def step(self, u: np.ndarray, effectiveness: np.ndarray, speeds: SquaredSpeeds) -> None:
        """``speeds`` only says what the moment includes (absolute speeds include the trim moment)."""
        self.rates_rad_s = self.rates_rad_s @ self._AT + ((effectiveness * u) @ self._MT) @ self._BT


class BatchRigidBodyPlant:
    """:class:`mixers.plants.rigid_body.RigidBodyPlant` for C members (same equations,
    same closed-form motor lag and moment-averaged RK4, same operation order).

    State ``Y`` has shape (7, C): body rates p, q, r (rad/s) and the quaternion a, b, c, d.
    """

    def __init__(self, scenario: Scenario, seeds: Sequence[int]) -> None:
        frame, sim = scenario.frame, scenario.simulation
        if frame.mass_kg is None:
            raise DesignError(f"frame '{frame.name}': mass_kg is needed by the rigid-body plant")
        self._mass_kg = float(frame.mass_kg)
        self._thrust_vector = thrust_vector(frame)
        count = len(seeds)
        self.count = count
        self.substeps = max(1, round(scenario.period_s * sim.physics_rate_hz))
        self.substep_s = scenario.period_s / self.substeps
        self.hover_speed_squared = hover_speed_squared(frame)
        self._max_speed = float(frame.max_rotor_speed_rad_s)
        self.max_speed_squared = self._max_speed**2
        self._moment_matrix_T = effectiveness_matrix(frame).T.copy()
        inertia = np.array(frame.inertia_kg_m2, dtype=float)
        self._inertia = inertia.tolist()
        self._inverse = np.linalg.inv(inertia).tolist()
        self._stage_basis = stage_basis(self.substeps, self.substep_s, frame.motor_time_constant_s)
        self._decay_per_period = math.exp(-scenario.period_s / frame.motor_time_constant_s)
        self.state = np.zeros((7, count))
        self.state[3] = 1.0
        self.omega = np.tile(np.sqrt(self.hover_speed_squared), (count, 1))
        self._bias = sim.gyro_bias_rad_s
        self._noise_std = float(sim.gyro_noise_rad_s)
        self._gyro_noise = _NoiseStreams([np.random.default_rng(seed) for seed in seeds], 3)
        self._accel_noise_std = float(sim.accel_noise_m_s2)
        self._accel_noise = _NoiseStreams([np.random.default_rng([seed, 1]) for seed in seeds], 1)
        self.effectiveness = np.ones((count, frame.motor_count))
        self.rates_rad_s = self._measure()
        self.specific_force_z_m_s2 = self._measure_specific_force()

    def _measure(self) -> np.ndarray:
        measured = self.state[:3].T + self._bias
        if self._noise_std > 0.0:
            measured += self._noise_std * self._gyro_noise.draw()
        return measured

    def _measure_specific_force(self) -> np.ndarray:
        """``-T / m`` plus accelerometer noise (m/s^2), shape (C,); T = sum(Lambda k omega^2)."""
        thrust_N = (self.effectiveness * self.omega**2) @ self._thrust_vector
        force = -thrust_N / self._mass_kg
        if self._accel_noise_std > 0.0:
            force += self._accel_noise_std * self._accel_noise.draw()[:, 0]
        return force

    def step(self, u: np.ndarray, effectiveness: np.ndarray, speeds: SquaredSpeeds) -> None:
        """Advance one control period; ``u`` (squared speeds measured as ``speeds`` says) and
        ``effectiveness`` of shape (C, l)."""
        absolute = u if speeds is SquaredSpeeds.ABSOLUTE else self.hover_speed_squared + u
        cmd_sq = np.fmin(np.fmax(absolute, 0.0), self.max_speed_squared)
        cmd = np.sqrt(cmd_sq)
        gap = self.omega - cmd
        terms = np.empty((self.count, 3, cmd.shape[1]))
        terms[:, 0] = cmd_sq
        np.multiply(cmd, gap, out=terms[:, 1])
        terms[:, 1] *= 2.0
        np.multiply(gap, gap, out=terms[:, 2])
        terms *= effectiveness[:, None, :]
        # (C, 2 substeps + 1, 3) -> (2 substeps + 1, 3, C)
        moments = np.ascontiguousarray((self._stage_basis @ (terms @ self._moment_matrix_T)).transpose(1, 2, 0))
        self._integrate(moments)
        self.omega = np.minimum(np.maximum(cmd + gap * self._decay_per_period, 0.0), self._max_speed)
        self.effectiveness = effectiveness
        self.rates_rad_s = self._measure()
        self.specific_force_z_m_s2 = self._measure_specific_force()

    def _derivative(self, y: np.ndarray, moment: np.ndarray) -> np.ndarray:
        """``(w', q')``, shape (7, C), for state ``y`` (7, C) and moment (3, C); terms with a
        zero inertia coefficient are left out, which changes no value."""
        p, q, r, a, b, c, d = y
        w = (p, q, r)
        hx, hy, hz = (_dot(row, w) for row in self._inertia)
        m = (moment[0] - (q * hz - r * hy), moment[1] - (r * hx - p * hz), moment[2] - (p * hy - q * hx))
        x, yy, z = 0.5 * p, 0.5 * q, 0.5 * r
        out = np.empty_like(y)
        for i, row in enumerate(self._inverse):
            out[i] = _dot(row, m)
        out[3] = -b * x - c * yy - d * z
        out[4] = a * x + c * z - d * yy
        out[5] = a * yy - b * z + d * x
        out[6] = a * z + b * yy - c * x
        return out

    def _integrate(self, moments: np.ndarray) -> None:
        f = self._derivative
        h = self.substep_s
        half, sixth = 0.5 * h, h / 6.0
        y = self.state
        for k in range(self.substeps):
            start, middle, end = moments[2 * k], moments[2 * k + 1], moments[2 * k + 2]
            k1 = f(y, start)
            k2 = f(y + half * k1, middle)
            k3 = f(y + half * k2, middle)
            k4 = f(y + h * k3, end)
            k2 += k3
            k2 *= 2.0
            k1 += k2
            k1 += k4
            k1 *= sixth
            y = y + k1
            quaternion = y[3:]
            norm = 1.0 / np.sqrt(quaternion[0] * quaternion[0] + quaternion[1] * quaternion[1]
                                 + quaternion[2] * quaternion[2] + quaternion[3] * quaternion[3])
            quaternion *= norm
        self.state = y


class _NoiseStreams:
    """Standard-normal samples of ``width`` per member and call, in each member's generator order
    (drawn in blocks of :data:`_NOISE_BLOCK_STEPS` calls; a Generator fills arrays sequentially)."""

    def __init__(self, generators: list[np.random.Generator], width: int) -> None:
        self._generators = generators
        self._width = width
        self._block = np.zeros((0, len(generators), width))
        self._next = 0

    def draw(self) -> np.ndarray:
        """Shape (C, width)."""
        if self._next == len(self._block):
            self._block = np.stack([g.standard_normal((_NOISE_BLOCK_STEPS, self._width)) for g in self._generators],
                                   axis=1)
            self._next = 0
        sample = self._block[self._next]
        self._next += 1
        return sample


def _dot(row: Sequence[float], values: Sequence[np.ndarray]) -> np.ndarray:
    """``row . values`` summed left to right, skipping zero coefficients (``v + 0 * w == v``)."""
    total: np.ndarray | None = None
    for coefficient, value in zip(row, values, strict=True):
        if coefficient == 0.0:
            continue
        term = coefficient * value
        total = term if total is None else total + term
    return np.zeros_like(values[0]) if total is None else total


def effectiveness_estimates(M: np.ndarray, theta_hat: np.ndarray) -> np.ndarray:
    """:func:`mixers.estimation.effectiveness_from_theta` for a stack ``theta_hat`` (C, l, n).

    Least squares on ``sum_i lambda_i m_i g_i^T = I`` with ``G = M^+ + theta_hat``, minimum
    norm with the rank cut-off of ``numpy.linalg.lstsq``; NaN for a non-finite estimate.
    Returns shape (C, l).
    """
    n, l = M.shape
    G = np.linalg.pinv(M) + theta_hat
    finite = np.all(np.isfinite(G), axis=(1, 2))
    G = np.where(finite[:, None, None], G, 0.0)
    # basis[c, a * n + b, i] = M[a, i] G[c, i, b]
    basis = np.einsum("ai,cib->cabi", M, G).reshape(len(G), n * n, l)
    solution = np.linalg.pinv(basis, rcond=np.finfo(float).eps * max(n * n, l)) @ np.eye(n).ravel()
    solution[~finite] = np.nan
    return solution


@dataclass(frozen=True, kw_only=True, slots=True)
class BatchResult:
    """Per-member figures of a batch run (C members, N steps, l motors).

    Attributes
    ----------
    eta0, eta0_max : (C,)          learning rate used (0: pseudo-inverse) and bound (19)
    rms_error_rad_s : (C,)         sqrt(mean_k ||x(k) - x_r(k)||^2)
    final_error_rad_s : (C,)       ||e(N-1)||
    max_error_rad_s : (C,)         max_k ||e(k)||
    peak_rate_rad_s : (C,)         max_k ||x(k)||
    saturation_count : (C,)        steps at which some motor was clipped
    recovery_time_s : (C,)         see :func:`run_batch`
    theta_hat : (C, l, n_v)        estimate after the last step
    effectiveness_estimate : (C, l) ``EFF_i`` at the end (mixers.estimation)
    x, x_r, u : (N, C, n), (N, C, n), (N, C, l) or None  the trajectories when recorded
    """

    eta0: np.ndarray
    eta0_max: np.ndarray
    rms_error_rad_s: np.ndarray
    final_error_rad_s: np.ndarray
    max_error_rad_s: np.ndarray
    peak_rate_rad_s: np.ndarray
    saturation_count: np.ndarray
    recovery_time_s: np.ndarray
    theta_hat: np.ndarray
    effectiveness_estimate: np.ndarray
    x: np.ndarray | None = None
    x_r: np.ndarray | None = None
    u: np.ndarray | None = None


def run_batch(
    scenarios: Sequence[Scenario],
    *,
    eta0_fraction: np.ndarray | None = None,
    recovery_start_s: np.ndarray | None = None,
    recovery_threshold_rad_s: float = 0.0,
    recovery_hold_s: float = 0.0,
    estimate_window_s: float = 1.0,
    record: bool = False,
) -> BatchResult:
    """Simulate C scenarios that share :func:`group_key` together.

    Parameters
    ----------
    scenarios : sequence of Scenario, length C
    eta0_fraction : ndarray, shape (C,), optional
        ``eta0 = fraction * eta0_max`` for adaptive members (NaN: the scenario's eta0).
    recovery_start_s : ndarray, shape (C,), optional
        Time of the fault a member recovers from (s); NaN or absent: no recovery time.
    recovery_threshold_rad_s : float
        Recovery time = ``t(k* + 1) - start`` for the last step k* at or after ``start``
        with ``||e(k*)|| > threshold``; 0 if there is none; NaN (not recovered) if k* falls in
        the last ``recovery_hold_s`` of the run (at least the last step).
    estimate_window_s : float
        The ``EFF_i`` estimate of ``moments_and_thrust`` uses the mean commanded squared speeds
        and measured thrust over the last this many seconds (as ``companion.trajectory``).
    record : bool
        Keep x, x_r and u of every step (memory N x C x (2n + l) floats).
    """
    if not scenarios:
        raise DesignError("batch: no scenarios")
    key = group_key(scenarios[0])
    for i, scenario in enumerate(scenarios):
        if group_key(scenario) != key:
            raise DesignError(f"batch: member {i} ({scenario.name}) differs from member 0 in frame, model, rate, "
                              "duration, reference model or type, R, theta_bound or simulation settings")
    head = scenarios[0]
    count, steps = len(scenarios), head.step_count
    # The shared matrices; the envelope (and so eta0_max) is per member, below.
    design = make_design(M=effectiveness_matrix(head.frame), inertia_kg_m2=head.frame.inertia_kg_m2,
                         period_s=head.period_s, continuous_A=head.continuous_A, R=head.adaptation.R,
                         reference_r=np.zeros((1, AXES)))
    reference = BatchReference.from_scenarios(scenarios)
    faults = BatchFaults(scenarios)
    members = member_inputs(scenarios, design, reference, eta0_fraction=eta0_fraction)
    speeds = members.inputs[0].speeds
    command_map = head.command_map()
    u_min, u_max = (None, None) if command_map is None else command_map.limits(speeds)
    controller = BatchController(design, members, moment_scale=members.inputs[0].moment_scale,
                                 theta_bound=head.adaptation.theta_bound, u_min=u_min, u_max=u_max,
                                 robustness=head.noise_robustness())
    plant: BatchLinearPlant | BatchRigidBodyPlant
    if head.model == "linear":
        plant = BatchLinearPlant(design, count)
    else:
        plant = BatchRigidBodyPlant(head, [s.simulation.seed for s in scenarios])
    start = np.full(count, np.nan) if recovery_start_s is None else np.asarray(recovery_start_s, dtype=float)
    squared_sum = np.zeros(count)
    max_error = np.zeros(count)
    peak_rate = np.zeros(count)
    saturation_count = np.zeros(count, dtype=np.int64)
    last_exceeded = np.full(count, -1, dtype=np.int64)
    error = np.zeros(count)
    trajectories: tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]] | None = ([], [], []) if record else None
    t_s = np.arange(steps) / head.rate_hz
    # Only the thrust form's EFF_i estimate needs the window means (absolute squared speeds, thrust).
    thrust_form = members.pinv.shape[2] > design.M.shape[0]
    window_start = steps - max(1, min(steps, round(estimate_window_s * head.rate_hz))) if thrust_form else steps
    speed_squared_sum = np.zeros((count, head.frame.motor_count))
    force_sum = np.zeros(count)
    for k in range(steps):
        x = plant.rates_rad_s
        force = plant.specific_force_z_m_s2
        r = reference.value_at(float(t_s[k]))
        x_r = controller.x_r
        u, e, saturated = controller.step(x, r)
        error = np.linalg.norm(e, axis=1)
        squared_sum += error * error
        np.fmax(max_error, error, out=max_error)
        np.fmax(peak_rate, np.linalg.norm(x, axis=1), out=peak_rate)
        saturation_count += saturated
        exceeded = (t_s[k] >= start) & ~(error <= recovery_threshold_rad_s)
        last_exceeded[exceeded] = k
        if trajectories is not None:
            trajectories[0].append(x.copy())
            trajectories[1].append(x_r.copy())
            trajectories[2].append(u.copy())
        if k >= window_start:
            speed_squared_sum += u  # the thrust form commands absolute squared speeds
            if force is not None:
                force_sum += force
        plant.step(u, faults.effectiveness_at(float(t_s[k])), speeds)
    diverged = ~np.isfinite(squared_sum)
    max_error[diverged] = np.inf
    recovery = np.where(last_exceeded < 0, 0.0, (last_exceeded + 1) / head.rate_hz - start)
    hold_steps = max(1, round(recovery_hold_s * head.rate_hz))
    recovery[np.isnan(start) | (last_exceeded >= steps - hold_steps)] = np.nan
    if not thrust_form:
        estimate = effectiveness_estimates(design.M, controller.theta)
    else:
        samples = steps - window_start
        mass_kg = head.frame.mass_kg
        measured = plant.specific_force_z_m_s2 is not None
        thrust_N = -float(mass_kg) * (force_sum / samples) if measured and mass_kg is not None else None
        estimate = np.array([
            estimate_effectiveness(members.inputs[c], controller.theta[c], speed_squared=speed_squared_sum[c] / samples,
                                   thrust_N=None if thrust_N is None else float(thrust_N[c]))
            if np.all(np.isfinite(controller.theta[c])) else np.full(head.frame.motor_count, np.nan)
            for c in range(count)
        ])
    return BatchResult(
        eta0=members.eta0, eta0_max=members.eta0_max, rms_error_rad_s=np.sqrt(squared_sum / steps),
        final_error_rad_s=error,
        max_error_rad_s=max_error, peak_rate_rad_s=peak_rate, saturation_count=saturation_count,
        recovery_time_s=recovery, theta_hat=controller.theta, effectiveness_estimate=estimate,
        x=None if trajectories is None else np.array(trajectories[0]),
        x_r=None if trajectories is None else np.array(trajectories[1]),
        u=None if trajectories is None else np.array(trajectories[2]),
    )
