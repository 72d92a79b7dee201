"""Per-motor effectiveness from a flight log, by the live loop's own learner.

The flight is replayed through the rates' learner of :mod:`mixers.health` (the one the live loop runs
beside its control law for ``EFF_i`` when no thrust is measured) in the ``moments_and_thrust`` form
(:func:`mixers.virtual_inputs.thrust_inputs`), and ``EFF_i`` is read off with
:class:`mixers.estimation.EffectivenessWindow` (``docs/identify.md``).

Replay (the prediction-error form of (10))
------------------------------------------
The log holds, per sample k, the rates ``x(k)`` and the outputs, i.e. the squared rotor speeds
``w^2(k)`` (l,) the frame's nominal model gives the commands. The live allocator sends
``w^2 = G(k) v(k)`` with ``G(k) = M_T^+ + theta_hat(k)``; in a log the outputs are given, so each
step takes the virtual input under which the learner, with its present estimate, would have sent
them::

    v(k) = G(k)^+ w^2(k)
    eps(k) = x(k+1) - x(k) - B_v v(k)[:3]                    (B_v = dt J^-1 D^-1)
    theta_hat(k+1) = theta_hat(k) - eta0 M^T B_v^-1 eps(k) v(k)^T / 1      (update law (10))

For a quadrotor ``G`` is square and the replay is exactly a live run that produced these outputs.
For more motors it is exact when ``w^2(k)`` lies in the range of ``G(k)``, which holds for outputs of a
nominal mixer and of this project's allocator (the update moves ``G`` only within that range);
``docs/identify.md`` shows what is lost otherwise. The normaliser is 1 (a log has no reference
model, so ``e = 0``). ``eta0`` is the dead-beat rate ``eta0: auto`` scaled by ``dt / T_avg``
(:data:`AVERAGING_TIME_S`): a live loop must follow a fault within a step, a log is better read as
an average.

Estimate and uncertainty
------------------------
Every :data:`EVALUATION_HZ` the window's ``EFF_i`` is taken. After a burn-in of
:data:`BURN_IN_TIME_CONSTANTS` averaging times the evaluations are cut into :data:`SEGMENTS`
contiguous pieces of equal count; the estimate is the mean of the piece means, its uncertainty
their standard error ``std(ddof=1) / sqrt(SEGMENTS)``: the spread over independent stretches of the
same flight, which holds manoeuvres, noise and trim changes, not the learner's own covariance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mixers.design import make_design
from mixers.errors import DesignError
from mixers.estimation import ESTIMATE_WINDOW_S, EffectivenessWindow
from mixers.geometry import GRAVITY_M_S2, Frame, effectiveness_matrix, thrust_vector
from mixers.health import MotorLag, learner_step, make_learner
from mixers.virtual_inputs import thrust_inputs

from .log import FlightLog, LogError

#: Time constant of the replayed learner (s): eta0 = eta0_auto dt / T_avg.
AVERAGING_TIME_S = 0.5
#: Evaluations before this many averaging times of learning are left out (the start from nominal).
BURN_IN_TIME_CONSTANTS = 3.0
#: Independent pieces of the flight the uncertainty is the spread of.
SEGMENTS = 5
#: Shortest piece (s of learnt flight): four averaging times, so neighbouring pieces share little.
MIN_SEGMENT_S = 2.0
#: EFF_i is evaluated at this rate (Hz of learnt flight).
EVALUATION_HZ = 10.0
#: Below this sample rate the one-step prediction sees attitude, not rate dynamics.
MIN_RATE_HZ = 20.0
#: Airborne: mean per-motor thrust at least this fraction of its median over the samples with thrust.
AIRBORNE_FRACTION = 0.5
#: Dropped at both ends of each airborne stretch (s): take-off and touch-down, ground contact.
EDGE_S = 0.5
#: A step is used only when the sample interval is within this factor of the median (dropped records).
MAX_INTERVAL_FACTOR = 1.5
#: Reference model of the shipped scenarios; in a log it only sizes the bound m* that eta0 auto uses.
_REFERENCE_MODEL_A = np.array([[-0.5, -2.0, 0.0], [2.0, -0.5, 0.0], [0.0, 0.0, -0.1]])


@dataclass(frozen=True, kw_only=True, slots=True)
class Estimate:
    """What :func:`identify` learnt from one flight.

    Attributes
    ----------
    effectiveness : (l,)     EFF_i against the frame's nominal model (1 = nominal)
    uncertainty : (l,)       standard error over :data:`SEGMENTS` pieces of the flight
    segments : (SEGMENTS, l) the piece means
    samples_used : int       steps the learner took
    learnt_s : float         flight the learner took steps over (s): samples_used / rate_hz
    rate_hz : float          median sample rate (Hz)
    t_s : (E,)               times of the evaluations (s, log time)
    history : (E, l)         EFF_i at those times
    """

    effectiveness: np.ndarray
    uncertainty: np.ndarray
    segments: np.ndarray
    samples_used: int
    learnt_s: float
    rate_hz: float
    t_s: np.ndarray
    history: np.ndarray


def commanded_speed_squared(log: FlightLog, frame: Frame) -> np.ndarray:
    """Squared rotor speeds ``w^2`` ((rad/s)^2, (N, l)) the commands ask for: ``c w_max^2`` (linear thrust)
    or ``c^2 w_max^2`` (quadratic), the nominal model's thrust ``k_l w^2`` either way."""
    c = log.motors_norm
    return (c if log.motor_thrust == "linear" else c * c) * frame.max_rotor_speed_rad_s**2


def speed_squared(log: FlightLog, frame: Frame) -> np.ndarray:
    """Mean squared rotor speed ((rad/s)^2, (N, l)) over each step k -> k+1 that the commands produce through
    the frame's motor lag (:class:`mixers.health.MotorLag`, the plant's first-order model): where the
    commands swing, the lagged speed's mean thrust falls short of the commands' mean, a shortfall that read
    from the commands alone is a loss of effectiveness (0.07-0.12 on every motor of ``paper_hexacopter``
    in the ``outdoor_hover`` profile, docs/identify.md). A sample without outputs holds the last command
    (zero-order hold) and stays NaN; the speed starts at the first command's.
    """
    commanded = commanded_speed_squared(log, frame)
    known = np.all(np.isfinite(commanded), axis=1)
    result = np.full_like(commanded, np.nan)
    dt = np.diff(log.t_s)
    dt = np.append(dt, np.median(dt) if dt.size else 0.0)
    lag = MotorLag(frame.motor_time_constant_s)
    for k in range(commanded.shape[0]):
        if known[k]:
            result[k] = lag.step(commanded[k], float(dt[k]))
        else:
            lag.hold(float(dt[k]))
    return result


def airborne(thrust_fraction: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """Samples with outputs taken in flight (N,) bool: mean thrust fraction at least
    :data:`AIRBORNE_FRACTION` of its median over the samples with thrust, :data:`EDGE_S` dropped at
    both ends of every such stretch. A sample without outputs (NaN) is not airborne itself and does
    not break a stretch (outputs may come at a lower rate than the rates)."""
    known = np.flatnonzero(np.isfinite(thrust_fraction))
    values = thrust_fraction[known]
    keep = np.zeros(thrust_fraction.shape, dtype=bool)
    on = values > 0.0
    if not np.any(on):
        return keep
    flying = on & (values >= AIRBORNE_FRACTION * np.median(values[on]))
    edges = np.flatnonzero(np.diff(np.concatenate([[0], flying.astype(np.int8), [0]])))
    times = t_s[known]
    for start, stop in zip(edges[::2], edges[1::2], strict=True):
        inside = (times[start:stop] >= times[start] + EDGE_S) & (times[start:stop] <= times[stop - 1] - EDGE_S)
        keep[known[start:stop]] = inside
    return keep


def usable_steps(log: FlightLog) -> np.ndarray:
    """Steps k -> k+1 (N-1,) bool the learner may take: the outputs of k known, airborne and within their
    range, bounds included, finite rates at k and k+1, and the interval within :data:`MAX_INTERVAL_FACTOR`
    of the median.

    An output at a bound is what the motor got (outputs logged after the mixer never leave the range), and
    the replay's regressor is made from the outputs themselves (``v = G^+ w^2``), so such a step is as
    exact as any other. (The live law skips the step after a clip because its regressor is the ``v_d`` it
    wanted, not what the motors got.) Dropping those steps kept a sample of the flight that turbulence
    selects, and biased the weak motor of ``paper_hexacopter`` in ``outdoor_hover`` by up to 0.057
    (docs/identify.md). An output outside the range is a request logged before the mixer clipped it
    (CrazyPAD's reconstructed commands); what the motor got is unknown there."""
    c = log.motors_norm
    thrust = c if log.motor_thrust == "linear" else c * c
    outputs_ok = airborne(np.mean(thrust, axis=1), log.t_s) & np.all((c >= 0.0) & (c <= 1.0), axis=1)
    rates_ok = np.all(np.isfinite(log.rates_rad_s), axis=1)
    dt = np.diff(log.t_s)
    interval_ok = dt <= MAX_INTERVAL_FACTOR * np.median(dt)
    return outputs_ok[:-1] & rates_ok[:-1] & rates_ok[1:] & interval_ok


def identify(log: FlightLog, frame: Frame) -> Estimate:
    """Replay ``log`` through the learner and estimate EFF_i against ``frame``'s nominal model.

    Raises
    ------
    LogError
        Rates slower than :data:`MIN_RATE_HZ`, no airborne sample with known outputs, or too little
        learnt flight for :data:`SEGMENTS` pieces of :data:`MIN_SEGMENT_S`.
    """
    where = f"{log.path}: {log.sources.get('rates', 'rates')}"
    if log.motor_count != frame.motor_count:
        raise LogError(f"{log.path}: {log.motor_count} motor outputs, frame '{frame.name}' has "
                       f"{frame.motor_count} motors")
    if frame.mass_kg is None:
        raise LogError(f"frame '{frame.name}': mass_kg is needed for the thrust balance")
    rate_hz = log.rate_hz
    if rate_hz < MIN_RATE_HZ:
        raise LogError(f"{where}: rates at {rate_hz:.3g} Hz, identification needs {MIN_RATE_HZ:g} Hz or more")
    steps = usable_steps(log)
    if not np.any(steps):
        raise LogError(f"{log.path}: {log.sources.get('outputs', 'outputs')}: no airborne sample with motor "
                       "outputs inside their range")
    period_s = 1.0 / rate_hz
    needed_s = BURN_IN_TIME_CONSTANTS * AVERAGING_TIME_S + SEGMENTS * MIN_SEGMENT_S
    if steps.sum() * period_s < needed_s:
        raise LogError(f"{where}: {steps.sum() * period_s:.1f} s of airborne samples with outputs, "
                       f"identification needs {needed_s:g} s")
    w2 = speed_squared(log, frame)
    used = np.flatnonzero(steps)
    M = effectiveness_matrix(frame)
    weight_N = frame.mass_kg * GRAVITY_M_S2
    largest_N = float(np.max(w2[used] @ thrust_vector(frame)))
    try:
        design = make_design(M=M, inertia_kg_m2=frame.inertia_kg_m2, period_s=period_s,
                             continuous_A=_REFERENCE_MODEL_A, R=np.eye(3),
                             r_star=max(float(np.max(np.abs(log.rates_rad_s[used]))), 1e-3))
        inputs = thrust_inputs(design, frame, thrust_N=weight_N, thrust_star_N=max(weight_N, largest_N))
    except DesignError as exc:
        raise LogError(f"frame '{frame.name}': {exc}") from exc
    learner = make_learner(inputs, frame, rate_hz, AVERAGING_TIME_S)
    pinv_M_v = np.linalg.pinv(inputs.M_v)
    window = EffectivenessWindow(EffectivenessWindow.steps(ESTIMATE_WINDOW_S, rate_hz))
    force = log.specific_force_z_m_s2
    every = max(1, round(rate_hz / EVALUATION_HZ))
    burn_in = round(BURN_IN_TIME_CONSTANTS * AVERAGING_TIME_S * rate_hz)
    work = np.empty(3)
    times, history = [], []
    learnt = 0
    for k in range(steps.size):
        if not steps[k]:
            learner.interrupt()
            continue
        learner_step(learner, pinv_M_v, inputs.B, log.rates_rad_s[k], log.rates_rad_s[k + 1], w2[k], work)
        window.add(w2[k], None if force is None else force[k])
        learnt += 1
        if learnt > burn_in and learnt % every == 0:
            times.append(log.t_s[k + 1])
            history.append(window.estimate(inputs, learner.theta_hat, mass_kg=frame.mass_kg))
    history_array = np.array(history)
    pieces = np.array_split(history_array, SEGMENTS)
    segments = np.array([piece.mean(axis=0) for piece in pieces])
    return Estimate(
        effectiveness=segments.mean(axis=0),
        uncertainty=segments.std(axis=0, ddof=1) / np.sqrt(SEGMENTS),
        segments=segments, samples_used=learnt,
        learnt_s=learnt / rate_hz,
        rate_hz=rate_hz, t_s=np.array(times), history=history_array,
    )


def relative(test: Estimate, baseline: Estimate) -> tuple[np.ndarray, np.ndarray]:
    """``EFF_test / EFF_baseline`` per motor (l,) and its uncertainty (l,), the two flights' relative
    errors added in quadrature: what the same airframe lost since the healthy flight, its trim
    asymmetry (CG offset, yaw trim) cancelled."""
    ratio = test.effectiveness / baseline.effectiveness
    spread = ratio * np.hypot(test.uncertainty / test.effectiveness, baseline.uncertainty / baseline.effectiveness)
    return ratio, spread
