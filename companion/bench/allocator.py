"""Cost of one controller step, in process: adaptive vs pseudo-inverse vs a bare mat-vec, and every
feedback law with its autopilot's allocator.

For each size ``n x l`` the step is :meth:`mixers.controller.RateController.step`, the one
the service runs per sample: adaptive = update law (10) + v_d (9) + allocation (4) +
clipping + reference model (8); pseudo-inverse = the same without (10) and with
``theta_hat = 0``; floor = one ``numpy.matmul(M^+, v, out=...)`` of the same size.

Sizes: 3x6 (the paper's hexacopter at 10 Hz), 4x6 and 4x8 (hex X and octo X with the
collective-thrust row the thrust axis adds, 250 Hz), 6x12 (a fully actuated 6-axis
vehicle with 12 actuators, a fixed random full-rank matrix, 250 Hz). The benchmark
design for each is the paper's construction in n axes (:func:`mixers.design.make_design`): A = I,
B = dt diag(1/J), A_r = expm(-5 I dt) (the paper's own A_m for 3x6), K1, K2 of (23)-(24), P from
R = I, eta0 at half the bound (19) for a 0.1 rad/s command envelope on every axis. Motor limits are wide enough
never to clip, so the adaptive step adapts every time. ``adaptive_peak_alloc_bytes`` is the
peak of traced memory over 1000 adaptive steps: the temporaries one step makes.

Feedback laws (:func:`bench_controller`): one :meth:`RateController.step` of each law of
:data:`mixers.feedback.FEEDBACK_LAWS`, twice: with its autopilot's own allocator (``step_us``:
``reference_model`` + ``adaptive``, ``px4_rate`` + ``px4``, ``ardupilot_rate`` + ``ardupilot``, ``indi`` + ``wls``),
the baseline's cost, and with the product's adaptive allocation and its default learning rule, the filtered law
(10f) (``adaptive_step_us``), what a scenario naming only that law flies. Both are built as
:meth:`mixers.scenario.Scenario.controller` builds them for ``scenarios/hover_motor_fault_hex_x.yaml`` (hex X,
400 Hz, moments and thrust, the motor limits), the rates a 2 Hz oscillation about a zero command, within authority,
so that every filter and integrator works without winding up (no plant answers); ``peak_alloc_bytes`` and
``adaptive_peak_alloc_bytes`` as above.

Health estimate (:func:`bench_health_estimate`): one :meth:`mixers.health.HealthEstimator.step` with a
measured thrust, what the ``moments_and_thrust`` outputs add per sample beside the controller step for
``EFF_i`` with HIGHRES_IMU, on the same scenario, rates and hover commands with the same oscillation.
"""

from __future__ import annotations

import dataclasses
import statistics
import time
import tracemalloc
from collections.abc import Callable

import numpy as np

from mixers.controller import RateController, make_controller
from mixers.design import Design, make_design
from mixers.feedback import FEEDBACK_LAWS
from mixers.geometry import GRAVITY_M_S2, effectiveness_matrix, load_frame, thrust_vector
from mixers.health import HealthEstimator
from mixers.scenario import ControllerChoice, load_scenario

SIZES = ("3x6", "4x6", "4x8", "6x12")
_BENCH_RATE_HZ = 250.0
_ENVELOPE_RAD_S = 0.1
_BATCHES = 7
#: Calls per batch: the full run's and ``--quick``'s.
_CALLS, _QUICK_CALLS = 20_000, 500


def _with_thrust_row(frame_name: str) -> tuple[np.ndarray, np.ndarray]:
    frame = load_frame(frame_name)
    assert frame.mass_kg is not None  # shipped frames all have a mass
    M = np.vstack([effectiveness_matrix(frame), thrust_vector(frame)])
    return M, np.append(np.diag(frame.inertia_kg_m2), frame.mass_kg)


def bench_design(size: str) -> Design:
    """The benchmark design of one of :data:`SIZES`."""
    if size == "3x6":
        return load_scenario("paper").design()
    period_s = 1.0 / _BENCH_RATE_HZ
    if size in ("4x6", "4x8"):
        M, inertia = _with_thrust_row("hex_x" if size == "4x6" else "octo_x")
    elif size == "6x12":
        rng = np.random.default_rng(12)
        M = rng.normal(0.0, 1e-5, (6, 12))
        inertia = np.array([0.05, 0.05, 0.09, 2.0, 2.0, 2.0])
    else:
        raise ValueError(f"allocator size {size!r}: expected one of {', '.join(SIZES)}")
    n = M.shape[0]
    return make_design(M=M, inertia_kg_m2=np.diag(inertia), period_s=period_s, continuous_A=-5.0 * np.eye(n),
                       R=np.eye(n), r_star=_ENVELOPE_RAD_S * np.sqrt(n))


def _controller(design: Design, *, adaptive: bool) -> RateController:
    l = design.M.shape[1]
    return make_controller(design, allocator="adaptive" if adaptive else "pseudo_inverse",
                           eta0=0.5 * design.eta0_max if adaptive else None,
                           u_min=np.full(l, -1e12), u_max=np.full(l, 1e12))


def median_call_us(function: Callable[[], object], calls: int) -> float:
    """Median over :data:`_BATCHES` batches of the mean time per call, in microseconds."""
    function()  # warm: first-call allocations and caches out of the figure
    means = []
    for _ in range(_BATCHES):
        start = time.perf_counter()
        for _ in range(calls):
            function()
        means.append((time.perf_counter() - start) / calls)
    return statistics.median(means) * 1e6


def peak_traced_bytes(function: Callable[[], object], calls: int) -> int:
    """Peak of Python-traced memory over ``calls`` calls (temporaries included): 0 would mean
    the step allocates nothing; a leak would grow with ``calls``."""
    function()
    tracemalloc.start()
    try:
        for _ in range(calls):
            function()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def bench_allocator(size: str, calls: int) -> dict[str, float]:
    """``{adaptive_us, pinv_us, floor_us, adaptive_peak_alloc_bytes}`` for one size."""
    design = bench_design(size)
    n, l = design.M.shape
    x = np.full(n, 0.01)
    r = np.full(n, _ENVELOPE_RAD_S / 2)
    adaptive, baseline = _controller(design, adaptive=True), _controller(design, adaptive=False)
    adaptive.step(x, r)  # from now on every step adapts (have_prev, never saturated)
    pinv, v, u = np.linalg.pinv(design.M), np.full(n, 1e-3), np.empty(l)
    return {
        "adaptive_us": median_call_us(lambda: adaptive.step(x, r), calls),
        "pinv_us": median_call_us(lambda: baseline.step(x, r), calls),
        "floor_us": median_call_us(lambda: np.matmul(pinv, v, out=u), calls),
        "adaptive_peak_alloc_bytes": float(peak_traced_bytes(lambda: adaptive.step(x, r), 1000)),
    }


def _oscillating_rates(rate_hz: float) -> np.ndarray:
    """Half a second of a 2 Hz, 0.02 rad/s rate oscillation (N, 3) at ``rate_hz``: no plant answers the law, so
    a non-zero mean error would wind the integrating laws (PX4's I, INDI's increments) into saturation."""
    t_s = np.arange(round(rate_hz / 2.0)) / rate_hz
    return 0.02 * np.sin(2.0 * np.pi * 2.0 * t_s)[:, None] * np.array([1.0, -0.5, 0.2])


def _figures(step: Callable[[], object], calls: int) -> dict[str, float]:
    """``{step_us, peak_alloc_bytes}`` of ``step``."""
    return {"step_us": median_call_us(step, calls), "peak_alloc_bytes": float(peak_traced_bytes(step, 1000))}


def law_controller(feedback: str, allocator: str) -> RateController:
    """The controller :func:`bench_controller` times: ``feedback`` behind ``allocator`` on the hex X hover scenario."""
    base = load_scenario("hover_motor_fault_hex_x")
    scenario = dataclasses.replace(base, control=ControllerChoice(feedback=feedback),
                                   allocation=dataclasses.replace(base.allocation, allocator=allocator))
    return scenario.controller(scenario.design())


def _law_step(feedback: str, allocator: str, calls: int) -> dict[str, float]:
    """``{step_us, peak_alloc_bytes}`` of one step of ``feedback`` behind ``allocator`` (module docstring)."""
    controller = law_controller(feedback, allocator)
    x = _oscillating_rates(round(1.0 / controller.design.period_s))  # about the hover command
    r = np.zeros(3)
    k = [0]

    def step() -> None:
        k[0] = (k[0] + 1) % len(x)
        controller.step(x[k[0]], r)

    return _figures(step, calls)


def bench_controller(feedback: str, calls: int) -> dict[str, float]:
    """``{step_us, peak_alloc_bytes}`` of one step of ``feedback`` with its autopilot's allocator and
    ``{adaptive_step_us, adaptive_peak_alloc_bytes}`` with the adaptive allocation (module docstring); a law whose
    own allocator is the adaptive one is timed once."""
    own = FEEDBACK_LAWS[feedback].allocator
    row = _law_step(feedback, own, calls)
    adaptive = row if own == "adaptive" else _law_step(feedback, "adaptive", calls)
    return {**row, **{f"adaptive_{key}": value for key, value in adaptive.items()}}


def bench_health_estimate(calls: int) -> dict[str, float]:
    """``{step_us, peak_alloc_bytes}`` of one health-estimate step (module docstring)."""
    scenario = load_scenario("hover_motor_fault_hex_x")
    controller = scenario.controller(scenario.design())
    command_map = scenario.command_map()
    assert command_map is not None  # the shipped hover scenarios have a mass
    health = HealthEstimator(controller.inputs, scenario.frame, scenario.rate_hz)
    x = _oscillating_rates(scenario.rate_hz)
    hover = command_map.hover_speed_squared
    k = [0]

    def step() -> None:
        k[0] = (k[0] + 1) % (len(x) - 1)
        health.step(x[k[0]], x[k[0] + 1], hover, -GRAVITY_M_S2)

    return _figures(step, calls)


def run(quick: bool) -> dict[str, dict[str, float]]:
    calls = _QUICK_CALLS if quick else _CALLS
    return {size: bench_allocator(size, calls) for size in SIZES}


def run_controllers(quick: bool) -> dict[str, dict[str, float]]:
    """:func:`bench_controller` for every registered feedback law."""
    calls = _QUICK_CALLS if quick else _CALLS
    return {name: bench_controller(name, calls) for name in FEEDBACK_LAWS}


def run_health_estimate(quick: bool) -> dict[str, float]:
    """:func:`bench_health_estimate` with the controllers' number of calls."""
    return bench_health_estimate(_QUICK_CALLS if quick else _CALLS)
