"""The live service: a thin asyncio layer around :class:`companion.loop.ControlLoop`.

Transport, scheduling, timeouts and shutdown only; the control step happens
inside the link's receive callback (no task switch, no timer: asyncio timers
wake ~0.6 ms late). Periodic tasks in one TaskGroup:

- ``heartbeat``  1 Hz HEARTBEAT (component 191, MAV_TYPE_ONBOARD_CONTROLLER,
  autopilot INVALID, system_status from the loop's true state);
- ``health``     NAMED_VALUE_FLOAT / DEBUG_VECT at ``health_rate_hz`` (none at 0), sent by the
  receive path right after its next command (the gap before the next sample; the task sends
  them itself only when no command goes out within :data:`HEALTH_GRACE_PERIODS` control
  periods): sent from the task they waited in front of a sample. An ``EFF_i`` estimate that
  costs a linear programme (1-2.5 ms, ``moments_and_thrust``) runs in one worker process
  (:class:`EstimateWorker`) and the messages carry the last one finished: a thread would hold
  the GIL against the receive path (measured: wake-ups 0.4 ms late at p50, 7.5 ms at most,
  against 0.07 and 0.3 ms without it);
- ``supervise``  STATUSTEXT for loop events, theta_hat checkpoints, the health file, the
  periodic log line (every :data:`STATUS_LOG_S`) and the systemd watchdog; it sleeps until the
  next of those is due (at most :data:`SUPERVISE_MAX_SLEEP_S`), not every control period: at
  1 kHz a wake per period cost as much as the control step.
- ``output link``  the output's own link to the autopilot when it has one (px4-dds: DDS,
  :mod:`companion.dds_link`), whose inputs come to :meth:`Service.on_output_input`.

Stale telemetry is caught by a timer armed for the moment the loop would go stale
(:attr:`companion.loop.ControlLoop.stale_deadline_s`) and moved on when it fires early;
events and state changes from the receive path are reported from there at once.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import multiprocessing
import time
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavio.codec import MavlinkCodec
from mavio.signing import SigningGuard, load_signing_key
from mavio.statustext import StatustextEncoder
from mavio.tlog import TlogWriter
from mavio.transport import Link, open_link
from mavio.url import parse_url
from mixers.design import Design
from mixers.errors import ConfigError
from mixers.scenario import AXES, Scenario

from .atomic import write_atomic
from .checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from .config import ServiceConfig
from .identity import Identity, check_can_fly, requires_signature
from .loop import STREAM_END_TEXT, LoopState, build_loop
from .notify import SystemdNotifier
from .outputs import OUTPUTS
from .outputs.base import EstimateJob, TrajectoryRecorder, scenario_text
from .progress import ProgressWatchdog
from .trajectory import Trajectory

log = logging.getLogger(__name__)

_SYSTEM_STATUS = {
    LoopState.WAITING: mavlink.MAV_STATE_STANDBY,
    LoopState.ACTIVE: mavlink.MAV_STATE_ACTIVE,
    LoopState.STALE: mavlink.MAV_STATE_CRITICAL,
    LoopState.SENSOR_FAULT: mavlink.MAV_STATE_CRITICAL,
}
_LOG_LEVEL = {mavlink.MAV_SEVERITY_INFO: logging.INFO, mavlink.MAV_SEVERITY_NOTICE: logging.WARNING,
              mavlink.MAV_SEVERITY_WARNING: logging.WARNING}
_MAX_RECORDED_STEPS = 2_000_000
#: Re-opening a lost tcp/serial link: first retry after this, doubling up to the maximum (s).
RECONNECT_FIRST_S = 0.1
RECONNECT_MAX_S = 1.0
#: Loop events sent as STATUSTEXT (and logged) per second at most; the rest are counted.
STATUSTEXT_PER_S = 5
#: The supervisor looks at the loop at least this often (s), whatever else is due.
SUPERVISE_MAX_SLEEP_S = 0.1
#: ... and it and the stale timer wait at least this long (s): a deadline due now cannot spin.
SUPERVISE_MIN_SLEEP_S = 1e-4
#: The periodic log line (state, counters, adaptation shares) every this many seconds.
STATUS_LOG_S = 10.0
#: An EFF_i estimate not back from the worker after this long is given up (s).
ESTIMATE_TIMEOUT_S = 10.0
#: ... and one is started at most this often (s): EFF_i averages the last second of flight, and at
#: health_rate_hz 50 a linear programme per message took a tenth of a core beside the loop.
ESTIMATE_EVERY_S = 0.5
#: Health telemetry waits this many control periods for a command to follow (see the docstring).
HEALTH_GRACE_PERIODS = 2.0


def _check_output_directories(config: ServiceConfig) -> None:
    """Files the service writes must have a directory to go to, before anything starts."""
    for key, path in (("tlog", config.tlog), ("checkpoint.path", config.checkpoint.path),
                      ("health_file", config.health_file)):
        if path is not None and not path.parent.is_dir():
            raise ConfigError(f"{key}: directory '{path.parent}' of '{path}' does not exist")


class EstimateWorker:
    """One worker process for ``EFF_i`` estimates, started at the first job (spawned: a fork of a
    process with an event loop and threads is not safe). :meth:`latest` never waits."""

    def __init__(self) -> None:
        self._pool: ProcessPoolExecutor | None = None
        self._pending: Future[np.ndarray] | None = None
        self._started_s = -ESTIMATE_EVERY_S
        self.result: np.ndarray | None = None

    def latest(self, job: Callable[[], EstimateJob]) -> np.ndarray | None:
        """The last estimate finished (None before one); a new one from ``job()`` goes to the worker
        when it is idle and the last started :data:`ESTIMATE_EVERY_S` ago."""
        pending = self._pending
        if pending is not None:
            if pending.done():
                self._pending = None
                try:
                    self.result = pending.result()
                except Exception as exc:  # the estimate's own error (e.g. a solver failure): say it, go on
                    log.warning("EFF_i estimate failed in the worker: %s", exc)
            elif time.monotonic() - self._started_s > ESTIMATE_TIMEOUT_S:
                log.warning("EFF_i estimate not back after %.0f s: given up", ESTIMATE_TIMEOUT_S)
                self._pending = None
        now = time.monotonic()
        if self._pending is None and now - self._started_s >= ESTIMATE_EVERY_S:
            if self._pool is None:
                self._pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"))
            self._pending = self._pool.submit(job())
            self._started_s = now
        return self.result

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None


@dataclass(frozen=True, kw_only=True, slots=True)
class RunLimits:
    """Optional ends of a run: after ``max_steps`` commands or ``duration_s`` wall seconds."""

    max_steps: int | None = None
    duration_s: float | None = None


class Service:
    """One companion instance. Construct, then ``await run()``; ``stop()`` ends it cleanly."""

    def __init__(self, config: ServiceConfig, scenario: Scenario, *, limits: RunLimits = RunLimits(),
                 record: bool = False) -> None:
        self.config = config
        self.scenario = scenario
        self.limits = limits
        check_can_fly(config)
        _check_output_directories(config)
        self.signing = (None if config.signing is None else
                        SigningGuard(load_signing_key(config.signing.key_file, "signing.key_file"),
                                     require=config.signing.require))
        self.codec = MavlinkCodec(config.system_id or 1, config.component_id, dialect="ardupilotmega",
                                  signing=self.signing)
        self.identity = Identity(config, self.codec.mav, signed=requires_signature(config),
                                 track_address=parse_url(config.connect).scheme == "udpin")
        self.loop, _ = build_loop(config, scenario, self.codec.mav, self.identity)
        # After the output's name: replay flies the log with the scenario it names (config.scenario, from which
        # `companion run` loaded ``scenario``).
        self.loop.events.append((mavlink.MAV_SEVERITY_INFO, scenario_text(config.scenario)))
        self.estimator = EstimateWorker()
        link = OUTPUTS[config.output].link
        #: The output's own link to the autopilot (px4-dds: DDS), None when it speaks MAVLink.
        self.output_link = None if link is None else link(self)
        if record:
            self.loop.recorder = TrajectoryRecorder(max_rows=limits.max_steps or _MAX_RECORDED_STEPS)
        self.notifier = SystemdNotifier()
        self.link: Link | None = None
        self.tlog: TlogWriter | None = None
        self.latencies_ns: list[int] | None = None
        self._stop = asyncio.Event()  # binds to the running loop on first wait (Python >= 3.10)
        self._answering = True
        self._started_s = time.monotonic()
        self._statustext = StatustextEncoder(mavlink)
        self._ready_sent = False
        self._reported_state = self.loop.state
        self._stale_timer: asyncio.TimerHandle | None = None
        self._unrecorded: tuple[bytes, int] | None = None  # received, for the tlog (see _on_bytes)
        # Set while run() serves: the stale timer needs it, and a receive path fed directly
        # (tests, tools) without a running loop arms none.
        self._event_loop: asyncio.AbstractEventLoop | None = None
        self._statustext_window_s = 0.0
        self._statustext_sent = 0
        self._suppressed = 0
        # Operators' messages the loop takes: its rate commands, and what the output takes itself.
        self._operator_ids = (({mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET} if config.reference_source == "mavlink"
                               else set()) | self.loop.output.operator_message_ids)
        self.foreign_packets = 0
        # Rate samples from the locked autopilot handed to the loop, counted outside it: a
        # handler that stops answering them shows as arrivals without answers (watchdog).
        self.samples_arrived = 0
        self.reconnects = 0
        self.reconnect_times_s: list[float] = []  # link lost -> open again, per reconnect
        self.exit_code = 0  # 1: the link was lost and reconnect is off
        self._progress = ProgressWatchdog()
        self._health_due = False  # the receive path sends health telemetry after its next command

    @property
    def design(self) -> Design:
        """The design flown (the loop's: a re-design for the measured sample rate replaces it)."""
        assert self.loop.design is not None  # build_loop gives one
        return self.loop.design

    # --- lifecycle ---------------------------------------------------------------------------

    def stop(self) -> None:
        self._stop.set()

    async def run(self) -> None:
        self._event_loop = asyncio.get_running_loop()
        self._load_checkpoint()
        if self.config.health_rate_hz > 0.0 and self.loop.output.effectiveness_is_costly:
            # The worker starts (spawns, imports scipy) before the autopilot streams.
            self.estimator.latest(self.loop.output.effectiveness_job)
        if self.config.tlog is not None:
            self.tlog = TlogWriter(self.config.tlog)
        self.link = await open_link(self.config.connect)
        try:
            if self.identity.track_address:
                self.link.lock_peer(None)  # no destination until the autopilot is identified
            self.link.set_receiver(self._on_bytes)  # only now: bytes may already be waiting
            self._announce_address()
            async with asyncio.TaskGroup() as group:
                tasks = [group.create_task(self._heartbeat(), name="heartbeat"),
                         group.create_task(self._health(), name="health"),
                         group.create_task(self._supervise(), name="supervise"),
                         group.create_task(self._keep_link(), name="link")]
                if self.output_link is not None:
                    tasks.append(group.create_task(self.output_link.run(), name="output link"))
                await self._wait_for_end()
                for task in tasks:
                    task.cancel()
        finally:
            await self._shutdown()

    async def _wait_for_end(self) -> None:
        if self.limits.duration_s is None:
            await self._stop.wait()
            return
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(self.limits.duration_s):
                await self._stop.wait()

    async def _keep_link(self) -> None:
        """A tcp/serial link that closes is re-opened with bounded back-off (``reconnect``), or
        the service stops with exit code 1. UDP and tcpin links do not close by themselves."""
        while True:
            assert self.link is not None
            await self.link.wait_closed()
            lost_s = time.monotonic()
            if not self.config.reconnect:
                log.error("link %s lost; reconnect is off: stopping (exit 1)", self.link.address)
                self.exit_code = 1
                self.stop()
                return
            log.warning("link %s lost: re-opening", self.link.address)
            delay_s = RECONNECT_FIRST_S
            while True:
                try:
                    link = await open_link(self.config.connect)
                    break
                except OSError as exc:
                    log.info("re-opening %s failed (%s); next try in %.1f s", self.link.address, exc, delay_s)
                    await asyncio.sleep(delay_s)
                    delay_s = min(2.0 * delay_s, RECONNECT_MAX_S)
            if self.identity.track_address:
                link.lock_peer(self.identity.address)  # a re-opened udpin socket keeps the autopilot's address
            old, self.link = self.link, link  # senders use the new link from here on
            self.codec.forget_sources()
            self.loop.restart_tracking()
            link.set_receiver(self._on_bytes)
            with contextlib.suppress(OSError):
                await old.close()
            self.reconnects += 1
            self.reconnect_times_s.append(time.monotonic() - lost_s)
            text = f"companion: link {link.address} re-opened after {self.reconnect_times_s[-1]:.2f} s"
            self.loop.events.append((mavlink.MAV_SEVERITY_NOTICE, text))

    def _announce_address(self) -> None:
        assert self.link is not None
        address, local = self.link.address, self.link.local_address
        if local is not None and address.scheme in ("udpin", "tcpin"):
            host = f"[{local[0]}]" if ":" in local[0] else local[0]
            print(f"companion: listening on {address.scheme}://{host}:{local[1]}", flush=True)
        else:
            print(f"companion: connected to {address}", flush=True)
        log.info("link %s open; waiting for an autopilot heartbeat", address)

    def _end_actuator_stream(self) -> None:
        """Stop answering and say so at once, so the log marks where the stream ended."""
        if not self._answering:
            return
        self._answering = False
        if self.link is not None and not self.link.closed:
            self._send_statustext(mavlink.MAV_SEVERITY_NOTICE, STREAM_END_TEXT)

    async def _shutdown(self) -> None:
        if self._stale_timer is not None:
            self._stale_timer.cancel()
            self._stale_timer = None
        self._event_loop = None
        self._end_actuator_stream()
        self.estimator.close()
        self.notifier.stopping()
        self.notifier.close()
        self._save_checkpoint()
        if self.link is not None:
            await self.link.close()
        if self.tlog is not None:
            self.tlog.close()
        log.info("stopped after %d commands (%d samples skipped)", self.loop.counters.commands,
                 self.loop.counters.skipped)

    # --- receive path: the control step runs here -------------------------------------------

    def _on_bytes(self, data: bytes, source: object) -> None:
        received_ns = time.perf_counter_ns() if self.latencies_ns is not None else 0
        arrival_s = time.monotonic()
        loop, identity, link = self.loop, self.identity, self.link
        assert link is not None
        from_stranger = not identity.from_autopilot_address(source, arrival_s)
        for msg in self.codec.parse(data, source, datagram=link.datagrams):
            if from_stranger:
                announcement = identity.consider_relock(msg, source, arrival_s)
                if announcement is not None:
                    from_stranger = False
                    link.lock_peer(source)
                    loop.restart_tracking()
                    loop.events.append((mavlink.MAV_SEVERITY_NOTICE, announcement))
                elif msg.get_msgId() not in self._operator_ids:
                    self.foreign_packets += 1  # on udpin only the autopilot's address is listened to
                    continue
                # else: an operator's command; the loop checks it
            if self.tlog is not None:
                # Recorded after the answer left (by _send, in order) or below: the file write is
                # no part of the answer time. Stamped now, when it arrived.
                self._unrecorded = (msg.get_msgbuf(), time.time_ns() // 1000)
            if not self._answering:
                self._record_received()
                continue
            locked_before = loop.autopilot is not None
            if locked_before and loop.is_sample(msg):
                self.samples_arrived += 1
            try:
                commands = loop.handle(msg, arrival_s, source, send=self._send)  # sends as soon as ready
            finally:
                self._record_received()  # also if handling raised: the tlog keeps what came in
            if not locked_before and loop.autopilot is not None:
                self._on_locked(source)
            if commands:
                if self.latencies_ns is not None:
                    self.latencies_ns.append(time.perf_counter_ns() - received_ns)
                if self._health_due:
                    self._send_health()
                if self.limits.max_steps is not None and loop.counters.commands >= self.limits.max_steps:
                    self._end_actuator_stream()
                    self.stop()
            if loop.events or loop.state is not self._reported_state:
                self._report_loop(arrival_s)  # after the commands: they go first

    def on_output_input(self, item: object) -> None:
        """An input on the output's own link (px4-dds: a DDS sample, in the event loop): handled as
        :meth:`_on_bytes` handles a MAVLink message, answered through the link at once."""
        if not self._answering:
            return
        assert self.output_link is not None
        loop = self.loop
        arrival_s = time.monotonic()
        if loop.output.owns_actuators and loop.output.read_sample(item) is not None:
            self.samples_arrived += 1  # the watchdog's due answers (standby ones are no commands)
        commands = loop.handle_input(item, arrival_s, send=self.output_link.send)
        if commands and self.limits.max_steps is not None and loop.counters.commands >= self.limits.max_steps:
            self._end_actuator_stream()
            self.stop()
        if loop.events or loop.state is not self._reported_state:
            self._report_loop(arrival_s)

    def output_link_failed(self, text: str) -> None:
        """The output's own link cannot go on: stop with exit code 1, saying why."""
        log.error("%s: stopping (exit 1)", text)
        self.exit_code = 1
        self.stop()

    def _on_locked(self, source: object) -> None:
        assert self.link is not None and self.loop.autopilot is not None
        if self.identity.track_address:
            self.link.lock_peer(source)
        log.info("locked onto autopilot %d/%d at %s", *self.loop.autopilot, source)
        if not self._ready_sent:
            self.notifier.ready(status="autopilot link up")
            self._ready_sent = True

    def _send(self, msg: mavlink.MAVLink_message) -> None:
        assert self.link is not None
        packet = self.codec.encode(msg)
        self.link.send(packet)
        if self.tlog is not None:
            self._record_received()
            self.tlog.write(packet)

    def _record_received(self) -> None:
        """Write the message being handled to the tlog, if not done yet (see _on_bytes)."""
        if self._unrecorded is not None and self.tlog is not None:
            packet, time_us = self._unrecorded
            self._unrecorded = None
            self.tlog.write(packet, time_us)

    def _send_statustext(self, severity: int, text: str) -> None:
        for msg in self._statustext.messages(severity, text):
            self._send(msg)

    # --- periodic tasks ----------------------------------------------------------------------

    def _send_heartbeat(self) -> None:
        self._reported_state = self.loop.state
        self._send(self.codec.mav.heartbeat_encode(
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
            _SYSTEM_STATUS[self._reported_state]))

    async def _heartbeat(self) -> None:
        while True:
            self._send_heartbeat()  # and at once on every state change (see _supervise)
            await asyncio.sleep(1.0)

    def _report_events(self, now: float) -> None:
        """Loop events to the log and as STATUSTEXT, at most STATUSTEXT_PER_S a second; the
        rest are counted and summed up once a second (a refusal storm is one line a second)."""
        if now - self._statustext_window_s >= 1.0:
            if self._suppressed:
                text = f"companion: {self._suppressed} more messages suppressed in the last second"
                log.warning("%s", text)
                self._send_statustext(mavlink.MAV_SEVERITY_WARNING, text)
            self._statustext_window_s, self._statustext_sent, self._suppressed = now, 0, 0
        while self.loop.events:
            severity, text = self.loop.events.popleft()
            if self._statustext_sent >= STATUSTEXT_PER_S:
                self._suppressed += 1
                continue
            self._statustext_sent += 1
            log.log(_LOG_LEVEL.get(severity, logging.INFO), "%s", text)
            self._send_statustext(severity, text)

    async def _health(self) -> None:
        if self.config.health_rate_hz == 0.0:
            return
        period_s = 1.0 / self.config.health_rate_hz
        while True:
            await asyncio.sleep(period_s)
            if self.loop.autopilot is None:
                continue
            self._health_due = True
            await asyncio.sleep(min(0.5 * period_s, HEALTH_GRACE_PERIODS * self.loop.scenario.period_s))
            if self._health_due:  # no command went out meanwhile (no samples, stale telemetry)
                self._send_health()

    def _send_health(self) -> None:
        self._health_due = False
        time_boot_ms = int((time.monotonic() - self._started_s) * 1000) & 0xFFFFFFFF
        output = self.loop.output
        effectiveness = None
        if output.effectiveness_is_costly:
            latest = self.estimator.latest(output.effectiveness_job)
            effectiveness = np.full(output.motor_count, np.nan) if latest is None else latest
        for msg in self.loop.health_messages(time_boot_ms, effectiveness):
            self._send(msg)

    def _report_loop(self, now: float) -> None:
        """HEARTBEAT at once when the loop's state changed, then its events; an ACTIVE loop
        gets its stale-telemetry timer."""
        if self.loop.state is not self._reported_state:
            self._send_heartbeat()
        self._report_events(now)
        if self._stale_timer is None:
            self._arm_stale_check()

    def _arm_stale_check(self) -> None:
        deadline = self.loop.stale_deadline_s
        if deadline is not None and self._event_loop is not None:
            self._stale_timer = self._event_loop.call_later(
                max(deadline - time.monotonic(), SUPERVISE_MIN_SLEEP_S), self._check_stale)

    def _check_stale(self) -> None:
        self._stale_timer = None
        now = time.monotonic()
        self.loop.check_stale(now)
        self._report_loop(now)  # re-arms while samples keep the loop ACTIVE

    async def _supervise(self) -> None:
        checkpoint_s = self.config.checkpoint.interval_s
        watchdog_s = self.notifier.watchdog_interval_s()
        next_checkpoint = next_watchdog = next_second = time.monotonic()
        next_status = next_second + STATUS_LOG_S
        while True:
            now = time.monotonic()
            self.loop.check_stale(now)  # the timer's backstop
            self._report_loop(now)
            if now >= next_checkpoint + checkpoint_s:
                next_checkpoint = now
                self._save_checkpoint()
            if watchdog_s is not None and now >= next_watchdog:
                next_watchdog = now + watchdog_s
                counters = self.loop.counters
                if self._progress.should_feed(arrived=self.samples_arrived,
                                              handled=counters.commands + counters.skipped):
                    self.notifier.watchdog()
                else:
                    log.error("control path stuck: rate samples arrive, none answered or refused; "
                              "watchdog not fed")
            if now >= next_second:
                next_second = now + 1.0
                if self.tlog is not None:
                    self.tlog.flush()  # a crash loses at most the last second, even when traffic stops
                if self.config.health_file is not None:
                    self._write_health_file(now)
            if now >= next_status:
                next_status = now + STATUS_LOG_S
                log.info("%s", self.status_line(now))
            wake = min(now + SUPERVISE_MAX_SLEEP_S, next_second, next_checkpoint + checkpoint_s)
            if watchdog_s is not None:
                wake = min(wake, next_watchdog)
            await asyncio.sleep(max(wake - time.monotonic(), SUPERVISE_MIN_SLEEP_S))

    # --- persistence ---------------------------------------------------------------------------

    def _load_checkpoint(self) -> None:
        path = self.config.checkpoint.path
        if path is None:
            return
        for stale in path.parent.glob(f".{path.name}.*.tmp"):  # left by a process killed mid-write
            with contextlib.suppress(OSError):
                stale.unlink()
                log.warning("removed %s, a checkpoint write that never finished", stale)
        if not path.exists():
            return
        try:
            theta = load_checkpoint(path, frame_name=self.scenario.frame.name, M=self.loop.output.checkpoint_M)
        except CheckpointError as exc:
            log.warning("%s: ignored, starting from theta_hat = 0", exc)
            self.loop.events.append((mavlink.MAV_SEVERITY_WARNING, f"companion: checkpoint ignored ({exc})"))
            return
        self.loop.output.restore(theta)
        log.info("theta_hat restored from checkpoint %s", path)

    def _save_checkpoint(self) -> None:
        path = self.config.checkpoint.path
        if path is None:
            return
        try:
            save_checkpoint(path, self.loop.output.theta_hat, frame_name=self.scenario.frame.name,
                            M=self.loop.output.checkpoint_M, steps=self.loop.counters.commands)
        except OSError as exc:
            log.error("checkpoint %s not written: %s", path, exc)

    def status_line(self, now: float) -> str:
        """The periodic log line: loop state, counters, ADAPT with its reason and last minute's shares."""
        counters = self.loop.counters
        adapt = self.loop.adaptation_report(now)
        reason = f" ({adapt['reason']})" if adapt["reason"] else ""
        shares = ", ".join(f"{name} {100.0 * share:.0f} %" for name, share in adapt["shares_last_60_s"].items()
                           if share > 0.0)
        return (f"companion: {self.loop.state.name}, {counters.commands} commands, {counters.skipped} skipped, "
                f"adapt {adapt['state']}{reason}; last 60 s: {shares or 'no samples'}")

    def _write_health_file(self, now: float) -> None:
        assert self.config.health_file is not None
        counters = self.loop.counters
        data = {"state": self.loop.state.name, "unix_s": time.time(), "samples": counters.samples,
                "commands": counters.commands, "skipped": counters.skipped,
                "error_norm_rad_s": self.loop.last_error_norm_rad_s,
                "adapt": self.loop.adaptation_report(now), "fallbacks": counters.fallbacks,
                "frozen_sensor": counters.frozen_sensor, "sample_rate": self.loop.rate_check}
        report = self.loop.output.report()
        if report:
            data["output_state"] = report
        try:
            write_atomic(self.config.health_file, json.dumps(data))
        except OSError as exc:
            log.error("health file %s not written: %s", self.config.health_file, exc)

    # --- results -----------------------------------------------------------------------------

    def trajectory(self) -> Trajectory | None:
        recorder = self.loop.recorder
        if recorder is None or not recorder.t_s:
            return None
        rows = np.array(recorder.rows)
        n = AXES
        l = self.loop.output.motor_count
        return Trajectory(
            t_s=np.array(recorder.t_s), x=rows[:, :n], x_r=rows[:, n:2 * n], r=rows[:, 2 * n:3 * n],
            u=rows[:, 3 * n:3 * n + l], theta_hat=np.array(recorder.theta),
            effectiveness=np.full((len(recorder.t_s), l), np.nan), speeds=self.loop.output.speeds,
            tilt_rad=np.array(recorder.tilt_rad),
        )

    @property
    def eta0(self) -> float:
        """The learning rate in use (0 for the pseudo-inverse baseline)."""
        return self.loop.output.eta0

    def summary(self) -> dict[str, object]:
        counters = self.loop.counters
        eta0 = self.eta0
        result: dict[str, object] = {"output": self.loop.output.name, "eta0": eta0}
        trajectory = self.trajectory()
        if trajectory is not None:
            result.update(trajectory.summary(eta0=eta0, design=self.design,
                                             effectiveness_estimate=self.loop.output.effectiveness_estimate()))
        else:
            result["theta_hat"] = self.loop.output.theta_hat.tolist()
        result["eta0_max"] = self.loop.output.eta0_max
        result["counters"] = {name: getattr(counters, name) for name in counters.__dataclass_fields__}
        result["bad_packets"] = self.codec.bad_packets
        result["refused_packets"] = {**(self.signing.refused if self.signing is not None else {}),
                                     "setup_signing": self.codec.refused_setup_signing}
        report = self.loop.output.report()
        if report:
            result["output_state"] = report
        result["foreign_packets"] = self.foreign_packets
        result["reconnects"] = self.reconnects
        result["reconnect_times_s"] = self.reconnect_times_s
        if self.config.tlog is not None:
            result["tlog"] = str(self.config.tlog)
        return result
