"""The live service: a thin asyncio layer around :class:`companion.loop.ControlLoop`.

Transport, scheduling, timeouts and shutdown only; the control step happens
inside the link's receive callback (no task switch, no timer: asyncio timers
wake ~0.6 ms late). Periodic tasks in one TaskGroup:

- ``heartbeat``  1 Hz HEARTBEAT (component 191, MAV_TYPE_ONBOARD_CONTROLLER,
  autopilot INVALID, system_status from the loop's true state);
- ``health``     NAMED_VALUE_FLOAT / DEBUG_VECT at ``health_rate_hz``;
- ``supervise``  stale-telemetry check every control period, STATUSTEXT for loop
  events, theta_hat checkpoints, the health file and the systemd watchdog.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import time
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavio.codec import MavlinkCodec
from mavio.statustext import StatustextEncoder
from mavio.tlog import TlogWriter
from mavio.transport import Link, open_link
from mixers.scenario import AXES, Scenario

from .atomic import write_atomic
from .checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from .config import ServiceConfig
from .loop import STREAM_END_TEXT, LoopState, build_loop
from .notify import SystemdNotifier
from .outputs.base import TrajectoryRecorder
from .trajectory import Trajectory

log = logging.getLogger(__name__)

_SYSTEM_STATUS = {
    LoopState.WAITING: mavlink.MAV_STATE_STANDBY,
    LoopState.ACTIVE: mavlink.MAV_STATE_ACTIVE,
    LoopState.STALE: mavlink.MAV_STATE_CRITICAL,
}
_LOG_LEVEL = {mavlink.MAV_SEVERITY_INFO: logging.INFO, mavlink.MAV_SEVERITY_NOTICE: logging.WARNING,
              mavlink.MAV_SEVERITY_WARNING: logging.WARNING}
#: On udpin, an autopilot silent this long may reappear from a new address (restart, new
#: router port): its next heartbeat, with the same ids, moves the lock there.
RELOCK_AFTER_S = 3.0
_MAX_RECORDED_STEPS = 2_000_000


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
        self.codec = MavlinkCodec(config.system_id or 1, config.component_id, dialect="ardupilotmega")
        self.loop, self.design = build_loop(config, scenario, self.codec.mav)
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
        self._locked_source: object | None = None
        self._last_from_autopilot_s = 0.0
        self._operator_commands = config.reference_source == "mavlink"
        self.foreign_packets = 0

    # --- lifecycle ---------------------------------------------------------------------------

    def stop(self) -> None:
        self._stop.set()

    async def run(self) -> None:
        self._load_checkpoint()
        if self.config.tlog is not None:
            self.tlog = TlogWriter(self.config.tlog)
        self.link = await open_link(self.config.connect, on_bytes=self._on_bytes)
        try:
            self._announce_address()
            async with asyncio.TaskGroup() as group:
                tasks = [group.create_task(self._heartbeat(), name="heartbeat"),
                         group.create_task(self._health(), name="health"),
                         group.create_task(self._supervise(), name="supervise")]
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
        self._end_actuator_stream()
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
        received_ns = time.perf_counter_ns()
        arrival_s = time.monotonic()
        loop = self.loop
        from_stranger = self._locked_source is not None and source != self._locked_source
        if not from_stranger and self._locked_source is not None:
            self._last_from_autopilot_s = arrival_s
        assert self.link is not None  # bytes arrive only through an open link
        for msg in self.codec.parse(data, source, datagram=self.link.datagrams):
            if self.tlog is not None:
                self.tlog.write(msg.get_msgbuf())
            if from_stranger:
                if self._relock(msg, source, arrival_s):
                    from_stranger = False
                elif msg.get_msgId() != mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET or not self._operator_commands:
                    self.foreign_packets += 1  # on udpin only the autopilot's address is listened to
                    continue
                # else: an operator's rate command (reference_source: mavlink); the loop checks it
            if not self._answering:
                continue
            locked_before = loop.autopilot is not None
            commands = loop.handle(msg, arrival_s)
            if not locked_before and loop.autopilot is not None:
                self._on_locked(source)
            if commands:
                for command in commands:
                    self._send(command)
                if self.latencies_ns is not None:
                    self.latencies_ns.append(time.perf_counter_ns() - received_ns)
                if self.limits.max_steps is not None and loop.counters.commands >= self.limits.max_steps:
                    self._end_actuator_stream()
                    self.stop()

    def _on_locked(self, source: object) -> None:
        assert self.link is not None
        if self.link.address.scheme == "udpin":
            self.link.lock_peer(source)
            self._locked_source = source
            self._last_from_autopilot_s = time.monotonic()
        assert self.loop.autopilot is not None  # called once the loop has locked on
        log.info("locked onto autopilot %d/%d at %s", *self.loop.autopilot, source)
        if not self._ready_sent:
            self.notifier.ready(status="autopilot link up")
            self._ready_sent = True

    def _relock(self, msg: mavlink.MAVLink_message, source: object, arrival_s: float) -> bool:
        """Follow the autopilot to a new address once its old one has been silent long enough."""
        if (arrival_s - self._last_from_autopilot_s < RELOCK_AFTER_S
                or msg.get_msgId() != mavlink.MAVLINK_MSG_ID_HEARTBEAT
                or (msg.get_srcSystem(), msg.get_srcComponent()) != self.loop.autopilot):
            return False
        assert self.link is not None
        silent_s = arrival_s - self._last_from_autopilot_s
        self.link.lock_peer(source)
        self._locked_source = source
        self._last_from_autopilot_s = arrival_s
        self.loop.events.append((mavlink.MAV_SEVERITY_NOTICE,
                                 f"companion: autopilot silent {silent_s:.1f} s, now heard from {source}: re-locked"))
        return True

    def _send(self, msg: mavlink.MAVLink_message) -> None:
        assert self.link is not None
        packet = self.codec.encode(msg)
        self.link.send(packet)
        if self.tlog is not None:
            self.tlog.write(packet)

    def _send_statustext(self, severity: int, text: str) -> None:
        for msg in self._statustext.messages(severity, text):
            self._send(msg)

    # --- periodic tasks ----------------------------------------------------------------------

    async def _heartbeat(self) -> None:
        while True:
            self._send(self.codec.mav.heartbeat_encode(
                mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                _SYSTEM_STATUS[self.loop.state]))
            await asyncio.sleep(1.0)

    async def _health(self) -> None:
        period_s = 1.0 / self.config.health_rate_hz
        while True:
            await asyncio.sleep(period_s)
            if self.loop.autopilot is None:
                continue
            time_boot_ms = int((time.monotonic() - self._started_s) * 1000) & 0xFFFFFFFF
            for msg in self.loop.health_messages(time_boot_ms):
                self._send(msg)

    async def _supervise(self) -> None:
        period_s = self.scenario.period_s
        checkpoint_s = self.config.checkpoint.interval_s
        watchdog_s = self.notifier.watchdog_interval_s()
        next_checkpoint = next_watchdog = next_second = time.monotonic()
        while True:
            now = time.monotonic()
            self.loop.check_stale(now)
            while self.loop.events:
                severity, text = self.loop.events.popleft()
                log.log(_LOG_LEVEL.get(severity, logging.INFO), "%s", text)
                self._send_statustext(severity, text)
            if now >= next_checkpoint + checkpoint_s:
                next_checkpoint = now
                self._save_checkpoint()
            if watchdog_s is not None and now >= next_watchdog:
                next_watchdog = now + watchdog_s
                self.notifier.watchdog()
            if now >= next_second:
                next_second = now + 1.0
                if self.tlog is not None:
                    self.tlog.flush()  # a crash loses at most the last second, even when traffic stops
                if self.config.health_file is not None:
                    self._write_health_file()
            await asyncio.sleep(min(period_s, 0.1))

    # --- persistence ---------------------------------------------------------------------------

    def _load_checkpoint(self) -> None:
        path = self.config.checkpoint.path
        if path is None or not path.exists():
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

    def _write_health_file(self) -> None:
        assert self.config.health_file is not None
        counters = self.loop.counters
        data = {"state": self.loop.state.name, "unix_s": time.time(), "samples": counters.samples,
                "commands": counters.commands, "skipped": counters.skipped,
                "error_norm_rad_s": self.loop.last_error_norm_rad_s}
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
        result["foreign_packets"] = self.foreign_packets
        if self.config.tlog is not None:
            result["tlog"] = str(self.config.tlog)
        return result
