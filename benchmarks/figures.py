"""Every deterministic figure the documents quote, re-computed, with the text it appears as (issue 26).

    .venv/bin/python benchmarks/figures.py [--cheap] [--doc PATH] [--check]

Each row of :data:`FIGURES` is ``(document, text, source)``: ``source()`` computes the values and
``text.format(*values)`` (see :class:`Formatter` for the two extra format types) is the text as the document
prints it, at its printed precision. The script prints every figure with its document and whether the text
is there (whitespace runs compare as one space, so a figure may span a line break); ``--check`` exits 1
when one is not. ``--cheap`` runs only the sources marked :func:`cheap` (a few seconds in all:
``tests/test_figures.py`` runs them); the others fly simulations or read the flight logs (about half an hour
on the project's two cores).

To register a figure: write (or reuse) a source, a function without arguments returning a tuple of values
(decorate it with :func:`cheap` or :func:`costly`; results are cached, so sources can share a simulation),
and add one row ``(document, text with {} fields, source)``.

Only deterministic figures belong here: seeded simulations, designs, the flight logs of ``tests/data``.
Timing figures (``companion bench``, ``benchmarks/bench_campaign.py``) depend on the machine; the documents
label them with the machine and the date instead.

The figures of docs/thrust_allocation.md are those of the controller that document derives: the paper's
reference-model feedback with the reference model of its Section IV (``A_m`` below), the learning law
written in each row (``windowed`` (10w), the one-step law (10') or the paper's (10)) and clipped commands;
:func:`pinned` builds that controller from the shipped scenario files (which fly INDI with the filtered
law (10f) by default now, and an autopilot-bandwidth reference model).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import math
import re
import string
import sys
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from companion.identify import read_log
from companion.identify.estimator import Estimate, identify, relative
from companion.identify.report import weakest_motor
from companion.simulation import simulate
from companion.trajectory import run_summary
from mixers.allocation.ardupilot_matrix import ardupilot_torque_units
from mixers.allocation.noise_robust import auto_axis_gain, auto_noise_robustness
from mixers.allocation.px4_mixer import px4_mix
from mixers.fields import load_yaml_mapping
from mixers.filters import prewarped_butterworth2
from mixers.geometry import effectiveness_matrix, hover_speed_squared, load_frame
from mixers.plants import RigidBodyPlant
from mixers.plants.environment import environment_profile
from mixers.scenario import Scenario, load_scenario, resolve_scenario_path, scenario_from_mapping
from mixers.spectra import gyro_figures
from mixers.virtual_inputs import thrust_inputs

REPO = Path(__file__).resolve().parents[1]
README, REFERENCE, THRUST = "README.md", "docs/reference.md", "docs/thrust_allocation.md"
ENVIRONMENT, IDENTIFY = "docs/environment.md", "docs/identify.md"

#: The paper's reference model (Section IV), with which docs/thrust_allocation.md was measured.
PAPER_A_M = [[-0.5, -2.0, 0.0], [2.0, -0.5, 0.0], [0.0, 0.0, -0.1]]
HOVERS = ("hover_motor_fault", "hover_motor_fault_hex_x")  # paper_hexacopter at 100 Hz, hex_x at 400 Hz
SQUARES = ("square_fault_rigid_body", "square_fault_rigid_body_hex_x")
FAULT = 0.65  # the hover test: one motor at 65 % from 5 s


# --------------------------------------------------------------------------------------------- framework

class Formatter(string.Formatter):
    """``str.format`` with three more types: ``{:.2m}`` short scientific (``1.7e-6``, ``8.349e5``: no ``+`` and
    no leading zero in the exponent), ``{:.2p}`` that many significant digits, positional (``0.0021``), and
    ``{:.1r}`` a range ``(low, high)`` in the high end's power of ten (``3.5-3.8e-4``)."""

    def format_field(self, value: Any, format_spec: str) -> str:
        if format_spec.endswith("r"):
            low, high = value
            power = math.floor(math.log10(abs(high)))
            decimals = format_spec[1:-1] or "1"
            return f"{low / 10**power:.{decimals}f}-{high / 10**power:.{decimals}f}e{power}"
        if format_spec.endswith("m"):
            mantissa, exponent = f"{float(value):{format_spec[:-1]}e}".split("e")
            return f"{mantissa}e{int(exponent)}"
        if format_spec.endswith("p"):
            digits = int(format_spec[1:-1]) if format_spec[1:-1] else 2
            magnitude = math.floor(math.log10(abs(value))) if value else 0
            return f"{value:.{max(0, digits - 1 - magnitude)}f}"
        return super().format_field(value, format_spec)


FORMAT = Formatter()
Source = Callable[[], tuple[Any, ...]]


class CostlyFigure(Exception):
    """Raised by a :func:`costly` source while only the cheap ones may run."""


_ONLY_CHEAP = {"now": False}  # set by render()


def cheap(source: Callable[[], Any]) -> Source:
    """A source of the quick subset (at most a few seconds): cached, its value a tuple. A row's source may
    also be a lambda over other sources: it is cheap unless it calls a costly one."""

    @functools.cache
    def run() -> tuple[Any, ...]:
        value = source()
        return value if isinstance(value, tuple) else (value,)

    run.__name__ = run.__qualname__ = source.__name__
    run.__doc__ = source.__doc__
    return run


def costly(source: Callable[[], Any]) -> Source:
    """A source that flies long simulations or reads the flight logs: cached, its value a tuple; left out with
    ``--cheap``."""
    cached = cheap(source)

    def run() -> tuple[Any, ...]:
        if _ONLY_CHEAP["now"]:
            raise CostlyFigure(source.__name__)
        return cached()

    run.__name__ = run.__qualname__ = source.__name__
    run.__doc__ = source.__doc__
    return run


def normalised(text: str) -> str:
    return re.sub(r"\s+", " ", text)


def render(text: str, source: Source, *, only_cheap: bool = False) -> str | None:
    """``text`` with the values of ``source`` (None: the source is costly and ``only_cheap``)."""
    _ONLY_CHEAP["now"] = only_cheap
    try:
        values = source()
    except CostlyFigure:
        return None
    finally:
        _ONLY_CHEAP["now"] = False
    return FORMAT.format(text, *values)


def document_text(document: str) -> str:
    return normalised((REPO / document).read_text(encoding="utf-8"))


# --------------------------------------------------------------------------------------------- flying

def mapping_of(name: str) -> dict[str, Any]:
    return load_yaml_mapping(resolve_scenario_path(name), "scenario")


def pinned(name: str, *, axes: str = "moments_and_thrust", law: str = "windowed", enabled: bool = True,
           eta0: str | float = "auto", model: str | None = None, motor: int | None = 1, effectiveness: bool = True,
           noise_deg_s: float = 0.0, seed: int = 1, duration_s: float | None = None, paper_reference: bool = True,
           eta0_fraction: float | None = None) -> Scenario:
    """The shipped scenario ``name`` flown by the controller of docs/thrust_allocation.md (module docstring).

    ``law``: ``windowed`` (10w), ``one_step`` (10') or ``paper`` (10); ``enabled=False`` the pseudo-inverse;
    ``motor``: which motor drops to 65 % at 5 s on the hover scenarios (None: no fault); ``effectiveness``
    False: no degradation; ``noise_deg_s``: white gyro noise (1 sigma) with ``seed``."""
    mapping = mapping_of(name)
    if model is not None:
        mapping["model"] = model
    if duration_s is not None:
        mapping["duration_s"] = duration_s
    mapping["controller"] = {"feedback": "reference_model"}
    if paper_reference:
        mapping["reference_model"] = {"continuous_A": PAPER_A_M}
    if name in HOVERS:
        mapping["faults"] = [] if motor is None else [{"time_s": 5.0, "motor": motor, "effectiveness": FAULT}]
    if not effectiveness:
        mapping.pop("effectiveness", None)
        mapping["faults"] = []
    allocation: dict[str, Any] = {"axes": axes, "desaturation": "clip"}
    adaptation: dict[str, Any] = {"R": 1.0, "enabled": enabled}
    if enabled:
        allocation["allocator"] = "adaptive"
        adaptation["eta0"] = eta0
        adaptation["law"] = {"windowed": "windowed", "one_step": "windowed", "paper": "paper"}[law]
        if law == "one_step":
            adaptation.update(window_s=0.0, axis_gain=[1.0, 1.0, 1.0], leak_time_s=None)
    mapping["allocation"], mapping["adaptation"] = allocation, adaptation
    simulation = dict(mapping.get("simulation") or {})
    if noise_deg_s:
        simulation.update(gyro_noise_deg_s=noise_deg_s, seed=seed)
    mapping["simulation"] = simulation
    scenario = scenario_from_mapping(mapping, name=name, base_dir=resolve_scenario_path(name).parent)
    if eta0_fraction is not None:  # a fraction of the dead-beat rate
        rate = scenario.learning_rate(scenario.design())
        scenario = dataclasses.replace(scenario, adaptation=dataclasses.replace(
            scenario.adaptation, eta0=eta0_fraction * rate, eta0_override=False))
    return scenario


def flown(scenario: Scenario, chain: bool = True) -> dict[str, Any]:
    """``simulate --json``'s figures of ``scenario`` (``theta_norm``: ||theta_hat||_F per step); ``chain=False``:
    the law alone, without the live chain's sample gate and adaptation monitor."""
    design = scenario.design()
    controller = scenario.controller(design)
    trajectory = simulate(scenario, design=design, controller=controller, live_chain=chain)
    summary = run_summary(trajectory, scenario, controller)
    summary["theta_norm"] = np.linalg.norm(trajectory.theta_hat, axis=(1, 2))
    summary["error_norm"] = trajectory.error_norm_rad_s
    summary["t_s"] = trajectory.t_s
    return summary


@functools.cache
def fly(name: str, chain: bool = True, **options: Any) -> dict[str, Any]:
    """:func:`flown` of :func:`pinned` (cached: figures share flights)."""
    return flown(pinned(name, **options), chain)


@functools.cache
def fly_shipped(name: str, *, faults: bool = True, adaptive: bool = True) -> dict[str, Any]:
    """The shipped scenario as it is, without its faults, or with ``adaptation.enabled: false``."""
    scenario = load_scenario(name)
    if not faults:
        scenario = dataclasses.replace(scenario, faults=())
    if not adaptive:
        scenario = dataclasses.replace(scenario, adaptation=dataclasses.replace(scenario.adaptation, enabled=False))
    return flown(scenario)


def rms(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(values))))


def span(values: Iterable[float]) -> tuple[float, float]:
    values = list(values)
    return min(values), max(values)


def noise_floor_rad_s(noise_deg_s: float) -> float:
    """||e|| of a perfect controller under white noise of ``noise_deg_s`` per axis: sqrt(3) sigma."""
    return math.sqrt(3.0) * math.radians(noise_deg_s)


def eff_error(summary: dict[str, Any], motor: int) -> tuple[float, float]:
    """(EFF of the failed motor, largest departure of the others from 1)."""
    estimate = np.array(summary["effectiveness_estimate"])
    others = np.delete(estimate, motor - 1)
    return float(estimate[motor - 1]), float(np.abs(others - 1.0).max())


def named(summary: dict[str, Any], motor: int) -> bool:
    return int(np.argmin(summary["effectiveness_estimate"])) == motor - 1


# --------------------------------------------------------------------------------------------- the paper

@cheap
def paper_design() -> tuple[Any, ...]:
    """docs/reference.md section 1: the paper's design with its conventions."""
    design = load_scenario("paper").design()
    excess_percent = 100.0 * (8.3585e5 / design.eta0_max - 1.0)
    eig = np.sort(np.linalg.eigvalsh(design.M @ design.M.T))
    return (np.diag(design.B), eig, design.K1, np.diag(design.P), design.m_star, design.eta0_max, excess_percent,
            design.r_star, design.x_r_star, np.linalg.eigvalsh(design.P).min(), design.A_r, np.eye(3) - design.A_r)


@cheap
def paper_b() -> tuple[Any, ...]:
    b = paper_design()[0]
    return b[0], b[1], b[2]


@cheap
def paper_eig_mmt() -> tuple[Any, ...]:
    eig = paper_design()[1]
    return eig[0], eig[1], eig[2]


@cheap
def paper_k1() -> tuple[Any, ...]:
    k1 = paper_design()[2]
    return k1[0, 0], k1[0, 1], k1[2, 2]


@cheap
def paper_p() -> tuple[Any, ...]:
    p = paper_design()[3]
    return p[0], p[1], p[2]


@cheap
def paper_m_star() -> tuple[Any, ...]:
    return (paper_design()[4],)


@cheap
def paper_bound() -> tuple[Any, ...]:
    return paper_design()[5], paper_design()[6]


@cheap
def paper_envelope() -> tuple[Any, ...]:
    return paper_design()[7], paper_design()[8]


@cheap
def paper_conventions() -> tuple[Any, ...]:
    """r = 5 deg/s on each axis in rad/s, r*, x_r*, lambda_min(P), lambda_max(M M^T)."""
    design = paper_design()
    return math.radians(5.0), design[7], design[8], design[9], design[1][-1]


@cheap
def paper_reference_model() -> tuple[Any, ...]:
    """README: A_r and B_r = I - A_r as the paper prints them (first row, then the yaw entry)."""
    a_r, b_r = paper_design()[10], paper_design()[11]
    return a_r[0, 0], abs(a_r[1, 0]), a_r[2, 2], b_r[0, 0], abs(a_r[1, 0]), b_r[2, 2]


@cheap
def paper_run() -> tuple[Any, ...]:
    """`companion simulate paper`: final ||e|| (rad/s), RMS, the mean EFF_i."""
    summary = fly_shipped("paper")
    return summary["final_error_rad_s"], summary["rms_error_rad_s"], float(np.mean(summary["effectiveness_estimate"]))


@cheap
def paper_eff_spread() -> tuple[Any, ...]:
    estimate = fly_shipped("paper")["effectiveness_estimate"]
    return span(estimate)


@cheap
def square_fault_adaptation_gain() -> tuple[Any, ...]:
    """README: scenarios/square_fault.yaml, adaptive RMS over the pseudo-inverse's; EFF_i at its end."""
    adaptive = fly_shipped("square_fault")
    baseline = fly_shipped("square_fault", adaptive=False)
    low, high = span(adaptive["effectiveness_estimate"])
    return adaptive["rms_error_rad_s"] / baseline["rms_error_rad_s"], low, high


@cheap
def adaptation_over_last_100_s() -> tuple[Any, ...]:
    """docs/reference.md section 2: the shipped square wave without its fault and the shipped sine, eta0: max,
    RMS of ||e|| over the last 100 s of eta0 = 0 over that of the adaptive law."""
    ratios = []
    for name in ("square_fault", "sine"):
        adaptive = fly_shipped(name, faults=False)
        baseline = fly_shipped(name, faults=False, adaptive=False)
        last = adaptive["t_s"] > adaptive["t_s"][-1] - 100.0
        ratios.append(rms(baseline["error_norm"][last]) / rms(adaptive["error_norm"][last]))
    return tuple(ratios)


@cheap
def hex_x_moment_constant() -> tuple[Any, ...]:
    """docs/reference.md section 6: the RotorS firefly's moment constant times its thrust constant."""
    frame = load_frame("hex_x")
    k_l, k_d = frame.rotors[0].thrust_coefficient, frame.rotors[0].drag_coefficient
    return k_d / k_l, k_l, k_d


@cheap
def px4_alpha_filter() -> tuple[Any, ...]:
    """PX4's AlphaFilter coefficient for 20 Hz at 400 Hz."""
    dt = 1.0 / 400.0
    return (dt / (dt + 1.0 / (2.0 * math.pi * 20.0)),)


#: docs/reference.md section 8: the baselines' hexa-X, the frame file of examples/.
EXAMPLE_HEXA = Path(__file__).resolve().parents[1] / "examples" / "example_hexa_x.yaml"


@cheap
def px4_units_of_the_example_hexa() -> tuple[Any, ...]:
    """N m per PX4 normalised torque unit (roll, yaw), the stock Kp (0.15) and I-limit (0.3) in N m."""
    units = px4_mix(load_frame(EXAMPLE_HEXA)).torque_units_Nm
    return units[0], units[2], 0.15 * units[0], 0.3 * units[0]


@cheap
def ardupilot_units_of_the_example_hexa() -> tuple[Any, ...]:
    return tuple(ardupilot_torque_units(load_frame(EXAMPLE_HEXA)))


# --------------------------------------------------------------------------------------------- the thrust form

@cheap
def motor_lag_limits() -> tuple[Any, ...]:
    """docs/thrust_allocation.md: the stability limit g_lag of the scalar adaptation loop with a first-order motor
    lag (Jury's conditions on z^2 + (g h0 - 1 - a) z + a - g h0 a + g c)."""
    limits = []
    for ratio in (0.001, 0.01, 0.1, 0.2, 0.5, 1.0, 2.0):  # dt / T_m
        a = math.exp(-ratio)
        h0 = 1.0 - (1.0 - a) / ratio
        c = (1.0 - a) ** 2 / ratio
        # 1 + b + c0 = g (h0 (1 - a) + c) > 0 always; 1 - b + c0 > 0 and |c0| < 1 bound g.
        bounds = [(2.0 + 2.0 * a) / (h0 * (1.0 + a) - c)] if h0 * (1.0 + a) > c else []
        slope = c - h0 * a  # c0 = a + g slope
        bounds.append((1.0 - a) / slope if slope > 0.0 else (-1.0 - a) / slope)
        limits.append(min(bounds))
    return tuple(limits)


@cheap
def hex_x_thrust_scale() -> tuple[Any, ...]:
    """hex_x at 400 Hz (paper's A_m, hover): m*_D against the hover thrust squared."""
    scenario = pinned("hover_motor_fault_hex_x")
    inputs = thrust_inputs(scenario.design(), scenario.frame)
    return inputs.m_star_moments, inputs.thrust_N**2


@cheap
def yaw_eigenvalue_ratio() -> tuple[Any, ...]:
    """lambda_max(M M^T) over yaw's share (k_d) on paper_hexacopter, to a tenth of its order."""
    M = effectiveness_matrix(load_frame("paper_hexacopter"))
    ratio = np.linalg.eigvalsh(M @ M.T).max() / float(M[2] @ M[2])
    return (float(f"{ratio:.1g}"),)


@cheap
def learning_rate_bounds() -> tuple[Any, ...]:
    """(19) and (19') of the hover scenarios and of square_fault_rigid_body (paper's A_m)."""
    values = []
    for name in ("hover_motor_fault", "hover_motor_fault_hex_x", "square_fault_rigid_body"):
        scenario = pinned(name)
        design = scenario.design()
        values += [design.eta0_max, thrust_inputs(design, scenario.frame).eta0_max]
    return tuple(values)


def authority(name: str) -> np.ndarray:
    """Angular acceleration authority about hover per axis, sum_k |M_ik| w_h,k^2 / J_ii (rad/s^2)."""
    frame = load_frame(name)
    return (np.abs(effectiveness_matrix(frame)) @ hover_speed_squared(frame)) / np.diag(frame.inertia_kg_m2)


@cheap
def yaw_authority() -> tuple[Any, ...]:
    paper, hex_x = authority("paper_hexacopter"), authority("hex_x")
    ratios = [min(a[:2]) / a[2] for a in (paper, hex_x)] + [max(a[:2]) / a[2] for a in (paper, hex_x)]
    return (paper[2], *sorted(paper[:2]), hex_x[2], *sorted(hex_x[:2]), min(ratios), max(ratios))


@cheap
def axis_gains() -> tuple[Any, ...]:
    return (*auto_axis_gain(load_frame("paper_hexacopter")), *auto_axis_gain(load_frame("hex_x")),
            auto_axis_gain(load_frame("hex_x"))[2] ** 2)


@cheap
def window_steps_of_the_frames() -> tuple[Any, ...]:
    return (auto_noise_robustness(load_frame("paper_hexacopter"), 100.0).window_steps,
            auto_noise_robustness(load_frame("hex_x"), 400.0).window_steps)


@cheap
def floor_at_0_2() -> tuple[Any, ...]:
    return (noise_floor_rad_s(0.2),)


def row(scenario: str, **options: Any) -> tuple[float, float]:
    summary = fly(scenario, **options)
    return summary["final_error_rad_s"], summary["rms_error_rad_s"]


#: The paper's form as the tables show it: eta0: max, the law alone (in `companion simulate` the adaptation monitor
#: stops it in the hover and hex_x square-fault runs and the pseudo-inverse flies on).
PAPER_FORM = {"axes": "moments", "law": "paper", "eta0": "max", "chain": False}


def figures_row(name: str, **options: Any) -> tuple[Any, ...]:
    """Final ||e|| and RMS of the four forms of the Figures table: thrust form (10w), [one-step], paper's form at
    eta0: max, pseudo-inverse."""
    return (*row(name, **options), *row(name, law="one_step", **options), *row(name, **PAPER_FORM, **options),
            *row(name, axes="moments", enabled=False, **options))


@costly
def figures_paper_rigid_body() -> tuple[Any, ...]:
    return figures_row("paper", model="rigid_body")


@costly
def figures_paper_rigid_body_undegraded() -> tuple[Any, ...]:
    return figures_row("paper", model="rigid_body", effectiveness=False)


@costly
def figures_square_rigid_body() -> tuple[Any, ...]:
    return figures_row("square_fault_rigid_body")


@costly
def figures_square_rigid_body_hex_x() -> tuple[Any, ...]:
    return figures_row("square_fault_rigid_body_hex_x")


@cheap
def figures_paper_linear() -> tuple[Any, ...]:
    return figures_row("paper")


@cheap
def figures_square_linear() -> tuple[Any, ...]:
    return figures_row("square_fault")


def hover(name: str, motor: int, **options: Any) -> dict[str, Any]:
    return fly(name, motor=motor, **options)


def hover_motors(name: str, **options: Any) -> list[dict[str, Any]]:
    return [hover(name, motor, **options) for motor in range(1, 7)]


@costly
def hover_table_paper() -> tuple[Any, ...]:
    """paper_hexacopter at 100 Hz, each motor: thrust form tilt span, final span; [one-step tilt motor 1, final];
    paper's form tilt span, final span; pseudo-inverse tilt and final spans."""
    thrust = hover_motors("hover_motor_fault")
    one_step = hover("hover_motor_fault", 1, law="one_step")
    paper = hover_motors("hover_motor_fault", **PAPER_FORM)
    baseline = hover_motors("hover_motor_fault", axes="moments", enabled=False)
    return (*span(s["max_tilt_deg"] for s in thrust), max(s["final_error_rad_s"] for s in thrust),
            one_step["max_tilt_deg"], one_step["final_error_rad_s"],
            *span(s["max_tilt_deg"] for s in paper), max(s["final_error_rad_s"] for s in paper),
            *span(s["max_tilt_deg"] for s in baseline), *span(s["final_error_rad_s"] for s in baseline))


@costly
def hover_table_hex_x() -> tuple[Any, ...]:
    thrust = hover_motors("hover_motor_fault_hex_x")
    one_step = hover_motors("hover_motor_fault_hex_x", law="one_step")
    paper = hover_motors("hover_motor_fault_hex_x", **PAPER_FORM)
    baseline = hover_motors("hover_motor_fault_hex_x", axes="moments", enabled=False)
    return (*(s["max_tilt_deg"] for s in thrust), span(s["final_error_rad_s"] for s in thrust),
            *span(s["max_tilt_deg"] for s in one_step), span(s["final_error_rad_s"] for s in one_step),
            *span(s["max_tilt_deg"] for s in paper), *span(s["final_error_rad_s"] for s in paper),
            *span(s["max_tilt_deg"] for s in baseline), *span(s["final_error_rad_s"] for s in baseline))


@costly
def hover_eff_noise_free() -> tuple[Any, ...]:
    """EFF_i of the windowed law's hover runs, every motor, both frames: failed motor span, others' span."""
    failed: list[float] = []
    others: list[float] = []
    for name in HOVERS:
        for motor, summary in enumerate(hover_motors(name), start=1):
            estimate = np.array(summary["effectiveness_estimate"])
            failed.append(estimate[motor - 1])
            others.extend(np.delete(estimate, motor - 1))
    return (*span(failed), *span(others))


@costly
def hover_eff_one_step() -> tuple[Any, ...]:
    """The same with the one-step law (10') (the section "Which motor failed" was measured with it)."""
    failed: list[float] = []
    others: list[float] = []
    for name in HOVERS:
        for motor, summary in enumerate(hover_motors(name, law="one_step"), start=1):
            estimate = np.array(summary["effectiveness_estimate"])
            failed.append(estimate[motor - 1])
            others.extend(np.delete(estimate, motor - 1))
    return (*span(failed), *span(others))


@costly
def square_fault_eff() -> tuple[Any, ...]:
    """EFF_i at the end of square_fault_rigid_body (several faults at once), the one-step law (10')."""
    return tuple(fly("square_fault_rigid_body", law="one_step")["effectiveness_estimate"])


@costly
def eta0_fractions() -> tuple[Any, ...]:
    """Hover, motor 1: hex_x tilt at the dead-beat rate, 0.3 and 0.1 of it; paper_hexacopter at it; each for the
    windowed law and the one-step law (10')."""
    values = []
    for law in ("windowed", "one_step"):
        values += [hover("hover_motor_fault_hex_x", 1, law=law)["max_tilt_deg"],
                   hover("hover_motor_fault_hex_x", 1, law=law, eta0_fraction=0.3)["max_tilt_deg"],
                   hover("hover_motor_fault_hex_x", 1, law=law, eta0_fraction=0.1)["max_tilt_deg"],
                   hover("hover_motor_fault", 1, law=law)["max_tilt_deg"]]
    return tuple(values)


@costly
def one_step_with_noise() -> tuple[Any, ...]:
    """The one-step law with white gyro noise, hover, motor 1, seed 1: paper_hexacopter tilt at 0.05 deg/s and
    final ||e|| at 0.2; hex_x final at 0.05 and 0.2 deg/s."""
    return (hover("hover_motor_fault", 1, law="one_step", noise_deg_s=0.05)["max_tilt_deg"],
            hover("hover_motor_fault", 1, law="one_step", noise_deg_s=0.2)["final_error_rad_s"],
            hover("hover_motor_fault_hex_x", 1, law="one_step", noise_deg_s=0.05)["final_error_rad_s"],
            hover("hover_motor_fault_hex_x", 1, law="one_step", noise_deg_s=0.2)["final_error_rad_s"])


def noisy_hover(name: str, noise_deg_s: float, motor: int = 1, seed: int = 1) -> tuple[float, float, float, float]:
    """Tilt (deg), final ||e|| (rad/s), final over the noise floor, EFF of the failed motor."""
    summary = hover(name, motor, noise_deg_s=noise_deg_s, seed=seed)
    floor = noise_floor_rad_s(noise_deg_s) if noise_deg_s else math.nan
    return (summary["max_tilt_deg"], summary["final_error_rad_s"], summary["final_error_rad_s"] / floor,
            summary["effectiveness_estimate"][motor - 1])


@costly
def noise_table_noise_free() -> tuple[Any, ...]:
    paper, hex_x = noisy_hover("hover_motor_fault", 0.0), noisy_hover("hover_motor_fault_hex_x", 0.0)
    return paper[0], paper[1], paper[3], hex_x[0], hex_x[1], hex_x[3]


@costly
def noise_table_0_05() -> tuple[Any, ...]:
    return (*noisy_hover("hover_motor_fault", 0.05), *noisy_hover("hover_motor_fault_hex_x", 0.05))


@costly
def noise_table_0_2() -> tuple[Any, ...]:
    return (*noisy_hover("hover_motor_fault", 0.2), *noisy_hover("hover_motor_fault_hex_x", 0.2))


def each_motor_at(name: str, noise_deg_s: float) -> tuple[Any, ...]:
    runs = [hover(name, motor, noise_deg_s=noise_deg_s) for motor in range(1, 7)]
    floor = noise_floor_rad_s(noise_deg_s)
    return (*span(s["max_tilt_deg"] for s in runs), *span(s["final_error_rad_s"] / floor for s in runs),
            sum(named(s, motor) for motor, s in enumerate(runs, start=1)))


@costly
def noise_table_each_motor() -> tuple[Any, ...]:
    return (*each_motor_at("hover_motor_fault", 0.2), *each_motor_at("hover_motor_fault_hex_x", 0.2))


@costly
def noise_table_0_5() -> tuple[Any, ...]:
    paper, hex_x = noisy_hover("hover_motor_fault", 0.5), noisy_hover("hover_motor_fault_hex_x", 0.5)
    estimate = hover("hover_motor_fault", 1, noise_deg_s=0.5)["effectiveness_estimate"]
    lowest = int(np.argmin(estimate))
    return (*paper, lowest + 1, estimate[lowest], *hex_x)


def seeds_at(name: str, seeds: Sequence[int]) -> tuple[Any, ...]:
    runs = [hover(name, 1, noise_deg_s=0.2, seed=seed) for seed in seeds]
    floor = noise_floor_rad_s(0.2)
    return (*span(s["max_tilt_deg"] for s in runs), *span(s["final_error_rad_s"] / floor for s in runs),
            sum(named(s, 1) for s in runs))


@costly
def noise_table_seeds() -> tuple[Any, ...]:
    return (*seeds_at("hover_motor_fault", range(1, 6)), *seeds_at("hover_motor_fault_hex_x", range(1, 9)))


@costly
def noise_table_one_step() -> tuple[Any, ...]:
    return (hover("hover_motor_fault", 1, law="one_step", noise_deg_s=0.2)["final_error_rad_s"],
            hover("hover_motor_fault_hex_x", 1, law="one_step", noise_deg_s=0.2)["final_error_rad_s"])


@costly
def hex_x_worst_seed() -> tuple[Any, ...]:
    """hex_x at 0.2 deg/s over seeds 1-8: the largest tilt, its seed, and when it came."""
    tilts = {seed: hover("hover_motor_fault_hex_x", 1, noise_deg_s=0.2, seed=seed)["max_tilt_deg"]
             for seed in range(1, 9)}
    seed = max(tilts, key=tilts.__getitem__)
    return seed, tilts[seed], tilts[1]


def square_noise(noise_deg_s: float) -> tuple[Any, ...]:
    values: list[float] = []
    for name in SQUARES:
        options: dict[str, Any] = {"noise_deg_s": noise_deg_s} if noise_deg_s else {}
        summary = fly(name, **options)
        values += [summary["rms_error_rad_s"], summary["final_error_rad_s"]]
    return tuple(values)


@costly
def square_noise_0() -> tuple[Any, ...]:
    return square_noise(0.0)


@costly
def square_noise_0_05() -> tuple[Any, ...]:
    return square_noise(0.05)


@costly
def square_noise_0_2() -> tuple[Any, ...]:
    return square_noise(0.2)


@costly
def square_noise_0_5() -> tuple[Any, ...]:
    return square_noise(0.5)


@costly
def no_drift() -> tuple[Any, ...]:
    """60 s of hover without a fault at 0.2 deg/s: ||theta_hat||_F per 10 s segment (RMS span and peak span, over
    the norm the fault needs), final ||e||, tilt; the one-step law's final ||e||."""
    values: list[float] = []
    finals, tilts, one_step = [], [], []
    for name in HOVERS:
        noisy = fly(name, motor=None, noise_deg_s=0.2, duration_s=60.0)
        needed = fly(name)["theta_norm"][-1]
        segments = np.array_split(noisy["theta_norm"], 6)
        values += [*span(rms(s) / needed for s in segments), *span(s.max() / needed for s in segments)]
        finals.append(noisy["final_error_rad_s"])
        tilts.append(noisy["max_tilt_deg"])
        one_step.append(fly(name, motor=None, noise_deg_s=0.2, duration_s=60.0, law="one_step")["final_error_rad_s"])
    return (*values, *finals, *tilts, *one_step)


@costly
def no_drift_peaks() -> tuple[Any, ...]:
    values = no_drift()
    return min(values[2], values[6]), max(values[3], values[7])


# --------------------------------------------------------------------------------------------- the environment

@cheap
def turbulence_torques() -> tuple[Any, ...]:
    return tuple(np.concatenate([environment_profile("outdoor_hover", load_frame(name)).environment
                                 .turbulence_torque_Nm for name in ("paper_hexacopter", "hex_x")]))


@cheap
def rotor_frequencies() -> tuple[Any, ...]:
    """Hover rotor speed (rad/s), rotation and blade-pass frequency (Hz) of both frames; the alias of paper's
    rotation frequency at 100 Hz; hex_x's blade pass at full speed; hex_x's substeps at 400 Hz, their length (ms)
    and rate (Hz)."""
    values: list[float] = []
    for name in ("paper_hexacopter", "hex_x"):
        omega = float(np.sqrt(hover_speed_squared(load_frame(name)).mean()))
        values += [omega, omega / (2 * math.pi), 2 * omega / (2 * math.pi)]
    rotation = values[1]
    alias = abs(rotation - 100.0 * round(rotation / 100.0))
    hex_x = load_frame("hex_x")
    blade_full = 2 * hex_x.max_rotor_speed_rad_s / (2 * math.pi)
    plant = RigidBodyPlant.from_scenario(load_scenario("hover_motor_fault_hex_x"))
    return (*values, alias, blade_full, plant.substeps, 1e3 / (400.0 * plant.substeps), 400.0 * plant.substeps)


@cheap
def vibration_raw_rms() -> tuple[Any, ...]:
    """sqrt(l/2 (A_1^2 + A_2^2)) per axis for outdoor_hover on a hexacopter (deg/s)."""
    settings = environment_profile("outdoor_hover", load_frame("hex_x")).environment
    amplitude = np.sqrt(6 / 2 * (settings.vibration_rotor_rad_s**2 + settings.vibration_blade_pass_rad_s**2))
    return float(np.rad2deg(amplitude[0])), float(np.rad2deg(amplitude[2]))


@cheap
def filter_lags() -> tuple[Any, ...]:
    """Quarter period at 40 Hz, and the low-frequency delay sqrt(2) / (2 pi fc) at 40 and 20 Hz (ms)."""
    return 1e3 / (4 * 40.0), 1e3 * math.sqrt(2) / (2 * math.pi * 40.0), 1e3 * math.sqrt(2) / (2 * math.pi * 20.0)


def gain_at(cutoff_hz: float, sample_rate_hz: float, frequency_hz: float) -> float:
    b, a = prewarped_butterworth2(cutoff_hz, sample_rate_hz)
    z = np.exp(-1j * 2 * math.pi * frequency_hz / sample_rate_hz * np.arange(3))
    return float(abs((b @ z) / (a @ z)))


@cheap
def filter_gains() -> tuple[Any, ...]:
    """|H| of the 40 Hz filter at hex_x's rotation frequency (800 Hz physics) and paper's (1 kHz)."""
    hex_x, paper = rotor_frequencies()[4], rotor_frequencies()[1]
    return gain_at(40.0, 800.0, hex_x), gain_at(40.0, 1000.0, paper)


@cheap
def px4_units_of_the_frames() -> tuple[Any, ...]:
    return (px4_mix(load_frame("paper_hexacopter")).torque_units_Nm[0], px4_mix(load_frame("hex_x")).torque_units_Nm[0])


def calibration_scenario(name: str, *, seed: int = 1, **simulation: Any) -> Scenario:
    """tests/companion/test_environment_calibration.py's hover: no fault, px4_rate and its allocator, 30 s,
    outdoor_hover (``simulation`` overrides keys)."""
    mapping = mapping_of(name)
    mapping.pop("faults", None)
    mapping["duration_s"] = 30.0
    mapping["allocation"] = {"axes": "moments_and_thrust"}
    mapping["controller"] = {"feedback": "px4_rate"}
    mapping["simulation"] = {**mapping.get("simulation", {}), "environment": "outdoor_hover", "seed": seed,
                             **simulation}
    return scenario_from_mapping(mapping, name=name)


@functools.cache
def calibration_figures(name: str, seed: int = 1, **simulation: Any) -> Any:
    simulation = {key: list(value) if isinstance(value, tuple) else value for key, value in simulation.items()}
    scenario = calibration_scenario(name, seed=seed, **simulation)
    trajectory = simulate(scenario)
    return gyro_figures(trajectory.x[trajectory.t_s >= 2.0], scenario.rate_hz)


def triple(values: np.ndarray) -> tuple[float, float, float]:
    return float(values[0]), float(values[1]), float(values[2])


@costly
def calibration_flight() -> tuple[Any, ...]:
    return (*triple(calibration_figures(HOVERS[0]).flight_deg_s), *triple(calibration_figures(HOVERS[1]).flight_deg_s))


@costly
def calibration_band() -> tuple[Any, ...]:
    return (*triple(calibration_figures(HOVERS[0]).band_deg_s), *triple(calibration_figures(HOVERS[1]).band_deg_s))


@costly
def calibration_raw() -> tuple[Any, ...]:
    return (*triple(calibration_figures(HOVERS[0]).raw_deg_s), *triple(calibration_figures(HOVERS[1]).raw_deg_s))


@costly
def calibration_raw_unfiltered() -> tuple[Any, ...]:
    values: list[float] = []
    for name in HOVERS:
        raw = np.array([calibration_figures(name, seed, gyro_cutoff_hz=0).raw_deg_s for seed in range(1, 7)])
        values += triple(np.sqrt(np.mean(raw**2, axis=0)))
    return tuple(values)


#: docs/environment.md "Where the figures come from": the pieces of outdoor_hover each row switches off.
PIECES_OFF: dict[str, dict[str, Any]] = {
    "turbulence": {"turbulence_torque_Nm": [0, 0, 0]},
    "vibration": {"vibration_rotor_deg_s": [0, 0, 0], "vibration_blade_pass_deg_s": [0, 0, 0]},
    "noise": {"gyro_noise_density_deg_s_rthz": 0},
    "jitter": {"sample_jitter_s": 0},
    "filter": {"gyro_cutoff_hz": 0},
}
#: Row label -> the pieces switched off, the decimals printed (paper flight, band, hex_x flight, band). "Only"
#: names the signal sources (turbulence, vibration, noise) kept: the sample jitter and the filter stay on unless
#: the row says otherwise (vibration alone with the jitter off leaves hex_x's band at 0.000).
PIECE_ROWS: dict[str, tuple[tuple[str, ...], tuple[int, ...]]] = {
    "all (`outdoor_hover`)": ((), (2, 2, 2, 2)),
    "turbulence only": (("vibration", "noise"), (2, 2, 2, 2)),
    "vibration only": (("turbulence", "noise"), (2, 3, 3, 3)),
    "raw noise only": (("turbulence", "vibration"), (3, 3, 3, 3)),
    "all, jitter off": (("jitter",), (2, 2, 2, 2)),
    "all, filter off": (("filter",), (2, 2, 2, 2)),
    "vibration + noise, filter off": (("turbulence", "filter"), (2, 2, 2, 2)),
}


def pieces_text(label: str) -> str:
    cells = [" / ".join([f"{{:.{decimals}f}}"] * 3) for decimals in PIECE_ROWS[label][1]]
    return f"| {label} | " + " | ".join(cells) + " |"


def pieces_row(off: tuple[str, ...]) -> Source:
    def source() -> tuple[Any, ...]:
        changes = {key: value for piece in off for key, value in PIECES_OFF[piece].items()}
        values: list[float] = []
        for name in HOVERS:
            runs = [calibration_figures(name, seed, **{k: tuple(v) if isinstance(v, list) else v
                                                       for k, v in changes.items()}) for seed in range(1, 7)]
            for field in ("flight_deg_s", "band_deg_s"):
                values += triple(np.sqrt(np.mean(np.array([getattr(run, field) for run in runs]) ** 2, axis=0)))
        return tuple(values)

    source.__name__ = f"pieces_{'_'.join(off) or 'all'}"
    return costly(source)


PIECE_SOURCES = {label: pieces_row(off) for label, (off, _) in PIECE_ROWS.items()}


@functools.cache
def rest_floor(name: str) -> tuple[float, float, float]:
    scenario = calibration_scenario(name, turbulence_torque_Nm=[0, 0, 0])
    plant = RigidBodyPlant.from_scenario(scenario)
    stop, ones = -plant.hover_speed_squared, np.ones(scenario.frame.motor_count)
    rates = []
    for _ in range(round(20.0 * scenario.rate_hz)):
        plant.step(stop, ones)
        rates.append(plant.rates_rad_s)
    return triple(gyro_figures(np.array(rates)[round(scenario.rate_hz):], scenario.rate_hz).flight_deg_s)


@costly
def calibration_rest_floor() -> tuple[Any, ...]:
    return (*rest_floor(HOVERS[0]), *rest_floor(HOVERS[1]))


# --------------------------------------------------------------------------------------------- identify

CRAZYPAD = REPO / "tests" / "data" / "crazypad"
CUTS = {1.5: "cut_propeller_M3_1.5mm_1.5mm_44mm", 2.5: "cut_propeller_M3_2.5mm_2.5mm_42mm",
        4.0: "cut_propeller_M3_4mm_4mm_39mm"}


def crazypad_log(stem: str, log: int) -> Path:
    return CRAZYPAD / f"{stem}__E8_log{log:02d}.csv.gz"


@functools.cache
def crazypad_estimate(path: Path) -> Estimate:
    frame = load_frame("crazyflie21")
    return identify(read_log(path, motor_count=frame.motor_count, map_path=CRAZYPAD / "crazypad.map.yaml"), frame)


def against(path: Path, baseline: Path) -> tuple[np.ndarray, np.ndarray, int | None]:
    """Effectiveness and uncertainty of ``path`` against ``baseline`` (``companion identify --baseline``), and the
    motor the rule names."""
    ratio, spread = relative(crazypad_estimate(path), crazypad_estimate(baseline))
    return ratio, spread, weakest_motor(ratio, spread)


def identify_row(path: Path, baseline: Path | None = None) -> tuple[Any, ...]:
    ratio, spread, weakest = against(path, baseline or crazypad_log("normal_flight", 0))
    return (*(value for pair in zip(ratio, spread, strict=True) for value in pair), weakest or "none")


def identify_cut(size: float, log: int) -> Source:
    return costly(lambda: identify_row(crazypad_log(CUTS[size], log)))


def identify_healthy(log: int) -> Source:
    return costly(lambda: identify_row(crazypad_log("normal_flight", log)))


IDENTIFY_ROWS = {(size, log): identify_cut(size, log) for size in CUTS for log in range(3)}
IDENTIFY_HEALTHY = {log: identify_healthy(log) for log in (1, 2, 3)}


@costly
def identify_motor_3_spans() -> tuple[Any, ...]:
    values: list[float] = []
    for size in CUTS:
        values += span(IDENTIFY_ROWS[size, log]()[4] for log in range(3))
    others = [v for size in CUTS for log in range(3) for i, v in enumerate(IDENTIFY_ROWS[size, log]()[0:8:2])
              if i != 2]
    return (*values, *span(others))


@costly
def identify_healthy_spans() -> tuple[Any, ...]:
    values = [v for log in (1, 2) for v in IDENTIFY_HEALTHY[log]()[0:8:2]]
    return span(values)


@costly
def identify_log03() -> tuple[Any, ...]:
    row3 = IDENTIFY_HEALTHY[3]()
    against03 = [against(crazypad_log(CUTS[1.5], log), crazypad_log("normal_flight", 3))[0][2] for log in range(3)]
    return row3[4], row3[6], *span(against03)


# --------------------------------------------------------------------------------------------- the table

#: (document, text as printed with {} fields, source). Add a figure with one row.
FIGURES: list[tuple[str, str, Source]] = [
    # docs/reference.md section 1 and the README's table: the paper's example recomputed
    (REFERENCE, "| `B` | `diag({:.2f}, {:.2f}, {:.7f})` |", paper_b),
    (REFERENCE, "`eig(M M^T) = {{{:.2m}, {:.2m}, {:.2m}}}`", paper_eig_mmt),
    (REFERENCE, "| `K1` (23), `K2` (24) | {:.4f}, {:.4f}, {:.4f} (printed to 4 decimals)", paper_k1),
    (REFERENCE, "| `P` | `diag({:.4f}, {:.4f}, {:.4f})` |", paper_p),
    (REFERENCE, "| `m*` (29) | {:.3f} |", paper_m_star),
    (REFERENCE, "| `eta0` bound (19) | {:.3m} | the paper uses 8.3585e5, {:.2f} % higher |", paper_bound),
    (REFERENCE, "(the 5 deg/s command is {:.7f} rad/s on each axis, so `r* = ||r|| = {:.6f}` rad/s); `x_r*` is the "
                "largest `||x_r(k)||` along the reference trajectory, {:.6f} rad/s; every matrix norm is the spectral "
                "norm; `lambda_min(P) = {:.4f}`; `lambda_max(M M^T) = {:.2m}`", paper_conventions),
    (README, "| `A_r`, `B_r` (22) | {:.4f}, {:.4f}, {:.4f} / {:.4f}, {:.4f}, {:.4f} | same to the 4 printed digits |",
     paper_reference_model),
    (README, "| `K1 = K2` (23), (24) | {:.4f}, {:.4f}, {:.4f} | same to 1e-3 |", paper_k1),
    (README, "| `P` (R = I) | - | diag({:.4f}, {:.4f}, {:.4f}) |", paper_p),
    (README, "| `m*` (29) | - | {:.3f} (r* = {:.6f}, x_r* = {:.6f} rad/s, along the reference trajectory) |",
     lambda: (paper_m_star()[0], *paper_envelope())),
    (README, "| `eta0` bound (19) | 8.3585e5 (\"its maximum\") | {:.3m}, {:.2f} % lower |", paper_bound),
    (README, "`companion simulate paper --json` ends with `||e|| = {:.1m} rad/s` at 60 s", paper_run),
    (README, "the adaptive allocator's RMS error is {:.2f} of the baseline's", square_fault_adaptation_gain),
    (README, "At the end of `companion simulate paper` every `EFF_i` reads {:.2f} against a true `Lambda`",
     lambda: (paper_eff_spread()[0],)),
    (README, "while the tracking error is {:.1m} rad/s", paper_run),
    (README, "(it drops after a fault: {1:.2f}-{2:.2f} in `square_fault`)", square_fault_adaptation_gain),
    (REFERENCE, "gave an RMS error over the last 100 s {:.1f} times lower than `eta0 = 0`; the shipped `sine`, {:.1f} "
                "times lower", adaptation_over_last_100_s),
    (REFERENCE, "moment constant {:.3f} m (so drag coefficient 0.016 x {:.5m} = {:.6m} N m/(rad/s)^2)",
     hex_x_moment_constant),
    (REFERENCE, "`alpha = dt / (dt + 1 / (2 pi f_c))`, state from 0; {:.6f} for 20 Hz at 400 Hz", px4_alpha_filter),
    (REFERENCE, "`sqrt(6) L CT = {:.2f}` N m (roll, pitch), `6 KM CT = {:.2f}` N m (yaw); the stock gains are then Kp "
                "{:.3f} N m s/rad and an I-limit of {:.2f} N m on roll", px4_units_of_the_example_hexa),
    (REFERENCE, "`1.5 L T_max = {:.2f}` N m roll, `sqrt(3) L T_max = {:.2f}` pitch, `3 KM T_max = {:.3f}` yaw",
     ardupilot_units_of_the_example_hexa),
    # docs/thrust_allocation.md
    (THRUST, "for `hex_x` at 400 Hz, `m* = {:.1m}` against `T^2 = {:.0f}`", hex_x_thrust_scale),
    (THRUST, "while yaw moves with `lambda(M M^T)` of `k_d`: {:.0f} times smaller on `paper_hexacopter`",
     yaw_eigenvalue_ratio),
    (THRUST, "| g_lag | {:.4f} | {:.3f} | {:.3f} | {:.3f} | {:.2f} | {:.2f} | {:.2f} |", motor_lag_limits),
    (THRUST, "Learning rates: `paper_hexacopter` at 100 Hz in hover, (19) {:.3m}, (19') {:.3m}; `hex_x` at 400 Hz, "
             "(19) {:.2m}, (19') {:.2m}; `square_fault_rigid_body` {:.3m} and {:.3m}.", learning_rate_bounds),
    (THRUST, "(`sum |M_zk| w_h^2 / J_zz`: {:.1f} against {:.0f}-{:.0f} rad/s^2 on `paper_hexacopter`, {:.1f} against "
             "{:.0f}-{:.0f} on `hex_x`)", lambda: yaw_authority()[:6]),
    (THRUST, "yaw has {:.0f}-{:.0f} times less angular acceleration authority than roll", lambda: yaw_authority()[6:]),
    (THRUST, "angular acceleration authority about hover: [{:.2f}, {:.0f}, {:.2f}] on `paper_hexacopter`, [{:.0f}, "
             "{:.2f}, {:.2f}] on `hex_x`", lambda: axis_gains()[:6]),
    (THRUST, "the full authority ratio ({:.2f} for yaw on `hex_x`)", lambda: axis_gains()[6:]),
    (THRUST, "a 5 ms window ({} step at 100 Hz, {} at 400 Hz)", window_steps_of_the_frames),
    (THRUST, "`sqrt(3) sigma` ({:.1m} rad/s at 0.2 deg/s)", floor_at_0_2),
    (THRUST, "| `paper` on `rigid_body` (10 Hz) | {:.1m} (RMS {:.3f}) [{:.1m} ({:.3f})] | {:.3f} (RMS {:.3f}) | "
             "{:.2f} (RMS {:.2f}) |", figures_paper_rigid_body),
    (THRUST, "| same, no degradation | {:.1m} (RMS {:.4f}) [{:.1m} ({:.4f})] | {:.4f} (RMS {:.4f}) | {:.4f} "
             "(RMS {:.4f}) |", figures_paper_rigid_body_undegraded),
    (THRUST, "| `square_fault_rigid_body` (100 Hz) | {:.1m} (RMS {:.4f}) [{:.1m} ({:.4f})] | {:.2f} (RMS {:.2f}) | "
             "{:.2f} (RMS {:.2f}) |", figures_square_rigid_body),
    (THRUST, "| `square_fault_rigid_body_hex_x` (400 Hz) | {:.1m} (RMS {:.4f}) [{:.1m} ({:.4f})] | {:.2f} (RMS {:.2f}) "
             "| {:.2f} (RMS {:.2f}) |", figures_square_rigid_body_hex_x),
    (THRUST, "| `paper` (linear) | {:.1m} (RMS {:.3f}) [{:.1m} ({:.3f})] | {:.1m} (RMS {:.4f}) | {:.1m} "
             "(RMS {:.4f}) |", figures_paper_linear),
    (THRUST, "| `square_fault` (linear) | {:.1m} (RMS {:.3f}) [{:.1m} ({:.3f})] | {:.4f} (RMS {:.4f}) | {:.4f} "
             "(RMS {:.3f}) |", figures_square_linear),
    (THRUST, "| `paper_hexacopter`, 100 Hz, each motor | {:.2f}-{:.2f} deg, {:.1m} [{:.3f} deg, {:.1m}] | "
             "{:.1f}-{:.1f} deg, {:.2f} | {:.0f}-{:.0f} deg, {:.1f}-{:.1f} |", hover_table_paper),
    (THRUST, "| `hex_x`, 400 Hz, motors 1-6 | {:.2f}, {:.2f}, {:.2f}, {:.2f}, {:.2f}, {:.2f} deg; {:.1r} "
             "[{:.2f}-{:.2f} deg; {:.1r}] | {:.1f}-{:.1f} deg, {:.2f}-{:.2f} | {:.0f}-{:.0f} deg, "
             "{:.1f}-{:.1f} |", hover_table_hex_x),
    (THRUST, "`EFF_i` without noise: {:.3f} for the failed motor, {:.3f} for the others, every motor, both frames.",
     lambda: (hover_eff_noise_free()[0], hover_eff_noise_free()[3])),
    (THRUST, "{:.3f}-{:.4f} for the failed motor and {:.3f}-{:.4f} for the others, every motor, both frames",
     hover_eff_one_step),
    (THRUST, "it reads {:.2f}, {:.2f}, {:.2f}, {:.2f}, {:.2f}, {:.2f}.", square_fault_eff),
    (THRUST, "`hex_x` at 400 Hz tilts {:.2f} deg at `auto`, {:.1f} deg at 0.3 of it, {:.1f} deg at 0.1; "
             "`paper_hexacopter` at 100 Hz {:.2f} deg", lambda: eta0_fractions()[4:]),
    (THRUST, "With the windowed law (10w) `hex_x` tilts {:.2f} deg at `auto`, {:.1f} deg at 0.3 of it, {:.0f} deg at "
             "0.1 (it flips); `paper_hexacopter` {:.2f} deg", lambda: eta0_fractions()[:4]),
    (THRUST, "`paper_hexacopter` at 100 Hz tilted {:.2f} deg at 0.05 deg/s and diverged ({:.0f} rad/s) at 0.2 deg/s; "
             "`hex_x` at 400 Hz diverged at 0.05 deg/s ({:.0f} rad/s after 35 s)",
     lambda: one_step_with_noise()[:3]),
    (THRUST, "| 0 | {:.2f} deg, {:.1m} rad/s, -, {:.3f} | {:.2f} deg, {:.1m}, -, {:.3f} |", noise_table_noise_free),
    (THRUST, "| 0.05 deg/s | {:.2f} deg, {:.1m} rad/s, {:.1f}, {:.3f} | {:.2f} deg, {:.1m}, {:.1f}, {:.3f} |",
     noise_table_0_05),
    (THRUST, "| 0.2 deg/s | {:.2f} deg, {:.1m} rad/s, {:.1f}, {:.3f} | {:.2f} deg, {:.1m}, {:.2f}, {:.3f} |",
     noise_table_0_2),
    (THRUST, "| 0.2 deg/s, motors 1-6 | {:.2f}-{:.2f} deg, {:.1f}-{:.1f} x floor, failed motor named {}/6 | "
             "{:.2f}-{:.2f} deg, {:.2f}-{:.2f} x floor, named {}/6 |", noise_table_each_motor),
    (THRUST, "| 0.5 deg/s | {:.2f} deg, {:.3f}, {:.1f}, {:.3f} (motor {} named, {:.3f}) | {:.1f} deg, {:.3f}, {:.1f}, "
             "{:.2f} |", noise_table_0_5),
    (THRUST, "| 0.2 deg/s, motor 1, seeds 1-5 (`hex_x` 1-8) | {:.2f}-{:.2f} deg, {:.2f}-{:.2f} x floor, named {}/5 | "
             "{:.2f}-{:.3f} deg, {:.2f}-{:.2f} x floor, named {}/8 |", noise_table_seeds),
    (THRUST, "| one-step law, 0.2 deg/s | diverges ({:.0f} rad/s) | diverges ({:.0f} rad/s) |", noise_table_one_step),
    (THRUST, "(seed {}: {:.3f} deg at", lambda: hex_x_worst_seed()[:2]),
    (THRUST, "the test uses seed 1 ({:.2f} deg)", lambda: hex_x_worst_seed()[2:]),
    (THRUST, "| 0 | {:.4f}, {:.1m} | {:.4f}, {:.1m} |", square_noise_0),
    (THRUST, "| 0.05 deg/s | {:.4f}, {:.1m} | {:.4f}, {:.1m} |", square_noise_0_05),
    (THRUST, "| 0.2 deg/s | {:.4f}, {:.1m} | {:.4f}, {:.1m} |", square_noise_0_2),
    (THRUST, "| 0.5 deg/s | diverges (RMS {:.1f}, final {:.1f}) | diverges (RMS {:.1f}, final {:.0f}) |",
     square_noise_0_5),
    (THRUST, "({:.2f}-{:.2f} times the norm the fault needs on `paper_hexacopter`, {:.2f}-{:.2f} on `hex_x`; peaks "
             "{:.1f}-{:.1f} times), final `||e||` {:.1m} and {:.1m} rad/s, tilt {:.2f} and {:.2f} deg; the one-step "
             "law drifts until the motors saturate ({:.0f} and {:.0f} rad/s)",
     lambda: (*no_drift()[0:2], *no_drift()[4:6], *no_drift_peaks(), *no_drift()[8:])),
    # docs/environment.md
    (ENVIRONMENT, "- `paper_hexacopter`: [{:.1f}, {:.1f}, {:.2f}] N m;\n- `hex_x`: [{:.4f}, {:.4f}, {:.4f}] N m.",
     turbulence_torques),
    (ENVIRONMENT, "`paper_hexacopter`: {:.1f} rad/s = {:.1f} Hz / {:.1f} Hz. At 100 Hz the rotation frequency aliases "
                  "to {:.1f} Hz", lambda: (*rotor_frequencies()[:3], rotor_frequencies()[6])),
    (ENVIRONMENT, "`hex_x`: {:.1f} rad/s = {:.1f} Hz / {:.1f} Hz.", lambda: rotor_frequencies()[3:6]),
    (ENVIRONMENT, "At 400 Hz control it gives `hex_x` {} substeps of {:.2f} ms, so its physics and filter rate is "
                  "{:.0f} Hz; the blade pass at full speed is {:.0f} Hz.",
     lambda: (*rotor_frequencies()[8:], rotor_frequencies()[7])),
    (ENVIRONMENT, "{:.1f} deg/s roll/pitch and {:.1f} deg/s yaw for `outdoor_hover` on a hexacopter",
     vibration_raw_rms),
    (ENVIRONMENT, "a quarter period, {:.2f} ms at 40 Hz", lambda: filter_lags()[:1]),
    (ENVIRONMENT, "`sqrt(2) / (2 pi fc)` = {:.1f} ms at 40 Hz, {:.1f} ms at 20 Hz", lambda: filter_lags()[1:]),
    (ENVIRONMENT, "(|H| = {:.2f} at 85 Hz)", lambda: filter_gains()[:1]),
    (ENVIRONMENT, "(|H| = {:.3f} at 124.6 Hz)", lambda: filter_gains()[1:]),
    (ENVIRONMENT, "at stock gains: {:.0f} N m per normalised torque unit on `paper_hexacopter`, {:.2f} N m on\n"
                  "    `hex_x`, roll/pitch", px4_units_of_the_frames),
    (ENVIRONMENT, "| flight (20 Hz LPF, > 2 Hz) | {:.2f} / {:.2f} / {:.2f} | {:.2f} / {:.2f} / {:.2f} |",
     calibration_flight),
    (ENVIRONMENT, "| 10-20 Hz band | {:.2f} / {:.2f} / {:.2f} | {:.2f} / {:.2f} / {:.2f} |", calibration_band),
    (ENVIRONMENT, "| raw > 2 Hz (controller input: after the 40 Hz filter) | {:.2f} / {:.2f} / {:.2f} | {:.2f} / "
                  "{:.2f} / {:.2f} |", calibration_raw),
    (ENVIRONMENT, "| raw > 2 Hz with `gyro_cutoff_hz: 0` (6 seeds RMS) | {:.2f} / {:.2f} / {:.2f} | {:.2f} / {:.2f} "
                  "/ {:.2f} |", calibration_raw_unfiltered),
    (ENVIRONMENT, "| rest floor (rotors stopped, no turbulence) | {:.3f} / {:.3f} / {:.3f} | {:.3f} / {:.3f} / "
                  "{:.3f} |", calibration_rest_floor),
    *((ENVIRONMENT, pieces_text(label), source) for label, source in PIECE_SOURCES.items()),
    # docs/identify.md and the README's CrazyPAD table
    (IDENTIFY, "Motor 3 against that baseline: {:.3f}-{:.3f} at 1.5 mm cut off both blades, {:.3f}-{:.3f} at 2.5 "
               "mm, {:.3f}-{:.3f} at 4 mm, named in all nine flights; the other motors {:.3f}-{:.3f}",
     identify_motor_3_spans),
    (IDENTIFY, "Healthy logs 01 and 02: {:.3f}-{:.3f}, nothing named.", identify_healthy_spans),
    (IDENTIFY, "reads {:.3f} on motor 3 and {:.3f} on motor 4 against log 00", lambda: identify_log03()[:2]),
    (IDENTIFY, "Against log 03 the 1.5 mm flights read {:.3f}-{:.3f} on motor 3", lambda: identify_log03()[2:]),
    *((README, f"| M3 cut {size:g} mm, log {log:02d} | {{:.3f}} ± {{:.3f}} | {{:.3f}} ± {{:.3f}} | **{{:.3f}} ± "
               f"{{:.3f}}** | {{:.3f}} ± {{:.3f}} | {{}} |", source) for (size, log), source in IDENTIFY_ROWS.items()),
    (README, "| healthy, log 01 (same session) | {:.3f} ± {:.3f} | {:.3f} ± {:.3f} | {:.3f} ± {:.3f} | {:.3f} ± {:.3f} "
             "| {} |", IDENTIFY_HEALTHY[1]),
    (README, "| healthy, log 02 (same session) | {:.3f} ± {:.3f} | {:.3f} ± {:.3f} | {:.3f} ± {:.3f} | {:.3f} ± {:.3f} "
             "| {} |", IDENTIFY_HEALTHY[2]),
    (README, "| healthy, log 03 (later session) | {:.3f} ± {:.3f} | {:.3f} ± {:.3f} | {:.3f} ± {:.3f} | {:.3f} ± "
             "{:.3f} | {} (false alarm) |", IDENTIFY_HEALTHY[3]),
]


def rendered(documents: Sequence[str] = (), only_cheap: bool = False) -> Iterator[tuple[str, str]]:
    """(document, figure text) of every registered figure of ``documents`` (default: all)."""
    for document, text, source in FIGURES:
        if not documents or document in documents:
            figure = render(text, source, only_cheap=only_cheap)
            if figure is not None:
                yield document, normalised(figure)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cheap", action="store_true",
                        help="only the quick figures (what tests/test_figures.py checks)")
    parser.add_argument("--doc", action="append", default=[], metavar="PATH", help="only this document (repeatable)")
    parser.add_argument("--check", action="store_true", help="exit 1 if a figure is not in its document as printed")
    args = parser.parse_args(argv)
    missing = 0
    texts: dict[str, str] = {}
    for document, figure in rendered(args.doc, args.cheap):
        texts.setdefault(document, document_text(document))
        found = figure in texts[document]
        missing += not found
        print(f"{document}: {'ok     ' if found else 'DIFFERS'} {figure}", flush=True)
    print(f"{missing} figure(s) differ from their document" if missing else "every figure is in its document")
    return 1 if args.check and missing else 0


if __name__ == "__main__":
    sys.exit(main())
