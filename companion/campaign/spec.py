"""Campaign files: a base scenario and the axes to sweep, validated like scenario files.

::

    base: square_fault                 # scenario name or path (relative to this file), or a mapping
    chunk_size: 500                    # cases per task (fixed: results never depend on workers)
    metrics:
      recovery_threshold_deg_s: 2.0    # recovered once ||e|| stays at or below this ...
      recovery_hold_s: 5.0             # ... for at least the last 5 s of the run
      error_bound_deg_s: 30.0          # within_bounds: ||e|| never above this
    fault:                             # defaults of the swept fault (added to the base faults)
      {motor: 1, effectiveness: 0.5, time_s: 20.0, ramp_s: 0.0}
    grid:                              # every combination, in the order of AXES, last fastest
      vehicle: [paper_hexacopter, hex_x]
      feedback: [reference_model, px4_rate, indi]
      fault_motor: [1, 2, 3, 4, 5, 6]
      allocator: [adaptive, pseudo_inverse, px4]
    random:                            # seeded draws, ``count`` per grid point
      count: 10
      seed: 1
      axes:
        reference_amplitude_deg_s: {uniform: [2.0, 10.0]}
        fault_motor: {integers: [1, 6]}
        model: {choice: [linear, rigid_body]}

Case i is grid point ``i // count``, draw ``i % count``. The axes are :data:`AXES`.

``feedback`` sets the case's ``controller.feedback`` (a name in :data:`mixers.feedback.FEEDBACK_LAWS`);
the base's ``controller.parameters`` may name parameters of any swept law (their names are the
autopilots', so each belongs to one law) and each case gets those of its own law. Unswept, the
``feedback`` column holds the base's resolved law (a rigid-body base that names none flies
:data:`mixers.scenario.RIGID_BODY_FEEDBACK`).

``allocator`` takes any registered allocator (:data:`mixers.allocation.ALLOCATORS`): the ones with a
batch form (:data:`mixers.batch.BATCH_ALLOCATORS`) fly in batches, the autopilots' (``px4``,
``ardupilot``, ``wls``, ...) one case at a time through :func:`companion.simulation.simulate`
(:mod:`companion.campaign.runner`), with the same figures. Unswept, it is the base's
``allocation.allocator``, else ``adaptive`` (``pseudo_inverse`` with ``adaptation.enabled: false``),
not the feedback law's own.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from mixers.allocation import ALLOCATORS
from mixers.batch import BATCH_ALLOCATORS
from mixers.errors import ConfigError, DesignError
from mixers.feedback import FEEDBACK_LAWS
from mixers.fields import Section, check_number, load_yaml_mapping
from mixers.references import ConstantReference
from mixers.scenario import MODELS, Allocation, Fault, Scenario, resolve_scenario_path, scenario_from_mapping
from mixers.virtual_inputs import AXES_CHOICES

FAULT_AXES = {"fault_motor": "motor", "fault_effectiveness": "effectiveness", "fault_time_s": "time_s",
              "fault_ramp_s": "ramp_s"}
DEFAULT_CHUNK_SIZE = 500
#: Allocators a campaign accepts: those with a batch form first, then the ones flown one case at a time.
CAMPAIGN_ALLOCATORS = (*BATCH_ALLOCATORS, *(name for name in ALLOCATORS if name not in BATCH_ALLOCATORS))


def _text(choices: tuple[str, ...] | None = None) -> Callable[[Any, str], Any]:
    def check(value: Any, where: str) -> Any:
        if not isinstance(value, str) or not value:
            raise ConfigError(f"{where}: expected a non-empty string, found {value!r}")
        if choices is not None and value not in choices:
            raise ConfigError(f"{where}: '{value}' is not one of {', '.join(choices)}")
        return value
    return check


def _number(below: float | None = None, **limits: Any) -> Callable[[Any, str], Any]:
    def check(value: Any, where: str) -> Any:
        number = check_number(value, where, **limits)
        if below is not None and number >= below:
            raise ConfigError(f"{where}: must be < {below}, found {value!r}")
        return number
    return check


#: Axis name -> validator of one value. Axis names are also the result table's column names.
AXES: dict[str, Callable[[Any, str], Any]] = {
    "vehicle": _text(),
    "model": _text(MODELS),
    "feedback": _text(tuple(FEEDBACK_LAWS)),
    "allocator": _text(CAMPAIGN_ALLOCATORS),
    "allocation_axes": _text(AXES_CHOICES),
    "fault_motor": _number(integer=True, minimum=1),
    "fault_effectiveness": _number(minimum=0.0, maximum=1.0),
    "fault_time_s": _number(minimum=0.0),
    "fault_ramp_s": _number(minimum=0.0),
    "reference_amplitude_deg_s": _number(minimum=0.0),
    "reference_frequency_hz": _number(minimum=0.0),
    "eta0_fraction": _number(positive=True, below=1.0),
}
#: Axes whose values are names (drawn at random only by ``choice``).
TEXT_AXES = ("vehicle", "model", "feedback", "allocator", "allocation_axes")
#: Axes that are always table columns (their value comes from the base when not swept).
IDENTITY_AXES = ("vehicle", "model", "allocator", "allocation_axes", "feedback")


@dataclass(frozen=True, kw_only=True, slots=True)
class Metrics:
    recovery_threshold_rad_s: float
    recovery_hold_s: float
    error_bound_rad_s: float


@dataclass(frozen=True, kw_only=True, slots=True)
class CampaignSpec:
    """A validated campaign: the base scenario mapping and one value per case for every axis.

    Attributes
    ----------
    columns : dict axis -> ndarray (cases,)
        Swept axes, the identity axes and, with a swept fault, every ``fault_*`` axis.
    swept : tuple of str
        Axes named in ``grid`` or ``random``.
    bases : dict (vehicle, model, feedback) -> Scenario
        The base scenario loaded through :func:`mixers.scenario.scenario_from_mapping`, with the
        feedback law of the key (its resolved name).
    """

    name: str
    source: str
    digest: str
    base_mapping: dict[str, Any]
    base_dir: str
    chunk_size: int
    metrics: Metrics
    has_fault: bool
    columns: dict[str, np.ndarray]
    swept: tuple[str, ...]
    bases: dict[tuple[str, str, str], Scenario]

    @property
    def case_count(self) -> int:
        return len(self.columns["vehicle"])

    def value(self, axis: str, case: int) -> Any:
        value = self.columns[axis][case]
        return value.item() if isinstance(value, np.generic) else value

    def check_case(self, case: int) -> None:
        if not 0 <= case < self.case_count:
            raise ConfigError(f"--case: {case} is outside 0..{self.case_count - 1} ({self.source})")

    def scenario(self, case: int) -> Scenario:
        """Case ``case`` as a :class:`Scenario` (eta0 of an ``eta0_fraction`` case: see :meth:`mapping`)."""
        base = self.bases[(self.value("vehicle", case), self.value("model", case), self.value("feedback", case))]
        changes: dict[str, Any] = {"name": f"{self.name}_case{case}"}
        reference = base.reference
        if "reference_amplitude_deg_s" in self.columns:
            amplitude = np.deg2rad(np.array([self.value("reference_amplitude_deg_s", case)] * 3, dtype=float))
            field = "value_rad_s" if isinstance(reference, ConstantReference) else "amplitude_rad_s"
            reference = dataclasses.replace(reference, **{field: amplitude})  # type: ignore[type-var]
        if "reference_frequency_hz" in self.columns:
            frequency = np.array([self.value("reference_frequency_hz", case)] * 3, dtype=float)
            reference = dataclasses.replace(reference, frequency_hz=frequency)  # type: ignore[type-var]
        changes["reference"] = reference
        if self.has_fault:
            fault = Fault(**{key: self.value(axis, case) for axis, key in FAULT_AXES.items()})
            if fault.motor > base.frame.motor_count:
                raise ConfigError(f"{self.source}: case {case}: fault_motor {fault.motor} does not exist on "
                                  f"'{base.vehicle}' ({base.frame.motor_count} motors)")
            changes["faults"] = (*base.faults, fault)
        allocator = self.value("allocator", case)
        changes["allocation"] = Allocation(allocator=allocator, axes=self.value("allocation_axes", case))
        changes["adaptation"] = dataclasses.replace(base.adaptation, enabled=allocator != "pseudo_inverse")
        return dataclasses.replace(base, **changes)

    def eta0_fraction(self, case: int) -> float:
        return float(self.value("eta0_fraction", case)) if "eta0_fraction" in self.columns else math.nan

    def mapping(self, case: int) -> dict[str, Any]:
        """Case ``case`` as an ordinary scenario mapping (what ``--scenario-out`` writes).

        An ``eta0_fraction`` case gets the number ``fraction * eta0_max`` of its own design.
        """
        mapping = copy.deepcopy(self.base_mapping)
        mapping["vehicle"] = self.value("vehicle", case)
        mapping["model"] = self.value("model", case)
        reference = mapping["reference"]
        if "reference_amplitude_deg_s" in self.columns:
            key = "value_deg_s" if reference.get("type") == "constant" else "amplitude_deg_s"
            reference[key] = [float(self.value("reference_amplitude_deg_s", case))] * 3
        if "reference_frequency_hz" in self.columns:
            reference["frequency_hz"] = [float(self.value("reference_frequency_hz", case))] * 3
        if self.has_fault:
            fault = {key: self.value(axis, case) for axis, key in FAULT_AXES.items()}
            mapping["faults"] = [*mapping.get("faults", []), fault]
        if "feedback" in self.swept:
            mapping["controller"] = controller_mapping(mapping.get("controller"), self.value("feedback", case))
        allocator = self.value("allocator", case)
        mapping["allocation"] = {"allocator": allocator, "axes": self.value("allocation_axes", case)}
        adaptation = mapping.setdefault("adaptation", {})
        adaptation["enabled"] = allocator != "pseudo_inverse"
        fraction = self.eta0_fraction(case)
        if allocator == "adaptive" and not math.isnan(fraction):
            scenario = self.scenario(case)
            adaptation["eta0"] = fraction * scenario.virtual_inputs(scenario.design()).eta0_max
            adaptation.pop("eta0_override", None)
        return mapping

    def scenario_yaml(self, case: int) -> str:
        header = f"# case {case} of campaign {self.source} (written by companion campaign --scenario-out)\n"
        return header + yaml.safe_dump(self.mapping(case), sort_keys=False, default_flow_style=None)


def controller_mapping(base: Any, feedback: str) -> Any:
    """The base's ``controller:`` mapping with ``feedback`` and only that law's ``parameters``.

    Parameters are named as the autopilots name them (``MC_ROLLRATE_P``, ``ATC_RAT_RLL_P``, ...), so a
    base swept over several laws may hold the parameters of each; a malformed section is returned
    as it is, for the scenario loader to report.
    """
    if base is None:
        base = {}
    if not isinstance(base, dict):
        return base
    controller = {**copy.deepcopy(base), "feedback": feedback}
    parameters = controller.get("parameters")
    if isinstance(parameters, dict):
        known = FEEDBACK_LAWS[feedback].defaults
        controller["parameters"] = {key: value for key, value in parameters.items() if key in known}
    return controller


def load_campaign(path: str | Path) -> CampaignSpec:
    """Read and validate a campaign file (errors name the file and the key)."""
    path = Path(path)
    mapping = load_yaml_mapping(path, "campaign")
    where = f"campaign '{path}'"
    s = Section(mapping, where)
    base_mapping, base_text = _base(s, path.parent, where)
    chunk_size = s.number("chunk_size", DEFAULT_CHUNK_SIZE, integer=True, minimum=1)
    metrics_section = s.section("metrics", {})
    metrics = Metrics(
        recovery_threshold_rad_s=math.radians(metrics_section.number("recovery_threshold_deg_s", 2.0, minimum=0.0)),
        recovery_hold_s=metrics_section.number("recovery_hold_s", 5.0, minimum=0.0),
        error_bound_rad_s=math.radians(metrics_section.number("error_bound_deg_s", 30.0, positive=True)),
    )
    metrics_section.finish()
    fault_defaults = _fault_defaults(s, where)
    grid = _grid(s.section("grid", {}))
    count, random_axes = _random(s, where)
    s.finish()
    swept = (*grid, *random_axes)
    duplicate = set(grid) & set(random_axes)
    if duplicate:
        raise ConfigError(f"{where}: axis '{sorted(duplicate)[0]}' is in both grid and random")
    points = list(itertools.product(*grid.values())) or [()]
    cases = len(points) * count
    if cases == 0:
        raise ConfigError(f"{where}.grid: an axis has no values, so there are no cases")
    columns: dict[str, np.ndarray] = {}
    for i, axis in enumerate(grid):
        columns[axis] = np.repeat(np.array([p[i] for p in points]), count)
    columns.update({axis: draw(cases) for axis, draw in random_axes.items()})
    has_fault = fault_defaults is not None or any(axis in columns for axis in FAULT_AXES)
    base_fault = fault_defaults or {}
    allocation = base_mapping.get("allocation") or {}
    enabled = (base_mapping.get("adaptation") or {}).get("enabled", True)
    defaults = {
        "vehicle": base_mapping.get("vehicle"),
        "model": base_mapping.get("model", "linear"),
        "allocator": allocation.get("allocator", "adaptive") if enabled else "pseudo_inverse",
        "allocation_axes": allocation.get("axes", "moments"),
    }
    for axis in (*IDENTITY_AXES, *(FAULT_AXES if has_fault else ())):
        if axis in columns or axis == "feedback":  # the feedback law resolved by the base scenario, below
            continue
        value = defaults[axis] if axis in defaults else base_fault.get(FAULT_AXES[axis])
        if value is None:
            raise ConfigError(f"{where}.fault.{FAULT_AXES[axis]}: missing (needed: the fault is swept, "
                              f"but '{axis}' is in neither grid nor random)")
        columns[axis] = np.repeat(np.array([value]), cases)
    if "feedback" in columns:
        _check_parameters(base_mapping, sorted(set(columns["feedback"].tolist())), where)
    bases = _base_scenarios(base_mapping, path.parent, columns, where)
    if "feedback" not in columns:
        resolved = {(vehicle, model): feedback for vehicle, model, feedback in bases}
        columns["feedback"] = np.array([resolved[key] for key in zip(columns["vehicle"].tolist(),
                                                                     columns["model"].tolist(), strict=True)])
    reference_type = base_mapping.get("reference", {}).get("type")
    if "reference_frequency_hz" in columns and reference_type == "constant":
        raise ConfigError(f"{where}: reference_frequency_hz is swept but the base reference is constant")
    digest = hashlib.sha256(path.read_bytes() + base_text.encode()).hexdigest()
    spec = CampaignSpec(
        name=path.stem, source=str(path), digest=digest, base_mapping=base_mapping, base_dir=str(path.parent),
        chunk_size=chunk_size, metrics=metrics, has_fault=has_fault, columns=columns, swept=swept, bases=bases,
    )
    if has_fault:
        motors = np.array([bases[key].frame.motor_count for key in zip(
            columns["vehicle"].tolist(), columns["model"].tolist(), columns["feedback"].tolist(), strict=True)])
        bad = np.flatnonzero(columns["fault_motor"] > motors)
        if len(bad):
            spec.scenario(int(bad[0]))  # raises, naming the case
    return spec


def _base(s: Section, folder: Path, where: str) -> tuple[dict[str, Any], str]:
    raw = s.raw("base")
    if isinstance(raw, str):
        candidate = folder / raw
        path = candidate if candidate.is_file() else resolve_scenario_path(raw)
        mapping = load_yaml_mapping(path, "scenario")
        text = path.read_text(encoding="utf-8")
        folder = path.parent
    elif isinstance(raw, dict):
        mapping, text = copy.deepcopy(raw), ""
    else:
        raise ConfigError(f"{where}.base: expected a scenario name, a path or a mapping, found {raw!r}")
    # A vehicle file next to the base scenario: write its absolute path so that a case file works anywhere.
    vehicle = mapping.get("vehicle")
    if isinstance(vehicle, str) and vehicle.endswith((".yaml", ".yml")) and (folder / vehicle).is_file():
        mapping["vehicle"] = str((folder / vehicle).resolve())
    return mapping, text


def _fault_defaults(s: Section, where: str) -> dict[str, Any] | None:
    if not s.has("fault"):
        return None
    section = s.section("fault")
    values = {}
    for axis, key in FAULT_AXES.items():
        raw = section.raw(key, 0.0 if key == "ramp_s" else None)
        if raw is not None:
            values[key] = AXES[axis](raw, f"{where}.fault.{key}")
    section.finish()
    return values


def _grid(section: Section) -> dict[str, list[Any]]:
    grid: dict[str, list[Any]] = {}
    for axis, check in AXES.items():
        if section.has(axis):
            where = f"{section._where}.{axis}"  # same wording as Section's own errors
            values = section.sequence(axis)
            if not values:
                raise ConfigError(f"{where}: expected at least one value, found []")
            grid[axis] = [check(v, f"{where}[{i}]") for i, v in enumerate(values)]
    section.finish()
    return grid


def _random(s: Section, where: str) -> tuple[int, dict[str, Callable[[int], np.ndarray]]]:
    if not s.has("random"):
        return 1, {}
    section = s.section("random")
    count = section.number("count", integer=True, minimum=1)
    seed = section.number("seed", 0, integer=True, minimum=0)
    axes_section = section.section("axes")
    draws: dict[str, Callable[[int], np.ndarray]] = {}
    for index, axis in enumerate(a for a in AXES if axes_section.has(a)):
        draws[axis] = _distribution(axes_section.section(axis), axis, seed, index)
    axes_section.finish()
    section.finish()
    return count, draws


def _distribution(s: Section, axis: str, seed: int, index: int) -> Callable[[int], np.ndarray]:
    """``{uniform: [lo, hi]}``, ``{integers: [lo, hi]}`` (inclusive) or ``{choice: [...]}``; each
    axis draws from its own stream ``(seed, index)``, so adding an axis leaves the others alone."""
    where = s._where
    check = AXES[axis]
    kinds = [k for k in ("uniform", "integers", "choice") if s.has(k)]
    s.finish()
    if len(kinds) != 1:
        raise ConfigError(f"{where}: expected exactly one of uniform, integers, choice")
    kind = kinds[0]
    if axis in TEXT_AXES and kind != "choice":
        raise ConfigError(f"{where}: {axis} takes names: use choice, not {kind}")
    values = s.sequence(kind)
    if kind == "choice":
        options = [check(v, f"{where}.choice[{i}]") for i, v in enumerate(values)]
        if not options:
            raise ConfigError(f"{where}.choice: expected at least one value, found []")
        return lambda n: np.array(options)[np.random.default_rng([seed, index]).integers(len(options), size=n)]
    if len(values) != 2:
        raise ConfigError(f"{where}.{kind}: expected [low, high], found {values!r}")
    low, high = (check(v, f"{where}.{kind}[{i}]") for i, v in enumerate(values))
    if not low <= high:
        raise ConfigError(f"{where}.{kind}: low {low!r} is above high {high!r}")
    if kind == "uniform" and axis == "fault_motor":
        raise ConfigError(f"{where}: fault_motor is a motor number: use integers or choice, not uniform")
    if kind == "integers":
        if isinstance(low, float) or isinstance(high, float):
            low, high = (check_number(v, f"{where}.integers[{i}]", integer=True) for i, v in enumerate(values))
        return lambda n: np.random.default_rng([seed, index]).integers(low, high, size=n, endpoint=True)
    return lambda n: np.random.default_rng([seed, index]).uniform(low, high, size=n)


def _check_parameters(base_mapping: dict[str, Any], laws: list[str], where: str) -> None:
    """Refuse a base ``controller.parameters`` entry that belongs to none of the swept feedback ``laws``."""
    controller = base_mapping.get("controller")
    parameters = controller.get("parameters") if isinstance(controller, dict) else None
    if not isinstance(parameters, dict):
        return
    for key in parameters:
        if not any(key in FEEDBACK_LAWS[law].defaults for law in laws):
            raise ConfigError(f"{where}.base.controller.parameters.{key}: not a parameter of any swept feedback "
                              f"law ({', '.join(laws)})")


def _base_scenarios(base_mapping: dict[str, Any], folder: Path, columns: dict[str, np.ndarray],
                    where: str) -> dict[tuple[str, str, str], Scenario]:
    """One scenario per (vehicle, model, feedback) of the cases, keyed by the law it resolved to
    (the base's own when ``feedback`` is not swept)."""
    swept = "feedback" in columns
    laws = columns["feedback"].tolist() if swept else [None] * len(columns["vehicle"])
    bases = {}
    for vehicle, model, feedback in sorted(set(zip(columns["vehicle"].tolist(), columns["model"].tolist(), laws,
                                                   strict=True))):
        mapping = {**base_mapping, "vehicle": vehicle, "model": model}
        label = f"vehicle '{vehicle}', model '{model}'"
        if feedback is not None:
            mapping["controller"] = controller_mapping(base_mapping.get("controller"), feedback)
            label += f", feedback '{feedback}'"
        try:
            scenario = scenario_from_mapping(mapping, name=f"{vehicle}_{model}", base_dir=folder)
        except (ConfigError, DesignError) as exc:
            raise ConfigError(f"{where}: base scenario with {label}: {exc}") from exc
        bases[(vehicle, model, scenario.control.feedback)] = scenario
    return bases
