"""Many scenarios that share a frame and a rate, advanced together as arrays.

A batch of C scenarios runs the loop of :func:`companion.simulation.simulate` (the reference)
with the same objects built for a leading member axis: the controller
(:class:`mixers.controller.RateController`, ``shape=(C,)``) with its feedback law and
allocator, the references (:func:`mixers.references.stack_references`), the fault schedules
(:func:`mixers.scenario.stack_fault_schedules`), the plant (:class:`mixers.plants.linear.LinearRatePlant`
or :class:`mixers.plants.rigid_body.BatchRigidBodyPlant`) and the ``EFF_i`` health estimate
(:class:`mixers.health.HealthEstimator`). Nothing here is a law of its own: it stacks the
members and keeps the figures a campaign reports.

Members differ in their reference amplitude and frequency, degradation, faults,
learning rate and allocator (adaptive or pseudo-inverse: the pseudo-inverse is the
adaptive form with no update); everything in :func:`group_key` (frame, model, allocation
form, rate, feedback law and its parameters, ...) is shared. Every registered feedback law
(:data:`mixers.feedback.FEEDBACK_LAWS`) has a batch form; the autopilots' allocators (``px4``,
``ardupilot``, ``wls``, ...) have none, so a caller flies those one scenario at a time (the
campaign runner does, through the single-run simulator) and :func:`run_batch` refuses them.
Each member's virtual inputs and bound (19) / (19') follow its own reference envelope,
through the functions the single run uses.
Agreement with the single runs is to rounding (a few ulp per step from the order of
the sums inside small matrix products), which tests hold to 1e-12.

Pure numpy: no I/O, no clocks, no global random state.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .allocation import AdaptiveAllocator
from .allocation.desaturation import PriorityDesaturation
from .allocation.learning import FilteredLearning
from .allocation.noise_robust import NoiseRobustness
from .controller import RateController
from .design import Design, check_learning_rate, make_design, reference_envelope, with_envelope
from .errors import DesignError
from .estimation import effectiveness_from_theta
from .geometry import effectiveness_matrix
from .health import HealthEstimator
from .plants.linear import LinearRatePlant
from .plants.rigid_body import BatchRigidBodyPlant
from .references import stack_references
from .scenario import AXES, Scenario, stack_fault_schedules
from .virtual_inputs import VirtualInputs

#: Allocators (registry names, :data:`mixers.allocation.ALLOCATORS`) that have a batch form here.
BATCH_ALLOCATORS = ("adaptive", "pseudo_inverse")


def group_key(scenario: Scenario) -> tuple:
    """What members of one batch must share (hashable)."""
    sim = scenario.simulation
    return (
        scenario.vehicle, scenario.frame.name, scenario.model, scenario.allocation.axes, scenario.rate_hz,
        scenario.duration_s,
        scenario.continuous_A.tobytes(), scenario.adaptation.R.tobytes(), scenario.adaptation.theta_bound,
        type(scenario.reference).__name__, sim.physics_rate_hz, sim.gyro_noise_rad_s, sim.gyro_bias_rad_s.tobytes(),
        sim.accel_noise_m_s2, sim.environment.key(), _learning_key(scenario.learning_rule()),
        scenario.control.feedback, tuple(sorted(scenario.control.parameters.items())), scenario.control.shaping,
        scenario.desaturates,
    )


def _learning_key(rule: NoiseRobustness | FilteredLearning | None) -> tuple:
    if rule is None:
        return ()
    return tuple(np.asarray(getattr(rule, name), dtype=float).tobytes() for name in rule.__dataclass_fields__)


@dataclass(frozen=True, kw_only=True, slots=True)
class MemberInputs:
    """Per-member allocation data (C members).

    Attributes
    ----------
    inputs : list of VirtualInputs, length C   (:mod:`mixers.virtual_inputs`) for the member's envelope
    eta0, eta0_max : (C,)   learning rate (0: pseudo-inverse) and bound (19) or (19')
    """

    inputs: list[VirtualInputs]
    eta0: np.ndarray
    eta0_max: np.ndarray

    @property
    def M_v(self) -> np.ndarray:
        """Each member's virtual effectiveness, (C, n_v, l)."""
        return np.array([inputs.M_v for inputs in self.inputs])

    @property
    def thrust_scale_per_N(self) -> np.ndarray:
        """Each member's thrust scale s (1/N), (C,)."""
        return np.array([inputs.thrust_scale_per_N for inputs in self.inputs])


def member_inputs(scenarios: Sequence[Scenario], design: Design, *,
                  eta0_fraction: np.ndarray | None = None) -> MemberInputs:
    """What each member allocates and how fast it learns, for its own reference envelope.

    The envelope ``(r*, x_r*)`` of (29) comes from one run of the reference model (8) per distinct
    reference (:func:`mixers.design.reference_envelope`); the inputs, the bound and ``eta0`` (``max``,
    ``auto``, a number, or ``eta0_fraction`` (C,) of the bound where not NaN) then come from the
    functions the single run uses (:meth:`Scenario.virtual_inputs`, :meth:`Scenario.learning_rate`).

    Raises
    ------
    DesignError
        A member's allocator has no batch form, or its eta0 violates the bound
        (:func:`mixers.design.check_learning_rate`).
    """
    steps, rate_hz = scenarios[0].step_count, scenarios[0].rate_hz
    reference = stack_references([s.reference for s in scenarios])
    signature = np.hstack([np.asarray(getattr(reference, name)).reshape(len(scenarios), -1)
                           for name in reference.__dataclass_fields__])  # type: ignore[attr-defined]
    unique, inverse = np.unique(signature, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    first = np.array([np.flatnonzero(inverse == u)[0] for u in range(len(unique))])
    unique_reference = stack_references([scenarios[c].reference for c in first])
    buffer = np.zeros((len(first), AXES))
    r_star, x_r_star = reference_envelope(
        design.A_r, design.B_r, (unique_reference.value_at(k / rate_hz, buffer) for k in range(steps)))
    designs = [with_envelope(design, float(np.asarray(r_star)[u]), float(np.asarray(x_r_star)[u]))
               for u in range(len(first))]
    unique_inputs = [scenarios[c].virtual_inputs(designs[u]) for u, c in enumerate(first)]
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
    return MemberInputs(inputs=inputs_of, eta0=eta0, eta0_max=np.array([inputs.eta0_max for inputs in inputs_of]))


def recovery_times(last_exceeded: np.ndarray, start_s: np.ndarray, *, rate_hz: float, steps: int,
                   hold_s: float) -> np.ndarray:
    """Recovery time (s) of each member from the last step it was above the threshold.

    Parameters
    ----------
    last_exceeded : ndarray of int, shape (C,)
        The last step k* at or after ``start_s`` with ``||e(k*)|| > threshold`` (not ``<=``, so a NaN
        error counts), -1 if there is none.
    start_s : ndarray, shape (C,)
        Time of the fault recovered from (s); NaN: no recovery time.
    rate_hz, steps : control rate (Hz) and N steps of the run
    hold_s : float
        A k* in the last ``hold_s`` of the run (at least the last step) is not a recovery.

    Returns
    -------
    ndarray, shape (C,)
        ``t(k* + 1) - start``; 0 where k* = -1; NaN where not recovered or no start.
    """
    recovery = np.where(last_exceeded < 0, 0.0, (last_exceeded + 1) / rate_hz - start_s)
    hold_steps = max(1, round(hold_s * rate_hz))
    recovery[np.isnan(start_s) | (last_exceeded >= steps - hold_steps)] = np.nan
    return recovery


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
    reference = stack_references([s.reference for s in scenarios])
    faults = stack_fault_schedules([s.fault_schedule() for s in scenarios])
    members = member_inputs(scenarios, design, eta0_fraction=eta0_fraction)
    inputs = members.inputs[0]
    command_map = head.command_map()
    u_min, u_max = (None, None) if command_map is None else command_map.limits(inputs.speeds)
    radius = np.array([scenario.projection_radius(member) for scenario, member in zip(scenarios, members.inputs,
                                                                                         strict=True)])
    desaturation = None
    if head.desaturates and u_min is not None and u_max is not None:
        desaturation = PriorityDesaturation(inputs, head.frame, u_min, u_max)
    allocator = AdaptiveAllocator(members.M_v, M=inputs.M, B=inputs.B, eta0=members.eta0, theta_bound=radius,
                                  learning=head.learning_rule(), desaturation=desaturation)
    controller = RateController(design, allocator, feedback=head.feedback_law(design, (count,)), inputs=inputs,
                                u_min=u_min, u_max=u_max, shape=(count,),
                                thrust_scale_per_N=members.thrust_scale_per_N)
    plant: LinearRatePlant | BatchRigidBodyPlant
    if head.model == "linear":
        plant = LinearRatePlant(A=design.A, B=design.B, M=design.M, shape=(count,))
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
    r = np.zeros((count, AXES))
    # The thrust form's EFF_i comes from the health estimate beside the control law, as live.
    health = HealthEstimator(members.inputs, head.frame, head.rate_hz) if inputs.axis_count > AXES else None
    previous: tuple[np.ndarray, np.ndarray, np.ndarray | None] | None = None
    for k in range(steps):
        x = plant.rates_rad_s
        force = plant.specific_force_z_m_s2
        reference.value_at(float(t_s[k]), r)
        if k == 0:
            controller.resync(x)  # tracking starts from the first sample's measured rates, as the live loop's
        out = controller.step(x, r)
        error = np.linalg.norm(out.e, axis=1)
        squared_sum += error * error
        np.fmax(max_error, error, out=max_error)
        np.fmax(peak_rate, np.linalg.norm(x, axis=1), out=peak_rate)
        saturation_count += out.saturated
        exceeded = (t_s[k] >= start) & ~(error <= recovery_threshold_rad_s)
        last_exceeded[exceeded] = k
        if trajectories is not None:
            trajectories[0].append(x.copy())
            trajectories[1].append(out.x_r.copy())
            trajectories[2].append(out.u.copy())
        if health is not None:  # the thrust form commands absolute squared speeds
            if previous is not None:
                health.step(previous[0], x, previous[1], previous[2])
            previous = (x.copy(), out.u.copy(), None if force is None else np.array(force, dtype=float))
        plant.step(out.u, faults.effectiveness_at(float(t_s[k])), out.speeds)
    diverged = ~np.isfinite(squared_sum)
    max_error[diverged] = np.inf
    recovery = recovery_times(last_exceeded, start, rate_hz=head.rate_hz, steps=steps, hold_s=recovery_hold_s)
    theta = allocator.theta_hat
    return BatchResult(
        eta0=members.eta0, eta0_max=members.eta0_max, rms_error_rad_s=np.sqrt(squared_sum / steps),
        final_error_rad_s=error,
        max_error_rad_s=max_error, peak_rate_rad_s=peak_rate, saturation_count=saturation_count,
        recovery_time_s=recovery, theta_hat=theta,
        effectiveness_estimate=(effectiveness_from_theta(inputs.M, theta) if health is None
                                else health.estimate()),
        x=None if trajectories is None else np.array(trajectories[0]),
        x_r=None if trajectories is None else np.array(trajectories[1]),
        u=None if trajectories is None else np.array(trajectories[2]),
    )
