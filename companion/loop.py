"""The companion's control loop as a pure message handler (no sockets, no clocks).

:class:`ControlLoop` takes decoded MAVLink messages and the time they arrived
and returns the messages to send back. The live service feeds it from the
link's receive callback and answers inside that callback; ``companion replay``
feeds it from a .tlog. Both therefore compute the same commands bit for bit.

Per fresh rate sample from the locked autopilot (the output, config ``output``,
says which message carries samples; :mod:`companion.outputs`):

1. validate it: finite, every rate within the plausible limit, newer than the
   last one (a jump back of more than :data:`REBOOT_JUMP_S` is an autopilot
   reboot and restarts tracking); rejected samples are skipped and counted;
2. over the stream's first :data:`RATE_CHECK_S` (its own timestamps), measure the sample
   interval and compare it with ``rate_hz``: on a disagreement of more than
   :data:`RATE_TOLERANCE` the output is re-designed for the measured rate (the gate's bound,
   the reference model and the learning-rate bound follow; ``safety.rate_mismatch: redesign``)
   or adaptation is refused for the run (``refuse``), said once (STATUSTEXT, log, health file);
3. after a gap of more than ``stale_after_periods`` control periods in the
   samples' own timestamps, re-synchronise the reference model to the measured
   state and skip the adaptation across the gap (theta_hat is kept);
4. the sample gate (:mod:`mixers.safe_adaptation`): extras and implausible samples are
   dropped; a value repeated while the model predicts motion is answered but not learnt from, and
   ``safety.frozen_after_s`` of them (at least :data:`FROZEN_MIN_SAMPLES`) mean a frozen rate
   sensor: commands stop, adaptation freezes, the autopilot keeps control (SENSOR_FAULT) until
   the rates move again for the hold;
5. the output answers it: ``px4-actuator-control`` runs one
   :meth:`mixers.controller.RateController.step` and sends SET_ACTUATOR_CONTROL_TARGET,
   ``ardupilot-lua`` learns from the autopilot's own command and sends factor tables.

With HIGHRES_IMU telemetry the body-z specific force ``zacc`` (m/s^2) feeds the ``EFF_i``
estimate of ``moments_and_thrust`` (see :mod:`companion.outputs.px4_actuator_control`).

What adaptation did with each sample is :attr:`ControlLoop.adapt_state` (an
:class:`mixers.safe_adaptation.AdaptState`) with :attr:`ControlLoop.adapt_reason`;
:attr:`ControlLoop.adapt_shares` keeps the time in each, by the arrival times ``handle`` is given.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mixers.design import Design, make_design, plant_matrices
from mixers.errors import ConfigError, DesignError
from mixers.geometry import effectiveness_matrix
from mixers.safe_adaptation import (
    MAX_HOLD_DOUBLINGS,
    REANCHOR_AFTER,
    AdaptationMonitor,
    AdaptState,
    GateVerdict,
    SampleGate,
    StateShares,
    max_angular_acceleration,
    typical_interval_s,
)
from mixers.scenario import AXES, Scenario

from .config import ServiceConfig
from .identity import Identity
from .outputs import AutopilotOutput, known_sample_rate, make_output
from .outputs.base import TrajectoryRecorder, output_text

#: STATUSTEXT the service sends the moment it stops answering; replay stops comparing there.
STREAM_END_TEXT = "companion: stopping, actuator stream ended"
#: A sample timestamp this far behind the last one means the autopilot rebooted.
REBOOT_JUMP_S = 1.0
#: The sample interval is measured over the stream's first second (its own clock), from at
#: least RATE_CHECK_INTERVALS intervals; intervals longer than REBOOT_JUMP_S are left out.
RATE_CHECK_S = 1.0
RATE_CHECK_INTERVALS = 10
#: Measured rate and rate_hz may differ by this fraction (the gate rounds intervals to periods).
RATE_TOLERANCE = 0.1
#: A frozen rate sensor needs at least this many repeated samples (besides safety.frozen_after_s).
FROZEN_MIN_SAMPLES = 3
#: Adaptation shares are over this last stretch of arrival time (s).
SHARES_WINDOW_S = 60.0


class LoopState(enum.IntEnum):
    """Reported in HEARTBEAT.system_status and as NAMED_VALUE_FLOAT LOOP_STATE."""

    WAITING = 0  # no autopilot heartbeat yet
    ACTIVE = 1  # answering every valid sample
    STALE = 2  # no valid sample for stale_after_periods: no commands, adaptation frozen
    SENSOR_FAULT = 3  # rate sensor frozen: no commands, adaptation frozen, the autopilot has control


@dataclass(slots=True)
class LoopCounters:
    samples: int = 0
    commands: int = 0
    skipped_non_finite: int = 0
    skipped_implausible: int = 0
    skipped_not_newer: int = 0
    skipped_early: int = 0  # extra samples closer than 0.75 periods to the last accepted one
    skipped_unpredicted: int = 0  # farther from the one-step prediction than the frame allows
    repeated: int = 0  # answered, not learnt from: the last value again while the prediction moved
    frozen_sensor: int = 0  # times the rate sensor was found frozen (commands stopped)
    skipped_frozen: int = 0  # samples not answered while it was
    reanchors: int = 0
    fallbacks: int = 0  # times the adaptive law was replaced by the fixed pseudo-inverse
    reboots: int = 0
    resyncs: int = 0
    saturated_steps: int = 0
    foreign_messages: int = 0
    operator_commands: int = 0
    operator_rejected: int = 0
    operator_unauthorised: int = 0  # from a sender not in ``operators`` (and unsigned)

    @property
    def skipped(self) -> int:
        return (self.skipped_non_finite + self.skipped_implausible + self.skipped_not_newer + self.skipped_early
                + self.skipped_unpredicted + self.skipped_frozen)


class ControlLoop:
    """Validates telemetry and hands each valid sample to the autopilot output.

    Parameters
    ----------
    config : ServiceConfig
    scenario : Scenario
        Vehicle, rate and (for ``reference_source: scenario``) the reference r(t).
    output : AutopilotOutput
        What the autopilot is sent (:mod:`companion.outputs`).
    mav : pymavlink MAVLink
        Used only to build message objects (encoding happens at the edge).
    identity : Identity, optional
        Who the autopilot is (default: by ids only, no address tracking, unsigned).
    redesign : callable, optional
        ``redesign(scenario) -> (output, design)`` builds the output for another ``rate_hz``
        (:func:`build_loop` gives one); without it a sample rate that disagrees with ``rate_hz``
        refuses adaptation whatever ``safety.rate_mismatch`` says.
    design : Design, optional
        The design the output was built with (:attr:`design`; kept up to date by a re-design).
    """

    def __init__(self, *, config: ServiceConfig, scenario: Scenario, output: AutopilotOutput,
                 mav: mavlink.MAVLink, identity: Identity | None = None,
                 redesign: Callable[[Scenario], tuple[AutopilotOutput, Design]] | None = None,
                 design: Design | None = None) -> None:
        self.config = config
        self.mav = mav
        self.state = LoopState.WAITING
        self.counters = LoopCounters()
        self.identity = identity or Identity(config, mav, signed=False, track_address=False)
        self.events: deque[tuple[int, str]] = deque(maxlen=64)  # (MAV_SEVERITY, text) for STATUSTEXT
        self.events.append((mavlink.MAV_SEVERITY_INFO, output_text(output.name)))  # replay reads it from the tlog
        self.design = design
        self._redesign = redesign
        self._max_rate = config.safety.max_plausible_rate_rad_s
        self._sample_id = output.sample_message_id
        self._reference = scenario.reference if config.reference_source == "scenario" else None
        self._operator_r = np.zeros(AXES)
        self._r = np.zeros(AXES)
        self._x = np.zeros(AXES)
        self._t0_s: float | None = None
        self._last_sample_s: float | None = None
        self._last_valid_arrival_s: float | None = None
        self._use(output, scenario)
        self.adapt_state = AdaptState.FALLBACK
        self.adapt_reason = "waiting for the autopilot"
        self.adapt_shares = StateShares(len(AdaptState), window_s=SHARES_WINDOW_S)
        #: None until decided; then what the stream's first second showed (health file ``sample_rate``).
        self.rate_check: dict[str, Any] | None = None
        self._rate_intervals: list[float] = []
        self._rate_first_s: float | None = None
        self._theta_at_start: np.ndarray | None = None
        self._refused: str | None = None  # adaptation refused for the run: why
        self._frozen: tuple[float, float, float] | None = None  # the frozen rate sensor's value
        self._moving_since_s: float | None = None
        self._sensor_trips = 0

    def _use(self, output: AutopilotOutput, scenario: Scenario) -> None:
        """Fly ``output`` built for ``scenario`` (at start, and after a re-design)."""
        config = self.config
        self.output = output
        self.scenario = scenario
        output.events = self.events  # the output's own events (e.g. what the autopilot side reports)
        self._gap_s = config.safety.stale_after_periods * scenario.period_s
        self.gate = _sample_gate(config, scenario)
        self._resume_samples = max(1, math.ceil(config.safety.resume_after_s * scenario.rate_hz))
        self.monitor = AdaptationMonitor(output.safe_radius, resume_samples=self._resume_samples)

    @property
    def autopilot(self) -> tuple[int, int] | None:
        """(system, component) of the locked autopilot (owned by :attr:`identity`)."""
        return self.identity.autopilot

    @property
    def theta_hat(self) -> np.ndarray:
        """The output's adaptive estimate (kept, frozen, during a fall-back); a copy."""
        return self.output.theta_hat

    @property
    def recorder(self) -> TrajectoryRecorder | None:
        """Per-step recorder of the output (set by the service for --trajectory / --plot)."""
        return self.output.recorder

    @recorder.setter
    def recorder(self, recorder: TrajectoryRecorder | None) -> None:
        self.output.recorder = recorder

    @property
    def last_error_norm_rad_s(self) -> float:
        return self.output.last_error_norm_rad_s

    # --- message entry point -------------------------------------------------------------

    def handle(self, msg: mavlink.MAVLink_message, arrival_s: float, address: object = None,
               send: Callable[[mavlink.MAVLink_message], None] | None = None) -> list[mavlink.MAVLink_message]:
        """Process one received message (from link ``address``); returns the messages to send (often none).

        With ``send``, each of them is also handed to it the moment it is ready, before the
        bookkeeping that only the next sample needs (the adaptation monitor, the sample
        gate's prediction): the live service sends from there, replay collects the return value.
        """
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        msg_id = msg.get_msgId()
        autopilot = self.identity.autopilot
        if autopilot is None:
            if self.identity.lock(msg, address, arrival_s):
                self.state = LoopState.ACTIVE
                self._adapt(AdaptState.FALLBACK, "no rate sample yet", arrival_s)
                self.events.append((mavlink.MAV_SEVERITY_INFO,
                                    f"companion: locked onto autopilot {source[0]}/{source[1]}"))
            return []
        if source != autopilot:
            if msg_id in self.output.operator_message_ids:
                return self._to_output(msg, send)
            if msg_id == mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET and self._reference is None:
                self._on_operator_command(msg)
            else:
                self.counters.foreign_messages += 1
            return []
        if msg_id == self._sample_id:
            sample = self.output.read_sample(msg)
            if sample is not None:
                return self._on_sample(msg, sample, arrival_s, autopilot, send)
        return []

    def handle_input(self, item: Any, arrival_s: float,
                     send: Callable[[Any], None] | None = None) -> list[Any]:
        """An input on the output's own link (px4-dds: a DDS sample), handled as :meth:`handle` handles
        the autopilot's messages: a rate sample is validated and answered while the output owns the
        actuators, answered by :meth:`AutopilotOutput.standby` while it does not (tracking then
        restarts when it does); anything else goes to :meth:`AutopilotOutput.observe`."""
        output = self.output
        sample = output.read_sample(item)
        if sample is not None and output.owns_actuators:
            return self._on_sample(item, sample, arrival_s, self._target(), send)
        if sample is None:
            messages = output.observe(item)
        else:
            self.restart_tracking()
            self._last_valid_arrival_s = arrival_s  # the output's link is alive: not stale
            if self.state is not LoopState.ACTIVE:
                self.state = LoopState.ACTIVE
            messages = output.standby(item)
        if send is not None:
            for message in messages:
                send(message)
        return messages

    def _target(self) -> tuple[int, int]:
        """The locked autopilot, else the configured one (an output with its own link may have no MAVLink)."""
        wanted = self.config.autopilot
        return self.identity.autopilot or (wanted.system_id or 1, wanted.component_id)

    def _to_output(self, msg: mavlink.MAVLink_message,
                   send: Callable[[Any], None] | None) -> list[mavlink.MAVLink_message]:
        """An operator's message the output takes itself (e.g. px4-dds's attitude setpoints): addressed
        and authorised as the loop's own rate commands are."""
        if (msg.target_system, msg.target_component) != self.identity.own_ids:
            self.counters.foreign_messages += 1
            return []
        if not self.identity.may_command(msg):
            self.counters.operator_unauthorised += 1
            return []
        self.counters.operator_commands += 1
        messages = self.output.observe(msg)
        if send is not None:
            for message in messages:
                send(message)
        return messages

    def is_sample(self, msg: mavlink.MAVLink_message) -> bool:
        """Whether ``msg`` is a rate-sample message from the locked autopilot (before any check)."""
        return (msg.get_msgId() == self._sample_id
                and (msg.get_srcSystem(), msg.get_srcComponent()) == self.identity.autopilot)

    def sample_time_s(self, msg: mavlink.MAVLink_message) -> float | None:
        """Timestamp (s, autopilot clock) of a rate sample from the locked autopilot, else None."""
        if not self.is_sample(msg):
            return None
        sample = self.output.read_sample(msg)
        return None if sample is None else sample[0]

    # --- operator rate commands (reference_source: mavlink) --------------------------------

    def _on_operator_command(self, msg: mavlink.MAVLink_message) -> None:
        if (msg.target_system, msg.target_component) != self.identity.own_ids:
            self.counters.foreign_messages += 1
            return
        if not self.identity.may_command(msg):
            self.counters.operator_unauthorised += 1
            return
        rates = (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)
        limit = self.config.max_command_rate_rad_s
        if not all(math.isfinite(v) and abs(v) <= limit for v in rates):
            self.counters.operator_rejected += 1
            self.events.append((mavlink.MAV_SEVERITY_WARNING,
                                f"companion: rate command {tuple(round(v, 4) for v in rates)} rad/s refused "
                                f"(limit {limit:.4g} rad/s)"))
            return
        self._operator_r[:] = rates
        self.counters.operator_commands += 1

    # --- the control step ------------------------------------------------------------------

    def _on_sample(self, msg: mavlink.MAVLink_message, sample: tuple[float, float, float, float],
                   arrival_s: float, autopilot: tuple[int, int],
                   send: Callable[[mavlink.MAVLink_message], None] | None) -> list[mavlink.MAVLink_message]:
        t_s, p, q, r = sample
        counters = self.counters
        if not (math.isfinite(p) and math.isfinite(q) and math.isfinite(r)):
            counters.skipped_non_finite += 1
            self._adapt(AdaptState.GATE, "sample not finite", arrival_s)
            return []
        limit = self._max_rate
        if abs(p) > limit or abs(q) > limit or abs(r) > limit:
            counters.skipped_implausible += 1
            self._adapt(AdaptState.GATE, "rate beyond safety.max_plausible_rate_deg_s", arrival_s)
            return []
        resumed = self.state is LoopState.SENSOR_FAULT
        if resumed and not self._frozen_sensor_moves(t_s, (p, q, r)):
            self._adapt(AdaptState.FALLBACK, "rate sensor frozen", arrival_s)
            return []
        x = self._x
        x[0], x[1], x[2] = p, q, r
        last = self._last_sample_s
        verdict = GateVerdict.ACCEPT_NO_ADAPT
        not_learnt = "first sample"
        if resumed:
            self.gate.reset()
            self._resync(x, f"companion: rate sensor moving again for {self._sensor_hold_s():g} s: actuator control "
                            f"resumed, tracking re-synchronised")
            not_learnt = "rate sensor moving again: tracking re-synchronised"
        elif last is None:
            self._t0_s = t_s
            self.output.resync(x)
            if self._theta_at_start is None:
                self._theta_at_start = self.output.theta_hat
        elif t_s <= last:
            if t_s > last - REBOOT_JUMP_S:
                counters.skipped_not_newer += 1
                self._adapt(AdaptState.GATE, "sample not newer than the last", arrival_s)
                return []
            counters.reboots += 1
            self._t0_s = t_s
            self.gate.reset()
            self._resync(x, f"companion: autopilot clock went back {last - t_s:.3f} s (reboot?): tracking restarted")
            not_learnt = "autopilot reboot: tracking restarted"
        elif self.rate_check is None and self._measure_rate(t_s, t_s - last):
            self.gate.reset()  # re-designed: the new output starts from this sample
            self.output.resync(x)
            not_learnt = "re-designed for the measured sample rate"
        elif t_s - last > self._gap_s:
            self.gate.reset()
            self._resync(x, f"companion: {t_s - last:.3f} s gap in telemetry: tracking re-synchronised")
            not_learnt = "gap in telemetry: tracking re-synchronised"
        else:
            verdict = self.gate.check(t_s, (p, q, r))
            if verdict is GateVerdict.EARLY:
                counters.skipped_early += 1
                self._adapt(AdaptState.GATE, "extra sample (closer than 0.75 periods to the last)", arrival_s)
                return []
            if verdict is GateVerdict.IMPLAUSIBLE:
                counters.skipped_unpredicted += 1
                self._watch_adaptation(implausible=True)
                self._adapt(AdaptState.GATE, "sample farther from the prediction than the frame allows", arrival_s)
                return []
            if verdict is GateVerdict.REANCHOR:
                counters.reanchors += 1
                self._resync(x, f"companion: {REANCHOR_AFTER + 1} samples in a row disagreed with the plant model: "
                                f"the {REANCHOR_AFTER + 1}th taken as the truth, tracking re-synchronised")
                not_learnt = "re-anchored on telemetry the model did not predict"
            elif verdict is GateVerdict.REPEATED:
                counters.repeated += 1
                if self._sensor_frozen(t_s, (p, q, r), arrival_s):
                    return []
                not_learnt = "rate sensor value repeated while the prediction moved"
            elif verdict is GateVerdict.ACCEPT_NO_ADAPT:
                not_learnt = f"{(t_s - last) / self.scenario.period_s:.1f} periods since the last accepted sample"
        self._last_sample_s = t_s
        self._last_valid_arrival_s = arrival_s
        if self.state is LoopState.STALE:
            self.state = LoopState.ACTIVE
            self.events.append((mavlink.MAV_SEVERITY_NOTICE, "companion: telemetry resumed, actuator control resumed"))
        counters.samples += 1

        assert self._t0_s is not None  # set by the first sample above
        reference_t_s = t_s - self._t0_s
        if self._reference is not None:
            self._reference.value_at(reference_t_s, self._r)
        else:
            self._r[:] = self._operator_r
        output = self.output
        monitored = self.monitor.fallback
        messages = output.respond(msg, t_s=t_s, x=x, r=self._r, reference_t_s=reference_t_s,
                                  target=autopilot, adapt=verdict is GateVerdict.ACCEPT and self._refused is None)
        if send is not None:
            for message in messages:
                send(message)
        output.settle()
        if self._refused is not None:
            self._adapt(AdaptState.OFF, self._refused, arrival_s)
        elif output.eta0 == 0.0:
            self._adapt(AdaptState.OFF, "adaptation disabled by the scenario", arrival_s)
        elif monitored:
            self._adapt(AdaptState.MONITOR, self.monitor.reason, arrival_s)
        elif output.adapted:
            self._adapt(AdaptState.LEARNING, "", arrival_s)
        else:
            self._adapt(AdaptState.GATE, not_learnt if verdict is not GateVerdict.ACCEPT
                        else "not learnt by the output (saturated step, or the flown table unknown)", arrival_s)
        self._watch_adaptation(implausible=False)
        self.gate.commit(t_s, (p, q, r), output.applied_u)
        if output.saturated:
            counters.saturated_steps += 1
        counters.commands += 1
        return messages

    def _adapt(self, state: AdaptState, reason: str, now_s: float) -> None:
        """What adaptation did with this sample, and why (the shares count from ``now_s``)."""
        self.adapt_state = state
        self.adapt_reason = reason
        self.adapt_shares.enter(state, now_s)

    # --- the sample rate ---------------------------------------------------------------------

    def _measure_rate(self, t_s: float, interval_s: float) -> bool:
        """Collect the stream's first intervals; once decided, act on a disagreement with
        ``rate_hz`` (module docstring). True when the output was re-designed now."""
        if self._rate_first_s is None:
            self._rate_first_s = t_s - interval_s
        if interval_s < REBOOT_JUMP_S:
            self._rate_intervals.append(interval_s)
        if t_s - self._rate_first_s < RATE_CHECK_S or len(self._rate_intervals) < RATE_CHECK_INTERVALS:
            return False
        measured_hz = 1.0 / typical_interval_s(self._rate_intervals)
        self._rate_intervals = []
        rate_hz = self.scenario.rate_hz
        check: dict[str, Any] = {"rate_hz": rate_hz, "measured_hz": measured_hz, "action": "agrees", "text": None}
        self.rate_check = check
        if abs(measured_hz / rate_hz - 1.0) <= RATE_TOLERANCE:
            return False
        rounded_hz = float(f"{measured_hz:.3g}")
        what = f"rate samples arrive at {rounded_hz:g} Hz, not rate_hz {rate_hz:g} Hz"
        failure = ""
        if self.config.safety.rate_mismatch == "redesign" and self._redesign is not None:
            scenario = dataclasses.replace(self.scenario, rate_hz=rounded_hz)
            try:
                output, design = self._redesign(scenario)
            except (ConfigError, DesignError) as exc:
                failure = f" (re-design for {rounded_hz:g} Hz failed: {exc})"
            else:
                output.recorder = self.output.recorder
                if self._theta_at_start is not None:
                    output.restore(self._theta_at_start)  # nothing learnt at the wrong rate is kept
                self._use(output, scenario)
                self.design = design
                check.update(action="redesigned", text=f"companion: {what}: re-designed for {rounded_hz:g} Hz "
                                                       f"(sample gate, reference model, learning-rate bound)")
                self.events.append((mavlink.MAV_SEVERITY_WARNING, check["text"]))
                return True
        self._refused = f"{what}: adaptation refused{failure}"
        self.output.fall_back(self.output.theta_hat)
        check.update(action="refused", text=f"companion: {self._refused}, {self.output.fallback_allocation} flies")
        self.events.append((mavlink.MAV_SEVERITY_WARNING, check["text"]))
        return False

    # --- a frozen rate sensor ----------------------------------------------------------------

    def _sensor_frozen(self, t_s: float, x: tuple[float, float, float], arrival_s: float) -> bool:
        """After a repeated sample: is the sensor frozen (``safety.frozen_after_s`` of repeats while the
        model predicted motion)? Then commands stop and the autopilot keeps control, said once."""
        gate = self.gate
        changed_at = gate.changed_at_s
        if (gate.frozen_samples < FROZEN_MIN_SAMPLES or changed_at is None
                or t_s - changed_at < self.config.safety.frozen_after_s):
            return False
        self.state = LoopState.SENSOR_FAULT
        self._frozen = x
        self._moving_since_s = None
        self._sensor_trips += 1
        self.counters.frozen_sensor += 1
        self.counters.skipped_frozen += 1
        self._last_sample_s = t_s
        self._adapt(AdaptState.FALLBACK, "rate sensor frozen", arrival_s)
        self.events.append((mavlink.MAV_SEVERITY_WARNING,
                            f"companion: rate sensor frozen: p, q, r = {x[0]:.4g}, {x[1]:.4g}, {x[2]:.4g} rad/s "
                            f"unchanged for {t_s - changed_at:.2f} s ({gate.frozen_samples} samples) while the "
                            f"model predicted motion: actuator commands stopped, adaptation frozen, autopilot has "
                            f"control"))
        return True

    def _frozen_sensor_moves(self, t_s: float, x: tuple[float, float, float]) -> bool:
        """While the sensor is frozen: True once its rates have changed at every sample for the hold
        (``safety.resume_after_s``, doubled for each earlier freeze); tracking then restarts."""
        previous, self._frozen = self._frozen, x
        if self._last_sample_s is not None and t_s <= self._last_sample_s:
            self.counters.skipped_not_newer += 1
            return False
        self._last_sample_s = t_s
        if x == previous:
            self._moving_since_s = None
        elif self._moving_since_s is None:
            self._moving_since_s = t_s
        if self._moving_since_s is None or t_s - self._moving_since_s < self._sensor_hold_s():
            self.counters.skipped_frozen += 1
            return False
        self.state = LoopState.ACTIVE
        self._frozen = None
        return True

    def _sensor_hold_s(self) -> float:
        """Moving rates needed to resume after a frozen sensor: ``resume_after_s``, doubled per earlier freeze."""
        return self.config.safety.resume_after_s * 2.0 ** min(self._sensor_trips - 1, MAX_HOLD_DOUBLINGS)

    def _watch_adaptation(self, *, implausible: bool) -> None:
        """Fixed allocation while theta_hat is outside its safe set or telemetry is implausible
        (rule in :mod:`mixers.safe_adaptation`); switches take effect from the next command. Adaptation
        refused for the run stays so."""
        if self._refused is not None:
            return
        monitor = self.monitor
        change = monitor.observe(implausible=implausible, theta_hat=self.output.theta_hat)
        if change is True:
            hold = monitor.restart_point(self.output.theta_hat)
            self.output.fall_back(hold)
            self.counters.fallbacks += 1
            hold_s = monitor.hold_samples / self.scenario.rate_hz
            resume = (f"resumes after {hold_s:g} s of consistent telemetry" if monitor.resumable(hold)
                      else "stays frozen until restart (the held estimate is outside half its bound)")
            self.events.append((mavlink.MAV_SEVERITY_WARNING,
                                f"companion: {monitor.reason}: {self.output.fallback_allocation}, adaptation frozen, "
                                f"{resume} (trip {monitor.trips_by_cause[monitor.cause or '']} for this cause)"))
        elif change is False:
            self.output.resume_adaptation()
            self.events.append((mavlink.MAV_SEVERITY_NOTICE,
                                f"companion: telemetry consistent again for "
                                f"{monitor.hold_samples / self.scenario.rate_hz:g} s, adaptive allocation resumed "
                                f"(after {monitor.reason})"))

    def restart_tracking(self) -> None:
        """The autopilot moved (relock): its clock may have restarted, so its next sample starts
        tracking afresh, as the first one did (theta_hat is kept)."""
        self._last_sample_s = None
        self.gate.reset()

    def _resync(self, x: np.ndarray, text: str) -> None:
        self.output.resync(x)
        self.counters.resyncs += 1
        self.events.append((mavlink.MAV_SEVERITY_NOTICE, text))

    # --- time-driven checks (called by the service, or by replay with log times) ----------

    @property
    def stale_deadline_s(self) -> float | None:
        """Arrival time (s, the clock ``handle`` is given) after which, with no further valid
        sample, :meth:`check_stale` turns ACTIVE into STALE; None when not ACTIVE."""
        last = self._last_valid_arrival_s
        if self.state is not LoopState.ACTIVE or last is None:
            return None
        return last + self._gap_s

    def check_stale(self, now_s: float) -> None:
        """ACTIVE -> STALE when no valid sample arrived for ``stale_after_periods`` periods."""
        if self.state is not LoopState.ACTIVE:
            return
        last = self._last_valid_arrival_s
        if last is not None and now_s - last > self._gap_s:
            self.state = LoopState.STALE
            self._adapt(AdaptState.FALLBACK, "telemetry stale", now_s)
            self.events.append((mavlink.MAV_SEVERITY_WARNING,
                                f"companion: no valid rate sample for {now_s - last:.3f} s: actuator commands "
                                f"stopped, adaptation frozen, autopilot has control"))

    # --- health telemetry ------------------------------------------------------------------

    def health_messages(self, time_boot_ms: int,
                        effectiveness: np.ndarray | None = None) -> list[mavlink.MAVLink_message]:
        """NAMED_VALUE_FLOAT ERR_NORM, LOOP_STATE, ADAPT, SKIPPED, then the output's EFF_i (``effectiveness``
        if given, e.g. computed elsewhere, else the output's estimate now) and THETA_i."""
        encode_float = self.mav.named_value_float_encode
        messages = [
            encode_float(time_boot_ms, b"ERR_NORM", self.last_error_norm_rad_s),
            encode_float(time_boot_ms, b"LOOP_STATE", float(self.state)),
            encode_float(time_boot_ms, b"ADAPT", float(self.adapt_state)),
            encode_float(time_boot_ms, b"SKIPPED", float(self.counters.skipped)),
        ]
        return messages + self.output.health_messages(self.mav, time_boot_ms, effectiveness)

    def adaptation_report(self, now_s: float) -> dict[str, Any]:
        """ADAPT's state and reason, and the share of each state over the last minute (by arrival
        time up to ``now_s``): for the health file and the periodic log line."""
        shares = self.adapt_shares.window_shares(now_s)
        return {"state": self.adapt_state.name.lower(), "reason": self.adapt_reason,
                "shares_last_60_s": {state.name.lower(): round(share, 4) for state, share in zip(
                    AdaptState, shares, strict=True)}}


def service_design(config: ServiceConfig, scenario: Scenario) -> Design:
    """The scenario's own design, or for live operator commands one whose envelope is
    ``max_command_rate`` on every axis (bound (19) for any command inside it)."""
    if config.reference_source == "scenario":
        return scenario.design()
    return make_design(
        M=effectiveness_matrix(scenario.frame), inertia_kg_m2=scenario.frame.inertia_kg_m2,
        period_s=scenario.period_s, continuous_A=scenario.continuous_A, R=scenario.adaptation.R,
        r_star=math.sqrt(3.0) * config.max_command_rate_rad_s,
    )


def _sample_gate(config: ServiceConfig, scenario: Scenario) -> SampleGate:
    """The gate of :mod:`mixers.safe_adaptation` for the frame's torque rows (3, l), whatever is allocated."""
    command_map = scenario.command_map()
    if command_map is None:
        raise ConfigError(f"frame '{scenario.frame.name}': mass_kg is needed to map commands to rotor speeds")
    M = effectiveness_matrix(scenario.frame)
    A, B = plant_matrices(scenario.frame.inertia_kg_m2, scenario.period_s)
    alpha_max = max_angular_acceleration(M, scenario.frame.inertia_kg_m2, command_map.u_min, command_map.u_max)
    return SampleGate(A=A, B=B, M=M, period_s=scenario.period_s, alpha_max_rad_s2=alpha_max,
                      margin=config.safety.prediction_margin, floor_rad_s=config.safety.prediction_floor_rad_s)


def check_known_sample_rate(config: ServiceConfig, scenario: Scenario) -> None:
    """ConfigError when the autopilot's sample rate is known before the start (config
    ``sample_rate_hz``, the ArduPilot bridge's tick) and the scenario's ``rate_hz`` disagrees."""
    known = known_sample_rate(config)
    if known is not None and abs(known[0] / scenario.rate_hz - 1.0) > 1e-9:
        raise ConfigError(f"rate_hz: {scenario.rate_hz:g} Hz (scenario '{scenario.name}') disagrees with the "
                          f"autopilot's sample rate {known[0]:g} Hz ({known[1]}): set rate_hz: {known[0]:g}")


def build_loop(config: ServiceConfig, scenario: Scenario, mav: mavlink.MAVLink,
               identity: Identity | None = None) -> tuple[ControlLoop, Design]:
    """The control loop the service and replay run, with the output ``config.output`` (each
    output validates its learning rate against its bound (19)); theta_hat is projected onto
    ``safety.theta_bound``, else the scenario's, else a radius the output derives from the frame;
    a known sample rate is checked first (:func:`check_known_sample_rate`)."""
    check_known_sample_rate(config, scenario)

    def redesign(at: Scenario) -> tuple[AutopilotOutput, Design]:
        design = service_design(config, at)
        theta_bound = config.safety.theta_bound or at.adaptation.theta_bound
        return make_output(config, at if theta_bound is None else scenario_with_theta_bound(at, theta_bound),
                           design), design

    output, design = redesign(scenario)
    loop = ControlLoop(config=config, scenario=scenario, output=output, mav=mav, identity=identity,
                       redesign=redesign, design=design)
    return loop, design


def scenario_with_theta_bound(scenario: Scenario, theta_bound: float) -> Scenario:
    return dataclasses.replace(scenario, adaptation=dataclasses.replace(scenario.adaptation, theta_bound=theta_bound))
