"""Scenario files: vehicle, model, rates, reference, degradation, faults and adaptation.

A scenario is a YAML file, looked up by name among those installed with the
package (``paper`` -> ``scenarios/paper.yaml``) or by path. Degrees appear only
in the file (keys ending ``_deg_s``); everything here is SI. Unknown keys and bad
values are errors naming the key::

    vehicle: paper_hexacopter          # frame name or path (relative to this file)
    model: linear                      # linear (eq. (20)) | rigid_body (SITL stub)
    rate_hz: 10
    duration_s: 60
    reference_model:
      continuous_A: [[-0.5, -2.0, 0.0], [2.0, -0.5, 0.0], [0.0, 0.0, -0.1]]
    reference:
      type: constant                   # constant | sine | square
      value_deg_s: [5, 5, 5]
    effectiveness: [1, 0.8, 0.7, 0.9, 1, 0.9]
    faults:
      - {time_s: 30.0, motor: 3, effectiveness: 0.5}          # step
      - {time_s: 40.0, motor: 1, effectiveness: 0.0, ramp_s: 2.0}  # ramp, full loss
    allocation:                        # optional
      allocator: adaptive              # a name in mixers.allocation.ALLOCATORS (pseudo_inverse, adaptive, px4,
                                       #   ardupilot, wls, wls_lms); default: the feedback law's own
                                       #   (adaptive for reference_model, px4 for px4_rate, ...)
      axes: moments                    # moments (the paper) | moments_and_thrust
    controller:                        # optional
      feedback: reference_model        # a name in mixers.feedback.FEEDBACK_LAWS (reference_model, px4_rate,
                                       #   ardupilot_rate, indi, indi_on_demand)
      parameters: {MC_ROLLRATE_P: 0.2} # the law's parameters by their autopilot names (unknown names refused)
    adaptation:                        # optional: every key below has its default
      enabled: true                    # false: the pseudo-inverse, whatever allocation.allocator defaults to
      eta0: 8.3585e5                   # or "max": just under the bound (19); "auto": the dead-beat rule
      eta0_override: false             # allow eta0 at or above the bound
      R: 1.0                           # scalar (times identity) or n x n
      theta_bound: 1.0e6               # optional projection radius (Frobenius)
      window_s: auto                   # noise robustness (mixers.allocation.noise_robust): adaptation window (s),
      axis_gain: auto                  #   per-axis gain [roll, pitch, yaw] in (0, 1], moment-column leak time
      leak_time_s: auto                #   constant (s, null: none); auto: the law (10) itself for axes: moments,
                                       #   the noise-robust defaults for moments_and_thrust
      law: auto                        # paper (10) | windowed (10w) | filtered (10f); auto: filtered on the
                                       #   rigid body, else windowed
      filter_hz: auto                  # filtered: synchronised low-pass cutoff (Hz)
      adaptation_time_s: auto          # filtered: adaptation time constant (s)
      dead_zone_sigmas: auto           # filtered: dead zone, in gyro-noise sigmas measured online
    simulation:                        # optional: the rigid-body plant's (offline, batch, SITL stub)
      physics_rate_hz: 1000
      gyro_noise_deg_s: 0.0            # white, per control sample
      gyro_bias_deg_s: [0, 0, 0]
      accel_noise_m_s2: 0.0            # accelerometer (body-z specific force) noise
      seed: 0
      environment: calm                # calm (all below off) | outdoor_hover; each key below overrides it
      gyro_noise_density_deg_s_rthz: 0 # white noise of the raw gyro (deg/s/sqrt(Hz)), ahead of the low-pass
      vibration_rotor_deg_s: [0, 0, 0]       # per rotor, at hover speed, at the rotor frequency
      vibration_blade_pass_deg_s: [0, 0, 0]  # ... at blade_count times it
      blade_count: 2
      turbulence_torque_Nm: [0, 0, 0]  # standard deviation per axis (Ornstein-Uhlenbeck)
      turbulence_time_s: 0.1           # its correlation time
      cg_offset_m: [0, 0, 0]           # centre of gravity from the geometric centre (FRD)
      gyro_cutoff_hz: 0                # autopilot's 2nd-order Butterworth gyro low-pass, 0: none
      sample_jitter_s: 0               # control samples up to this long before the step boundary
      gyro_stuck_at_s: null            # from this time on the reported rates stay at their last value
                                       #   (the plant keeps moving); null: never

The ``simulation`` keys act on the rigid-body plants only (docs/environment.md); the linear model
ignores them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .actuation import MotorCommandMap
from .allocation import ALLOCATORS, Allocator, AllocatorRequest, build_allocator
from .allocation.learning import FilteredLearning, auto_filtered_learning
from .allocation.noise_robust import (
    AUTO_LEAK_TIME_S,
    NoiseRobustness,
    auto_axis_gain,
    auto_noise_robustness,
    leak_per_update,
    window_steps,
)
from .controller import RateController, make_controller
from .design import ETA0_MAX_FRACTION, Design, check_effectiveness, make_design
from .errors import ConfigError, DesignError
from .feedback.base import FeedbackLaw
from .feedback.registry import DEFAULT_FEEDBACK, FEEDBACK_LAWS, FeedbackRequest, build_feedback, check_parameters
from .feedback.shaping import ShapedFeedback
from .fields import Section, check_number, load_yaml_mapping
from .geometry import Frame, effectiveness_matrix, load_frame
from .plants.environment import PROFILES, EnvironmentSettings, environment_profile
from .references import ConstantReference, Reference, SineReference, SquareReference, sample
from .safe_adaptation import default_theta_radius
from .virtual_inputs import AXES_CHOICES, VirtualInputs, auto_learning_rate, virtual_inputs

MODELS = ("linear", "rigid_body")
#: The feedback law a rigid-body scenario flies when it names none (with the adaptive allocation, thrust
#: allocated, the filtered law and priority desaturation): measured best against PX4's rate controller
#: and INDI with the noise a real vehicle has (docs/baselines.md).
RIGID_BODY_FEEDBACK = "indi_on_demand"
#: ``allocation.desaturation``: clip a saturated command, or recompute it by priority; auto: priority on the
#: rigid body (a real vehicle's motor limits), clip on the paper's linear model.
DESATURATION_CHOICES = ("auto", "clip", "priority")
#: ``adaptation.law``: the learning rules of mixers.allocation.learning (auto: paper or windowed, see Scenario).
LEARNING_LAWS = ("auto", "paper", "windowed", "filtered")
REFERENCE_TYPES = ("constant", "sine", "square")
AXES = 3


@dataclass(frozen=True, kw_only=True, slots=True)
class Fault:
    """From ``time_s`` on, motor ``motor`` (1-based) has ``effectiveness``; with
    ``ramp_s > 0`` it moves there linearly over that many seconds."""

    time_s: float
    motor: int
    effectiveness: float
    ramp_s: float = 0.0


@dataclass(frozen=True, kw_only=True, slots=True)
class Allocation:
    """``allocation:`` section: which allocator (by registry name) and what it allocates."""

    allocator: str | None = None  # None: the feedback law's own (Scenario.allocator_name)
    axes: str = "moments"
    desaturation: str = "auto"  # auto | clip | priority (mixers.allocation.desaturation)


@dataclass(frozen=True, kw_only=True, slots=True)
class ControllerChoice:
    """``controller:`` section: the feedback law (by registry name), its parameters (autopilot names) and
    whether its setpoint is shaped by the reference model (:mod:`mixers.feedback.shaping`)."""

    feedback: str = DEFAULT_FEEDBACK
    parameters: Mapping[str, float] = field(default_factory=dict)
    shaping: bool = True
    #: The scenario named no feedback law: it flies the product's default for its model (RIGID_BODY_FEEDBACK
    #: with the adaptive allocation on the rigid body, the paper's reference model on the linear model).
    product_default: bool = True


@dataclass(frozen=True, kw_only=True, slots=True)
class Adaptation:
    enabled: bool
    eta0: float | str | None  # None means "max": just under the bound (19); "auto": the dead-beat rule
    eta0_override: bool
    R: np.ndarray
    theta_bound: float | None
    window_s: float | str = "auto"        # s, or "auto"
    axis_gain: np.ndarray | str = "auto"  # (3,) in (0, 1], or "auto"
    leak_time_s: float | str | None = "auto"  # s, None (no leak), or "auto"
    law: str = "auto"                      # auto | paper | windowed | filtered (mixers.allocation.learning)
    filter_hz: float | str = "auto"        # filtered: synchronised low-pass cutoff (Hz)
    adaptation_time_s: float | str = "auto"  # filtered: T_a = dt / mu (s)
    dead_zone_sigmas: float | str = "auto"   # filtered: dead zone in noise sigmas


@dataclass(frozen=True, kw_only=True, slots=True)
class SimulationSettings:
    """Rigid-body plant settings (offline, batch, SITL stub); the linear model ignores them."""

    physics_rate_hz: float = 1000.0
    gyro_noise_rad_s: float = 0.0
    gyro_bias_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(AXES))
    accel_noise_m_s2: float = 0.0
    seed: int = 0
    environment: EnvironmentSettings = field(default_factory=EnvironmentSettings)
    gyro_stuck_at_s: float | None = None


#: Highest control rate a scenario may ask for (the service and the stub run up to 1 kHz).
MAX_RATE_HZ = 1000.0
#: rate_hz * duration_s cap: offline runs store a few (steps, l, 3) float64 arrays.
MAX_STEPS = 1_000_000


@dataclass(frozen=True, kw_only=True, slots=True)
class Scenario:
    name: str
    vehicle: str
    frame: Frame
    model: str
    rate_hz: float
    duration_s: float
    continuous_A: np.ndarray
    reference: Reference
    effectiveness: np.ndarray
    faults: tuple[Fault, ...]
    adaptation: Adaptation
    simulation: SimulationSettings
    allocation: Allocation = Allocation()
    control: ControllerChoice = ControllerChoice()

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def step_count(self) -> int:
        """N control steps, k = 0..N-1, at t = k / rate_hz."""
        return round(self.duration_s * self.rate_hz)

    def times_s(self) -> np.ndarray:
        return np.arange(self.step_count) / self.rate_hz

    def reference_samples(self) -> np.ndarray:
        """r(k) for k = 0..N-1, shape (N, 3), rad/s."""
        return sample(self.reference, self.times_s(), AXES)

    def design(self) -> Design:
        """The control design for this scenario, with the envelope of its own reference."""
        return make_design(
            M=effectiveness_matrix(self.frame),
            inertia_kg_m2=self.frame.inertia_kg_m2,
            period_s=self.period_s,
            continuous_A=self.continuous_A,
            R=self.adaptation.R,
            reference_r=self.reference_samples(),
        )

    @property
    def allocator_name(self) -> str:
        """The registry name of the allocator flown: ``allocation.allocator``, else the one the feedback
        law's autopilot flies it with (:attr:`mixers.feedback.registry.FeedbackEntry.allocator`: the paper's
        ``adaptive`` for ``reference_model``, ``px4`` for ``px4_rate``, ...); ``adaptation.enabled: false``
        turns the adaptive one into the pseudo-inverse."""
        if self.allocation.allocator is not None:
            name = self.allocation.allocator
        elif self.control.product_default:
            name = "adaptive"
        else:
            name = FEEDBACK_LAWS[self.control.feedback].allocator
        if not self.adaptation.enabled and name == "adaptive":
            return "pseudo_inverse"
        return name

    def virtual_inputs(self, design: Design) -> VirtualInputs:
        """What is allocated (``allocation.axes``) and its learning-rate bound, for ``design``."""
        return virtual_inputs(design, self.frame, self.allocation.axes)

    def learning_rate(self, design: Design, inputs: VirtualInputs | None = None) -> float:
        """eta0 to use: the file's value, just under the bound (19)/(19') for ``max``, or the
        dead-beat rule for ``auto`` (:func:`mixers.virtual_inputs.auto_learning_rate`)."""
        inputs = self.virtual_inputs(design) if inputs is None else inputs
        if self.adaptation.eta0 is None:
            return ETA0_MAX_FRACTION * inputs.eta0_max
        if self.adaptation.eta0 == "auto":
            return auto_learning_rate(inputs)
        return float(self.adaptation.eta0)

    def noise_robustness(self) -> NoiseRobustness:
        """The update law's window, axis gains and leak (:mod:`mixers.allocation.noise_robust`): each
        ``auto`` is the law (10) itself for ``axes: moments`` (the paper, bit for bit) and the
        noise-robust default for ``moments_and_thrust``."""
        a = self.adaptation
        robust = self.allocation.axes == "moments_and_thrust"
        auto = auto_noise_robustness(self.frame, self.rate_hz) if robust else None
        if a.window_s == "auto":
            steps = 1 if auto is None else auto.window_steps
        else:
            steps = window_steps(float(a.window_s), self.rate_hz)
        if isinstance(a.axis_gain, str):
            gain = np.ones(AXES) if auto is None else auto_axis_gain(self.frame)
        else:
            gain = a.axis_gain
        if a.leak_time_s == "auto":
            leak = 0.0 if auto is None else leak_per_update(AUTO_LEAK_TIME_S, steps, self.rate_hz)
        else:
            leak = leak_per_update(None if a.leak_time_s is None else float(a.leak_time_s), steps, self.rate_hz)
        return NoiseRobustness(window_steps=steps, axis_gain=gain, leak_per_update=leak)

    def learning_rule(self) -> NoiseRobustness | FilteredLearning | None:
        """The learning rule of ``adaptation.law`` (:mod:`mixers.allocation.learning`): ``filtered`` (and
        ``auto`` on the rigid body) -> (10f) with each ``auto`` option from
        :func:`~mixers.allocation.learning.auto_filtered_learning`; ``windowed`` (and ``auto`` on the linear
        model) -> :meth:`noise_robustness` ((10) itself when it is plain); ``paper``: (10)."""
        a = self.adaptation
        if a.law == "paper":
            return None
        if a.law == "windowed" or (a.law == "auto" and self.model != "rigid_body"):
            return self.noise_robustness()
        auto = auto_filtered_learning(self.period_s, self.frame.motor_time_constant_s,
                                      axis_gain=auto_axis_gain(self.frame) if self.frame.mass_kg is not None else None)
        options: dict[str, Any] = {}
        if a.filter_hz != "auto":
            options["cutoff_hz"] = float(a.filter_hz)
        if a.adaptation_time_s != "auto":
            options["step"] = min(1.0, self.period_s / float(a.adaptation_time_s))
        if a.dead_zone_sigmas != "auto":
            options["dead_zone_sigmas"] = float(a.dead_zone_sigmas)
        if a.leak_time_s != "auto":
            options["leak_per_step"] = 0.0 if a.leak_time_s is None else min(0.5, self.period_s / float(a.leak_time_s))
        if not isinstance(a.axis_gain, str):
            options["axis_gain"] = a.axis_gain
        try:
            return dataclasses.replace(auto, **options)
        except DesignError as exc:
            raise ConfigError(f"scenario.adaptation: {exc}") from exc

    def command_map(self) -> MotorCommandMap | None:
        """Normalised-command mapping, or None for a frame without mass (no trim known)."""
        return MotorCommandMap.for_frame(self.frame) if self.frame.mass_kg is not None else None

    @property
    def desaturates(self) -> bool:
        """Whether the paper's allocators (adaptive, pseudo-inverse) recompute a saturated command by priority
        (``allocation.desaturation``; the autopilots' allocators desaturate in their own way)."""
        choice = self.allocation.desaturation
        return choice == "priority" or (choice == "auto" and self.model == "rigid_body")

    def projection_radius(self, inputs: VirtualInputs) -> float:
        """The radius ``theta_hat`` is projected onto and the adaptation monitor's safe set
        (:mod:`mixers.safe_adaptation`): ``adaptation.theta_bound``, else ``3 ||M_v^+||_F``."""
        bound = self.adaptation.theta_bound
        return default_theta_radius(inputs.M_v) if bound is None else bound

    def controller(self, design: Design) -> RateController:
        """The controller this scenario flies: its feedback, allocator and axes, clipped to motor limits,
        theta_hat projected onto :meth:`projection_radius`."""
        command_map = self.command_map()
        inputs = self.virtual_inputs(design)
        limits = (None, None) if command_map is None else command_map.limits(inputs.speeds)
        feedback = self.feedback_law(design)
        return make_controller(
            design,
            inputs,
            feedback=feedback,
            frame=self.frame,
            desaturate=self.desaturates,
            allocator=self.allocator_name,
            eta0=self.learning_rate(design, inputs),
            eta0_override=self.adaptation.eta0_override,
            theta_bound=self.projection_radius(inputs),
            learning=self.learning_rule() if self.allocator_name == "adaptive" else None,
            u_min=limits[0],
            u_max=limits[1],
        )

    def feedback_law(self, design: Design, shape: tuple[int, ...] = ()) -> FeedbackLaw:
        """The ``controller:`` section's feedback law for ``design`` (a batch: ``shape`` leading axes), its
        setpoint shaped by the reference model unless it is the reference model itself or shaping is off."""
        feedback = build_feedback(self.control.feedback, FeedbackRequest(
            design=design, frame=self.frame, parameters=self.control.parameters, shape=shape))
        if self.control.shaping and self.control.feedback != DEFAULT_FEEDBACK:
            feedback = ShapedFeedback(feedback, design, shape)
        return feedback

    def fallback(self, design: Design, controller: RateController) -> tuple[Allocator, FeedbackLaw | None, str]:
        """What flies while the adaptation monitor has frozen the law (:mod:`mixers.safe_adaptation`): the
        feedback law's own autopilot allocator, nominal (INDI's priority allocation, PX4's desaturation), behind
        the same feedback law (its integrator or increments hold a degraded motor's trim); for the paper's
        reference model, which has none, PX4's rate controller and allocator on the rigid body (the bare
        pseudo-inverse flipped a degraded rigid body, 114-180 deg) and the pseudo-inverse on the linear model.

        Returns ``(allocator, feedback, description)``; ``feedback`` is None when the controller's own stays,
        ``description`` says what flies (for STATUSTEXT)."""
        inputs = controller.inputs
        command_map = self.command_map()
        limits = (None, None) if command_map is None else command_map.limits(inputs.speeds)
        name = FEEDBACK_LAWS[self.control.feedback].allocator
        feedback: FeedbackLaw | None = None
        if name == "adaptive":
            if self.model != "rigid_body":
                return (build_allocator("pseudo_inverse", AllocatorRequest(design=design, inputs=inputs)), None,
                        "fixed pseudo-inverse allocation")
            name = FEEDBACK_LAWS["px4_rate"].allocator
            feedback = build_feedback("px4_rate", FeedbackRequest(design=design, frame=self.frame))
        allocator = build_allocator(name, AllocatorRequest(design=design, inputs=inputs, frame=self.frame,
                                                           u_min=limits[0], u_max=limits[1]))
        law = self.control.feedback if feedback is None else "px4_rate"
        return allocator, feedback, f"fixed {name} allocation behind {law}"

    def fault_schedule(self) -> FaultSchedule:
        return FaultSchedule(self.effectiveness, self.faults)


class FaultSchedule:
    """Diagonal of Lambda as a function of time: initial values, then steps and ramps.

    For one vehicle (``initial`` of shape (l,)) or C at once (:func:`stack_fault_schedules`: (C, l),
    each member's faults padded to the largest count with never-reached times); either way each
    member's faults apply in time order (stable, as ``sorted``) with the same arithmetic.
    """

    def __init__(self, initial: np.ndarray, faults: tuple[Fault, ...]) -> None:
        self.initial = np.asarray(initial, dtype=float).copy()
        self.faults = tuple(sorted(faults, key=lambda f: f.time_s))
        self._set_arrays([self.faults])

    def _set_arrays(self, member_faults: Sequence[Sequence[Fault]]) -> None:
        """Fault times, motors (0-based), targets and ramps as arrays (members, F)."""
        width = max((len(faults) for faults in member_faults), default=0)
        shape = (len(member_faults), width)
        self._time_s, self._value, self._ramp_s = np.full(shape, np.inf), np.ones(shape), np.zeros(shape)
        self._motor = np.zeros(shape, dtype=np.intp)
        for c, faults in enumerate(member_faults):
            for f, fault in enumerate(faults):
                self._time_s[c, f], self._value[c, f] = fault.time_s, fault.effectiveness
                self._ramp_s[c, f], self._motor[c, f] = fault.ramp_s, fault.motor - 1
        self._rows = np.arange(len(member_faults))
        # Padding (time inf) and steps (ramp 0) are never ramping: finite stand-ins keep the arithmetic quiet.
        self._safe_ramp = np.where(self._ramp_s > 0.0, self._ramp_s, 1.0)
        self._safe_time = np.where(np.isfinite(self._time_s), self._time_s, 0.0)

    def effectiveness_at(self, t_s: float) -> np.ndarray:
        """Lambda diagonal in effect at ``t_s`` (faults apply from ``t_s >= time_s``), shape (l,) or (C, l)."""
        values = self.initial.reshape(len(self._rows), -1).copy()
        for f in range(self._time_s.shape[1]):
            active = t_s >= self._time_s[:, f]
            if not active.any():
                break  # times are sorted per member: no later fault is active either
            motor = self._motor[:, f]
            current = values[self._rows, motor]
            target = self._value[:, f]
            ramping = (self._ramp_s[:, f] > 0.0) & (t_s < self._time_s[:, f] + self._ramp_s[:, f])
            fraction = (t_s - self._safe_time[:, f]) / self._safe_ramp[:, f]
            ramped = current + fraction * (target - current)
            values[self._rows, motor] = np.where(active, np.where(ramping, ramped, target), current)
        return values.reshape(self.initial.shape)


def stack_fault_schedules(schedules: Sequence[FaultSchedule]) -> FaultSchedule:
    """One schedule of C members (effectiveness (C, l)) from C schedules of the same frame."""
    stacked = FaultSchedule(np.array([schedule.initial for schedule in schedules]), ())
    stacked.faults = ()
    stacked._set_arrays([schedule.faults for schedule in schedules])
    return stacked


def shipped_scenarios() -> list[str]:
    folder = resources.files("mixers.scenarios")
    return sorted(p.name[: -len(".yaml")] for p in folder.iterdir() if p.name.endswith(".yaml"))


def resolve_scenario_path(name_or_path: str | Path) -> Path:
    """A path as given if it exists, else a scenario shipped with the package."""
    text = str(name_or_path)
    if Path(text).is_file():
        return Path(text)
    if not text.endswith((".yaml", ".yml")) and "/" not in text:
        resource = resources.files("mixers.scenarios") / f"{text}.yaml"
        if resource.is_file():
            return Path(str(resource))
    raise ConfigError(
        f"scenario '{text}': no such file and no such shipped scenario (known: {', '.join(shipped_scenarios())})"
    )


def load_scenario(name_or_path: str | Path) -> Scenario:
    path = resolve_scenario_path(name_or_path)
    mapping = load_yaml_mapping(path, "scenario")
    try:
        return scenario_from_mapping(mapping, name=path.stem, base_dir=path.parent)
    except ConfigError as exc:  # the field and value are in the message; the file is only known here
        raise ConfigError(f"scenario file '{path}': {exc}") from None


def scenario_from_mapping(mapping: dict, *, name: str = "scenario", base_dir: Path | None = None) -> Scenario:
    """Build and validate a :class:`Scenario` from a parsed scenario file."""
    s = Section(mapping, "scenario")
    vehicle = s.string("vehicle")
    frame = load_frame(_vehicle_path(vehicle, base_dir))
    l = frame.motor_count
    model = s.string("model", "linear", choices=MODELS)
    rate_hz = s.number("rate_hz", positive=True, maximum=MAX_RATE_HZ)
    duration_s = s.number("duration_s", positive=True)
    if rate_hz * duration_s > MAX_STEPS:  # before anything is sized by the step count
        raise ConfigError(f"scenario.duration_s: {duration_s!r} s at rate_hz {rate_hz!r} is "
                          f"{rate_hz * duration_s:.3g} control steps, more than the limit of {MAX_STEPS:,}")
    ref_model = s.section("reference_model")
    continuous_A = ref_model.matrix("continuous_A", shape=(AXES, AXES))
    ref_model.finish()
    reference = _reference(s.section("reference"))
    effectiveness = s.vector("effectiveness", np.ones(l))
    try:
        effectiveness = check_effectiveness(effectiveness, l, "scenario.effectiveness")
    except DesignError as exc:
        raise ConfigError(str(exc)) from exc
    faults = tuple(_fault(item, f"scenario.faults[{i}]", l) for i, item in enumerate(s.sequence("faults", [])))
    allocation = _allocation(s.section("allocation", {}), model)
    control = _controller(s.section("controller", {}), model, frame)
    adaptation = _adaptation(s.section("adaptation", {}))
    if not isinstance(adaptation.filter_hz, str) and adaptation.filter_hz >= 0.5 * rate_hz:
        raise ConfigError(f"scenario.adaptation.filter_hz: must be below half of rate_hz ({0.5 * rate_hz:g} Hz), "
                          f"found {adaptation.filter_hz!r}")
    if not adaptation.enabled and allocation.allocator not in (None, "pseudo_inverse"):
        raise ConfigError(f"scenario.allocation.allocator: {allocation.allocator!r} contradicts "
                          f"scenario.adaptation.enabled: false (which selects pseudo_inverse)")
    simulation = _simulation(s.section("simulation", {}), frame)
    s.finish()
    return Scenario(
        name=name, vehicle=vehicle, frame=frame, model=model, rate_hz=rate_hz, duration_s=duration_s,
        continuous_A=continuous_A, reference=reference, effectiveness=effectiveness, faults=faults,
        adaptation=adaptation, simulation=simulation, allocation=allocation, control=control,
    )


def _vehicle_path(vehicle: str, base_dir: Path | None) -> str:
    if base_dir is not None and vehicle.endswith((".yaml", ".yml")):
        candidate = base_dir / vehicle
        if candidate.is_file():
            return str(candidate)
    return vehicle


def _reference(s: Section) -> Reference:
    kind = s.string("type", choices=REFERENCE_TYPES)
    if kind == "constant":
        reference: Reference = ConstantReference(value_rad_s=np.deg2rad(s.vector("value_deg_s", length=AXES)))
    elif kind == "sine":
        reference = SineReference(
            amplitude_rad_s=np.deg2rad(s.vector("amplitude_deg_s", length=AXES)),
            frequency_hz=_frequencies(s),
            phase_rad=s.vector("phase_rad", np.zeros(AXES), length=AXES),
        )
    else:
        reference = SquareReference(
            amplitude_rad_s=np.deg2rad(s.vector("amplitude_deg_s", length=AXES)),
            frequency_hz=_frequencies(s),
        )
    s.finish()
    return reference


def _frequencies(s: Section) -> np.ndarray:
    values = s.vector("frequency_hz", length=AXES)
    for i, value in enumerate(values):
        check_number(value, f"scenario.reference.frequency_hz[{i}]", minimum=0.0)
    return values


def _fault(item: object, where: str, motor_count: int) -> Fault:
    s = Section(item, where)
    fault = Fault(
        time_s=s.number("time_s", minimum=0.0),
        motor=s.number("motor", integer=True, minimum=1, maximum=motor_count),
        effectiveness=s.number("effectiveness", minimum=0.0, maximum=1.0),
        ramp_s=s.number("ramp_s", 0.0, minimum=0.0),
    )
    s.finish()
    return fault


def _allocation(s: Section, model: str) -> Allocation:
    allocation = Allocation(
        allocator=s.string("allocator", None, choices=tuple(ALLOCATORS)),
        axes=s.string("axes", "moments_and_thrust" if model == "rigid_body" else "moments", choices=AXES_CHOICES),
        desaturation=s.string("desaturation", "auto", choices=DESATURATION_CHOICES),
    )
    s.finish()
    return allocation


def _controller(s: Section, model: str, frame: Frame) -> ControllerChoice:
    named = s.string("feedback", None, choices=tuple(FEEDBACK_LAWS))
    feedback = named if named is not None else RIGID_BODY_FEEDBACK if model == "rigid_body" else DEFAULT_FEEDBACK
    raw = s.section("parameters", {})
    parameters = {key: raw.number(key) for key in list(raw.keys())}
    raw.finish()
    try:
        check_parameters(feedback, parameters, "scenario.controller.parameters", frame)
    except DesignError as exc:
        raise ConfigError(str(exc)) from exc
    shaping = s.boolean("shaping", True)
    s.finish()
    return ControllerChoice(feedback=feedback, parameters=parameters, shaping=shaping, product_default=named is None)


def _adaptation(s: Section) -> Adaptation:
    enabled = s.boolean("enabled", True)
    raw_eta0 = s.raw("eta0", "max")
    eta0: float | str | None
    if raw_eta0 == "max":
        eta0 = None
    elif raw_eta0 == "auto":
        eta0 = "auto"
    else:
        eta0 = check_number(raw_eta0, "scenario.adaptation.eta0", positive=True)
    raw_R = s.raw("R", 1.0)
    if isinstance(raw_R, list):
        R = s.matrix("R", shape=(AXES, AXES))
    else:
        R = check_number(raw_R, "scenario.adaptation.R", positive=True) * np.eye(AXES)
    adaptation = Adaptation(
        enabled=enabled,
        eta0=eta0,
        eta0_override=s.boolean("eta0_override", False),
        R=R,
        theta_bound=s.number("theta_bound", None, positive=True),
        window_s=_auto_or(s, "window_s", minimum=0.0),
        axis_gain=_axis_gain(s),
        leak_time_s=None if s.raw("leak_time_s", "auto") is None else _auto_or(s, "leak_time_s", positive=True),
        law=s.string("law", "auto", choices=LEARNING_LAWS),
        filter_hz=_auto_or(s, "filter_hz", positive=True),
        adaptation_time_s=_auto_or(s, "adaptation_time_s", positive=True),
        dead_zone_sigmas=_auto_or(s, "dead_zone_sigmas", minimum=0.0),
    )
    s.finish()
    return adaptation


def _auto_or(s: Section, key: str, *, positive: bool = False, minimum: float | None = None) -> float | str:
    """``auto`` or a number (``minimum``/``positive`` as for :meth:`Section.number`)."""
    if s.raw(key, "auto") == "auto":
        return "auto"
    return s.number(key, positive=positive, minimum=minimum)


def _axis_gain(s: Section) -> np.ndarray | str:
    """``adaptation.axis_gain``: ``auto`` or [roll, pitch, yaw], each in (0, 1]."""
    if s.raw("axis_gain", "auto") == "auto":
        return "auto"
    gain = s.vector("axis_gain", length=AXES)
    if not np.all((gain > 0.0) & (gain <= 1.0)):
        raise ConfigError(f"scenario.adaptation.axis_gain: expected numbers in (0, 1], found {gain.tolist()}")
    return gain


#: Longest ``simulation.sample_jitter_s`` (s): sample timing jitter is sub-millisecond, and within a
#: control period at every rate a scenario may ask for (:data:`MAX_RATE_HZ`).
MAX_SAMPLE_JITTER_S = 1.0 / MAX_RATE_HZ


def _simulation(s: Section, frame: Frame) -> SimulationSettings:
    """``simulation:``; the profile ``environment`` gives the default of every key after it (SI inside)."""
    physics_rate_hz = s.number("physics_rate_hz", 1000.0, positive=True)
    profile = environment_profile(s.string("environment", "calm", choices=PROFILES), frame)
    base = profile.environment
    noise_deg_s = s.number("gyro_noise_deg_s", None, minimum=0.0)
    cutoff_hz = s.number("gyro_cutoff_hz", base.gyro_cutoff_hz, minimum=0.0)
    if cutoff_hz >= 0.5 * physics_rate_hz:
        raise ConfigError(f"scenario.simulation.gyro_cutoff_hz: must be below half of physics_rate_hz "
                          f"({0.5 * physics_rate_hz:g} Hz), found {cutoff_hz!r}")
    density = s.number("gyro_noise_density_deg_s_rthz", None, minimum=0.0)
    environment = EnvironmentSettings(
        gyro_noise_density_rad_s_rthz=base.gyro_noise_density_rad_s_rthz if density is None else np.deg2rad(density),
        vibration_rotor_rad_s=_degrees_vector(s, "vibration_rotor_deg_s", base.vibration_rotor_rad_s),
        vibration_blade_pass_rad_s=_degrees_vector(s, "vibration_blade_pass_deg_s", base.vibration_blade_pass_rad_s),
        blade_count=s.number("blade_count", base.blade_count, integer=True, minimum=1),
        turbulence_torque_Nm=_nonnegative_vector(s, "turbulence_torque_Nm", base.turbulence_torque_Nm),
        turbulence_time_s=s.number("turbulence_time_s", base.turbulence_time_s, positive=True),
        cg_offset_m=s.vector("cg_offset_m", base.cg_offset_m, length=AXES),
        gyro_cutoff_hz=cutoff_hz,
        sample_jitter_s=s.number("sample_jitter_s", base.sample_jitter_s, minimum=0.0, maximum=MAX_SAMPLE_JITTER_S),
    )
    settings = SimulationSettings(
        physics_rate_hz=physics_rate_hz,
        gyro_noise_rad_s=profile.gyro_noise_rad_s if noise_deg_s is None else np.deg2rad(noise_deg_s),
        gyro_bias_rad_s=np.deg2rad(s.vector("gyro_bias_deg_s", np.zeros(AXES), length=AXES)),
        accel_noise_m_s2=s.number("accel_noise_m_s2", 0.0, minimum=0.0),
        seed=s.number("seed", 0, integer=True, minimum=0),
        environment=environment,
        gyro_stuck_at_s=s.number("gyro_stuck_at_s", None, minimum=0.0),
    )
    s.finish()
    return settings


def _nonnegative_vector(s: Section, key: str, default: np.ndarray) -> np.ndarray:
    """[x, y, z], each >= 0 (``default`` when absent)."""
    values = s.vector(key, default, length=AXES)
    for i, value in enumerate(values):
        check_number(value, f"scenario.simulation.{key}[{i}]", minimum=0.0)
    return values


def _degrees_vector(s: Section, key: str, default_rad: np.ndarray) -> np.ndarray:
    """[x, y, z] in deg/s in the file, each >= 0, as rad/s (``default_rad`` when absent)."""
    return default_rad if not s.has(key) else np.deg2rad(_nonnegative_vector(s, key, default_rad))
