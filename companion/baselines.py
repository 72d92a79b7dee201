"""The same run flown by the controllers a user would otherwise fly: ``simulate --json``'s ``baselines``.

Each baseline is the scenario with another controller and everything else kept (the plant, its noise draws:
a plant's random streams are seeded by the scenario and drawn every step whatever the control, the faults,
the reference and its desired response):

- ``px4_rate``: PX4's rate controller and allocator as they are, stock gains (docs/baselines.md);
- ``px4_rate_matched``: the same with gains matched to the reference model's bandwidth
  (:func:`mixers.feedback.px4_rate.bandwidth_matched_parameters`, ``omega_m`` per axis the norm of the
  model's row); the comparisons take the better of the two (baselines.md 5.1, B1);
- ``indi``: INDI with Paparazzi's WLS priority allocation, nominal effectiveness;
- ``oracle``: the scenario's own feedback law with the pseudo-inverse of the true effectiveness, the bound
  no allocation can beat (baselines.md's R1).

Every run, the product's included, is measured the same way (:func:`true_rate_metrics`): the true body rates
against the desired response (the reference model's ``x_r``, which every law is steered to,
:mod:`mixers.feedback.shaping`), before and after the first fault, and the tilt. The baselines fly without
the service's sample gate and monitor (they are the autopilots' own controllers); the product flies the live
chain (:func:`companion.simulation.simulate`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from types import MappingProxyType

import numpy as np

from mixers.allocation.px4_mixer import px4_mix
from mixers.feedback.px4_rate import bandwidth_matched_parameters
from mixers.fields import load_yaml_mapping
from mixers.scenario import Allocation, ControllerChoice, Scenario, resolve_scenario_path, scenario_from_mapping

from .simulation import simulate
from .trajectory import Trajectory

#: Rates beyond this (rad/s) count as a diverged run: the vehicle is tumbling.
DIVERGED_RATE_RAD_S = 20.0


def _px4(scenario: Scenario) -> Scenario:
    return dataclasses.replace(scenario, control=ControllerChoice(feedback="px4_rate", product_default=False),
                               allocation=dataclasses.replace(scenario.allocation, allocator=None))


def _px4_matched(scenario: Scenario) -> Scenario:
    omega = np.linalg.norm(scenario.continuous_A, axis=1)
    parameters = bandwidth_matched_parameters(scenario.frame, px4_mix(scenario.frame).torque_units_Nm, omega)
    return dataclasses.replace(_px4(scenario), control=ControllerChoice(
        feedback="px4_rate", parameters=parameters, product_default=False))


def _indi(scenario: Scenario) -> Scenario:
    return dataclasses.replace(scenario, control=ControllerChoice(feedback="indi", product_default=False),
                               allocation=dataclasses.replace(scenario.allocation, allocator=None))


def _oracle(scenario: Scenario) -> Scenario:
    allocation: Allocation = dataclasses.replace(scenario.allocation, allocator="oracle")
    return dataclasses.replace(scenario, allocation=allocation)


#: Baseline name -> the scenario it flies.
BASELINES: Mapping[str, Callable[[Scenario], Scenario]] = MappingProxyType({
    "px4_rate": _px4,
    "px4_rate_matched": _px4_matched,
    "indi": _indi,
    "oracle": _oracle,
})


def first_fault_s(scenario: Scenario) -> float | None:
    return min((fault.time_s for fault in scenario.faults), default=None)


def true_rate_metrics(trajectory: Trajectory, fault_s: float | None) -> dict[str, object]:
    """RMS of ``||w - x_d||`` (rad/s) over the run and before/after ``fault_s``, the largest tilt (deg) over the
    run and after the fault, and whether the run diverged (a non-finite or > 20 rad/s true rate)."""
    rates = trajectory.true_rates_rad_s
    if rates is None or not np.any(np.isfinite(rates)):
        rates = trajectory.x  # a plant without true rates: the measured ones
    error = np.linalg.norm(rates - trajectory.x_r, axis=1)
    diverged = bool(not np.all(np.isfinite(error)) or np.nanmax(np.linalg.norm(rates, axis=1)) > DIVERGED_RATE_RAD_S)

    def rms(mask: np.ndarray) -> float | None:
        return float(np.sqrt(np.mean(error[mask] ** 2))) if np.any(mask) and not diverged else None

    after = np.ones(len(error), dtype=bool) if fault_s is None else trajectory.t_s >= fault_s
    tilt = None if trajectory.tilt_rad is None else np.rad2deg(trajectory.tilt_rad)
    metrics: dict[str, object] = {
        "diverged": diverged,
        "rms_rad_s": rms(np.ones(len(error), dtype=bool)),
        "rms_before_fault_rad_s": None if fault_s is None else rms(~after),
        "rms_after_fault_rad_s": rms(after),
    }
    if tilt is not None and np.all(np.isfinite(tilt)):
        metrics["max_tilt_deg"] = float(tilt.max())
        metrics["max_tilt_after_fault_deg"] = float(tilt[after].max()) if np.any(after) else None
    return metrics


def fly_baselines(scenario: Scenario, names: tuple[str, ...] = tuple(BASELINES)) -> dict[str, dict[str, object]]:
    """Each baseline's :func:`true_rate_metrics` for ``scenario`` (the rigid body; see the module docstring)."""
    fault_s = first_fault_s(scenario)
    results: dict[str, dict[str, object]] = {}
    for name in names:
        variant = BASELINES[name](scenario)
        with np.errstate(all="ignore"):  # a diverging baseline overflows: it is reported, not raised
            trajectory = simulate(variant, live_chain=False)
        results[name] = {"controller": f"{variant.control.feedback} + {variant.allocator_name}",
                         **true_rate_metrics(trajectory, fault_s)}
    return results


def ratio(product: Mapping[str, object], baseline: Mapping[str, object], key: str) -> float | None:
    """``product[key] / baseline[key]`` (None when either is missing or the baseline's is 0)."""
    a, b = product.get(key), baseline.get(key)
    if not isinstance(a, float) or not isinstance(b, float) or b == 0.0 or not math.isfinite(b):
        return None
    return a / b


def best_px4(baselines: Mapping[str, Mapping[str, object]], key: str) -> Mapping[str, object]:
    """The better on ``key`` of PX4's stock and bandwidth-matched gains (the issue's "best PX4"); a diverged run
    or a missing figure counts as worse."""
    runs = [baselines[name] for name in ("px4_rate", "px4_rate_matched") if name in baselines]
    flown = [run for run in runs if not run["diverged"] and isinstance(run.get(key), float)]
    return min(flown, key=lambda run: float(run[key])) if flown else runs[0]  # type: ignore[arg-type]


def noise_case(name: str, *, motor: int | None = None, seed: int = 0, noise: str | float = 0.0,
               fault: bool = True, cg_offset_m: float = 0.0, duration_s: float | None = None) -> Scenario:
    """Shipped scenario ``name`` varied as the comparisons vary it (benchmarks/noise_grid.py, the tests).

    ``motor``: the scenario's first fault (its time and effectiveness) moved to this motor (1-based), the other
    faults dropped; ``fault=False`` drops them all. ``noise``: white gyro noise in deg/s (a number) or the name
    of an environment profile. ``cg_offset_m`` moves the centre of gravity along x (a pure moment
    disturbance); ``duration_s`` shortens the run.
    """
    path = resolve_scenario_path(name)
    mapping = load_yaml_mapping(path, "scenario")
    faults = mapping.get("faults", [])
    if not fault:
        mapping["faults"] = []
    elif motor is not None and faults:
        mapping["faults"] = [{**faults[0], "motor": motor}]
    simulation = {**mapping.get("simulation", {}), "seed": seed}
    try:
        simulation["gyro_noise_deg_s"] = float(noise)
    except ValueError:
        simulation["environment"] = str(noise)
    if cg_offset_m:
        simulation["cg_offset_m"] = [cg_offset_m, 0.0, 0.0]
    mapping["simulation"] = simulation
    if duration_s is not None:
        mapping["duration_s"] = duration_s
    return scenario_from_mapping(mapping, name=name, base_dir=path.parent)


def compare(scenario: Scenario, names: tuple[str, ...] = tuple(BASELINES)) -> dict[str, object]:
    """``{"product": metrics, "baselines": {name: metrics}}``: the scenario flown by its own controller through
    the live chain and by each baseline, all measured by :func:`true_rate_metrics`."""
    with np.errstate(all="ignore"):
        trajectory = simulate(scenario)
    return {"product": true_rate_metrics(trajectory, first_fault_s(scenario)),
            "baselines": fly_baselines(scenario, names)}
