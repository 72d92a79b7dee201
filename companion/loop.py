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
2. after a gap of more than ``stale_after_periods`` control periods in the
   samples' own timestamps, re-synchronise the reference model to the measured
   state and skip the adaptation across the gap (theta_hat is kept);
3. the output answers it: ``px4-actuator-control`` runs one
   :meth:`mixers.controller.RateController.step` and sends SET_ACTUATOR_CONTROL_TARGET,
   ``ardupilot-lua`` learns from the autopilot's own command and sends factor tables.

With HIGHRES_IMU telemetry the body-z specific force ``zacc`` (m/s^2) feeds the ``EFF_i``
estimate of ``moments_and_thrust`` (see :mod:`companion.outputs.px4_actuator_control`).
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
from mixers.errors import ConfigError
from mixers.geometry import effectiveness_matrix
from mixers.safe_adaptation import AdaptationMonitor, GateVerdict, SampleGate, max_angular_acceleration
from mixers.scenario import AXES, Scenario

from .config import ServiceConfig
from .identity import Identity
from .outputs import AutopilotOutput, make_output
from .outputs.base import TrajectoryRecorder, output_text

#: STATUSTEXT the service sends the moment it stops answering; replay stops comparing there.
STREAM_END_TEXT = "companion: stopping, actuator stream ended"
#: A sample timestamp this far behind the last one means the autopilot rebooted.
REBOOT_JUMP_S = 1.0


class LoopState(enum.IntEnum):
    """Reported in HEARTBEAT.system_status and as NAMED_VALUE_FLOAT LOOP_STATE."""

    WAITING = 0  # no autopilot heartbeat yet
    ACTIVE = 1  # answering every valid sample
    STALE = 2  # no valid sample for stale_after_periods: no commands, adaptation frozen


@dataclass(slots=True)
class LoopCounters:
    samples: int = 0
    commands: int = 0
    skipped_non_finite: int = 0
    skipped_implausible: int = 0
    skipped_not_newer: int = 0
    skipped_early: int = 0  # extra samples closer than 0.75 periods to the last accepted one
    skipped_unpredicted: int = 0  # farther from the one-step prediction than the frame allows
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
                + self.skipped_unpredicted)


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
    """

    def __init__(self, *, config: ServiceConfig, scenario: Scenario, output: AutopilotOutput,
                 mav: mavlink.MAVLink, identity: Identity | None = None) -> None:
        self.config = config
        self.scenario = scenario
        self.output = output
        self.mav = mav
        self.state = LoopState.WAITING
        self.counters = LoopCounters()
        self.identity = identity or Identity(config, mav, signed=False, track_address=False)
        self.events: deque[tuple[int, str]] = deque(maxlen=64)  # (MAV_SEVERITY, text) for STATUSTEXT
        self.events.append((mavlink.MAV_SEVERITY_INFO, output_text(output.name)))  # replay reads it from the tlog
        output.events = self.events  # the output's own events (e.g. what the autopilot side reports)
        self._gap_s = config.safety.stale_after_periods * scenario.period_s
        self._max_rate = config.safety.max_plausible_rate_rad_s
        self._sample_id = output.sample_message_id
        self._reference = scenario.reference if config.reference_source == "scenario" else None
        self._operator_r = np.zeros(AXES)
        self._r = np.zeros(AXES)
        self._x = np.zeros(AXES)
        self._t0_s: float | None = None
        self._last_sample_s: float | None = None
        self._last_valid_arrival_s: float | None = None
        self.gate = _sample_gate(config, scenario)
        self.monitor = AdaptationMonitor(output.safe_radius, resume_samples=max(1, math.ceil(
            config.safety.resume_after_s * scenario.rate_hz)))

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
            return []
        limit = self._max_rate
        if abs(p) > limit or abs(q) > limit or abs(r) > limit:
            counters.skipped_implausible += 1
            return []
        x = self._x
        x[0], x[1], x[2] = p, q, r
        last = self._last_sample_s
        verdict = GateVerdict.ACCEPT_NO_ADAPT
        if last is None:
            self._t0_s = t_s
            self.output.resync(x)
        elif t_s <= last:
            if t_s > last - REBOOT_JUMP_S:
                counters.skipped_not_newer += 1
                return []
            counters.reboots += 1
            self._t0_s = t_s
            self.gate.reset()
            self._resync(x, f"companion: autopilot clock went back {last - t_s:.3f} s (reboot?): tracking restarted")
        elif t_s - last > self._gap_s:
            self.gate.reset()
            self._resync(x, f"companion: {t_s - last:.3f} s gap in telemetry: tracking re-synchronised")
        else:
            verdict = self.gate.check(t_s, (p, q, r))
            if verdict is GateVerdict.EARLY:
                counters.skipped_early += 1
                return []
            if verdict is GateVerdict.IMPLAUSIBLE:
                counters.skipped_unpredicted += 1
                self._watch_adaptation(implausible=True)
                return []
            if verdict is GateVerdict.REANCHOR:
                counters.reanchors += 1
                self._resync(x, "companion: telemetry disagreed with the plant model "
                                "4 times in a row: taken as the truth, tracking re-synchronised")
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
        messages = self.output.respond(msg, t_s=t_s, x=x, r=self._r, reference_t_s=reference_t_s,
                                       target=autopilot, adapt=verdict is GateVerdict.ACCEPT)
        if send is not None:
            for message in messages:
                send(message)
        self.output.settle()
        self._watch_adaptation(implausible=False)
        self.gate.commit(t_s, (p, q, r), self.output.applied_u)
        if self.output.saturated:
            counters.saturated_steps += 1
        counters.commands += 1
        return messages

    def _watch_adaptation(self, *, implausible: bool) -> None:
        """Fixed allocation while theta_hat is outside its safe set or telemetry is implausible
        (rule in :mod:`mixers.safe_adaptation`); switches take effect from the next command."""
        monitor = self.monitor
        change = monitor.observe(implausible=implausible, theta_hat=self.output.theta_hat)
        if change is True:
            self.output.fall_back(monitor.restart_point(self.output.theta_hat))
            self.counters.fallbacks += 1
            self.events.append((mavlink.MAV_SEVERITY_WARNING,
                                f"companion: {monitor.reason}: {self.output.fallback_allocation}, adaptation frozen"))
        elif change is False:
            self.output.resume_adaptation()
            self.events.append((mavlink.MAV_SEVERITY_NOTICE, "companion: telemetry consistent again, "
                                                             "adaptive allocation resumed"))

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
            self.events.append((mavlink.MAV_SEVERITY_WARNING,
                                f"companion: no valid rate sample for {now_s - last:.3f} s: actuator commands "
                                f"stopped, adaptation frozen, autopilot has control"))

    # --- health telemetry ------------------------------------------------------------------

    def health_messages(self, time_boot_ms: int) -> list[mavlink.MAVLink_message]:
        """NAMED_VALUE_FLOAT ERR_NORM, LOOP_STATE, SKIPPED, then the output's EFF_i and THETA_i."""
        encode_float = self.mav.named_value_float_encode
        messages = [
            encode_float(time_boot_ms, b"ERR_NORM", self.last_error_norm_rad_s),
            encode_float(time_boot_ms, b"LOOP_STATE", float(self.state)),
            encode_float(time_boot_ms, b"SKIPPED", float(self.counters.skipped)),
        ]
        return messages + self.output.health_messages(self.mav, time_boot_ms)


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


def build_loop(config: ServiceConfig, scenario: Scenario, mav: mavlink.MAVLink,
               identity: Identity | None = None) -> tuple[ControlLoop, Design]:
    """The control loop the service and replay run, with the output ``config.output`` (each
    output validates its learning rate against its bound (19)); theta_hat is projected onto
    ``safety.theta_bound``, else the scenario's, else a radius the output derives from the frame."""
    design = service_design(config, scenario)
    theta_bound = config.safety.theta_bound or scenario.adaptation.theta_bound
    if theta_bound is not None:
        scenario = scenario_with_theta_bound(scenario, theta_bound)
    output = make_output(config, scenario, design)
    return ControlLoop(config=config, scenario=scenario, output=output, mav=mav, identity=identity), design


def scenario_with_theta_bound(scenario: Scenario, theta_bound: float) -> Scenario:
    return dataclasses.replace(scenario, adaptation=dataclasses.replace(scenario.adaptation, theta_bound=theta_bound))
