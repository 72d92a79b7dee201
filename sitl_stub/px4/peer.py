"""A PX4 stand-in on DDS: what a companion sees of PX4 1.15+ through the Micro XRCE-DDS Agent.

It publishes ``fmu/out/vehicle_odometry``, ``vehicle_attitude``, ``vehicle_status[_vN]`` and, when
asked, ``vehicle_angular_velocity`` (PX4 exports it only from a custom build) at fixed rates, with
the agent's QoS (BEST_EFFORT, TRANSIENT_LOCAL); it subscribes to ``fmu/in/actuator_motors``,
``offboard_control_mode`` and ``vehicle_command`` (BEST_EFFORT, VOLATILE). Topic names follow PX4's
rule for the configured release's message versions; the companion has to discover them.

Commands get what commander would answer, in a ``vehicle_command_ack``:

* ``VEHICLE_CMD_COMPONENT_ARM_DISARM`` (400): arms (``param1 == 1``) or disarms, ACCEPTED;
* ``VEHICLE_CMD_DO_SET_MODE`` (176) with ``param1 == 1, param2 == 6`` (offboard): ACCEPTED only if an
  OffboardControlMode with a flag set arrived in the last ``COM_OF_LOSS_T`` (1 s), as PX4's offboard
  check requires (``offboardCheck.cpp`` @5cda32d); TEMPORARILY_REJECTED otherwise;
* anything else: UNSUPPORTED.

The vehicle does not move yet (odometry of a vehicle at rest, level, at the origin): the stub's
dynamics join in later. Outgoing timestamps are the agent host's clock in µs, as PX4's time sync
makes them (docs/px4_dds.md section 5).

Command line (``python -m sitl_stub.px4``): prints ``ready {json}`` once its endpoints exist and
``summary {json}`` (counts and the last motor command) when it stops, after ``--duration`` or on
SIGINT/SIGTERM; exit status 0, or 2 with a one-line message for a bad option.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import signal
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from ddsio import DdsLink, DdsRecorder, loopback_config
from ddsio.errors import DdsConfigError, RecordFormatError, RecordPathError
from ddsio.px4_msgs import ActuatorMotors, OffboardControlMode, VehicleCommand, VehicleCommandAck
from ddsio.qos import PX4_READER, PX4_WRITER

__all__ = ["COM_OF_LOSS_T_S", "PeerConfig", "Px4Peer", "main"]

#: PX4's default offboard-signal timeout (parameter COM_OF_LOSS_T), s.
COM_OF_LOSS_T_S = 1.0
_MAX_RATE_HZ = 1000.0
#: Default rate per fmu/out topic (Hz): PX4's dds_topics.yaml rate limits where it sets one
#: (odometry 100, attitude 50); status at 5; angular velocity off (PX4 does not export it).
DEFAULT_RATES_HZ: Mapping[str, float] = MappingProxyType({
    "vehicle_odometry": 100.0, "vehicle_attitude": 50.0, "vehicle_status": 5.0, "vehicle_angular_velocity": 0.0})


@dataclass(frozen=True, slots=True)
class PeerConfig:
    """What the peer speaks and how often.

    Attributes
    ----------
    release : str
        PX4 release whose message definitions it uses.
    domain_id : int
        DDS domain (PX4's ``UXRCE_DDS_DOM_ID``).
    namespace : str
        Topic namespace (PX4's ``uxrce_dds_client -n``), "" for none.
    rates_hz : dict
        Publication rate per ``fmu/out`` base topic (Hz); 0 leaves a topic out
        (default :data:`DEFAULT_RATES_HZ`).
    """

    release: str
    domain_id: int
    namespace: str = ""
    rates_hz: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_RATES_HZ))

    def __post_init__(self) -> None:
        for base, rate_hz in self.rates_hz.items():
            if base not in DEFAULT_RATES_HZ:
                raise DdsConfigError(f"rates_hz key {base!r}: choose from {', '.join(DEFAULT_RATES_HZ)}")
            if not (isinstance(rate_hz, int | float) and 0 <= rate_hz <= _MAX_RATE_HZ):
                raise DdsConfigError(f"rates_hz[{base!r}] = {rate_hz!r}: use a number in 0..{_MAX_RATE_HZ:g} Hz")


def _now_us() -> int:
    return time.time_ns() // 1000


class Px4Peer:
    """PX4's DDS face for one release, on an open :class:`~ddsio.DdsLink`.

    Parameters
    ----------
    link : DdsLink
        Open, with the release and namespace to speak.
    config : PeerConfig
        Rates.

    Attributes
    ----------
    counts : dict
        Samples received per ``fmu/in`` base topic and published per ``fmu/out`` one.
    armed : bool
        Arming state commanded over ``vehicle_command``.
    offboard : bool
        Whether the navigation state is OFFBOARD.
    last_motors : ActuatorMotors or None
        The newest motor command.
    """

    def __init__(self, link: DdsLink, config: PeerConfig) -> None:
        self._link = link
        self._config = config
        self.armed = False
        self.offboard = False
        self.last_motors: ActuatorMotors | None = None
        self._heartbeat_s = -math.inf
        self.counts: dict[str, int] = {}
        self._writers = {base: link.writer(base, qos=PX4_WRITER)
                         for base, rate_hz in config.rates_hz.items() if rate_hz > 0}
        self._ack = link.writer("vehicle_command_ack", qos=PX4_WRITER)
        self._readers = [
            link.reader("actuator_motors", qos=PX4_READER, on_sample=self._on_motors),
            link.reader("offboard_control_mode", qos=PX4_READER, on_sample=self._on_heartbeat),
            link.reader("vehicle_command", qos=PX4_READER, on_sample=self._on_command),
        ]

    def topics(self) -> dict[str, str]:
        """DDS topic name per base topic, as published and subscribed."""
        names = {base: writer.topic for base, writer in self._writers.items()}
        names["vehicle_command_ack"] = self._ack.topic
        names.update({reader.base: reader.topic for reader in self._readers})
        return names

    async def run(self, stop: asyncio.Event) -> None:
        """Publish every stream at its rate until ``stop`` is set."""
        tasks = [asyncio.create_task(self._stream(base, self._config.rates_hz[base], stop)) for base in self._writers]
        try:
            await stop.wait()
        finally:
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)

    def summary(self) -> dict[str, Any]:
        """Counts, state and the last motor command (NaN as None), for the ``summary`` line."""
        motors = None if self.last_motors is None else [None if math.isnan(c) else c for c in self.last_motors.control]
        counts = {**{reader.base: reader.received for reader in self._readers},
                  **{base: writer.sent for base, writer in self._writers.items()},
                  "vehicle_command_ack": self._ack.sent}
        return {"release": self._link.release, "counts": counts, "armed": self.armed, "offboard": self.offboard,
                "last_motors": motors}

    async def _stream(self, base: str, rate_hz: float, stop: asyncio.Event) -> None:
        period_s = 1.0 / rate_hz
        writer = self._writers[base]
        next_s = time.monotonic()
        while not stop.is_set():
            writer.write(self._sample(base))
            next_s += period_s
            await asyncio.sleep(max(0.0, next_s - time.monotonic()))

    def _sample(self, base: str) -> Any:
        cls: Any = self._link.types[base][0]  # the release's layout; the fields used here are in all
        now_us = _now_us()
        if base == "vehicle_status":
            return cls(timestamp=now_us, arming_state=2 if self.armed else 1,
                       nav_state=cls.NAVIGATION_STATE_OFFBOARD if self.offboard else 0,
                       nav_state_user_intention=cls.NAVIGATION_STATE_OFFBOARD if self.offboard else 0,
                       armed_time=now_us if self.armed else 0)
        if base == "vehicle_odometry":
            return cls(timestamp=now_us, timestamp_sample=now_us, position=[0.0, 0.0, 0.0], q=[1.0, 0.0, 0.0, 0.0],
                       velocity=[0.0, 0.0, 0.0], angular_velocity=[0.0, 0.0, 0.0],
                       velocity_frame=cls.VELOCITY_FRAME_NED)
        return cls(timestamp=now_us, timestamp_sample=now_us)  # attitude (level), angular velocity (zero)

    # ------------------------------------------------------------------ fmu/in, from inside the event loop

    def _on_motors(self, sample: ActuatorMotors) -> None:
        self.last_motors = sample

    def _on_heartbeat(self, sample: OffboardControlMode) -> None:
        flags = (sample.position, sample.velocity, sample.acceleration, sample.attitude, sample.body_rate,
                 sample.thrust_and_torque, sample.direct_actuator)
        if any(flags):
            self._heartbeat_s = time.monotonic()

    def _on_command(self, command: VehicleCommand) -> None:
        result = VehicleCommandAck.VEHICLE_CMD_RESULT_UNSUPPORTED
        if command.command == VehicleCommand.VEHICLE_CMD_COMPONENT_ARM_DISARM:
            self.armed = command.param1 == VehicleCommand.ARMING_ACTION_ARM
            result = VehicleCommandAck.VEHICLE_CMD_RESULT_ACCEPTED
        elif command.command == VehicleCommand.VEHICLE_CMD_DO_SET_MODE:
            wants_offboard = command.param1 == 1 and command.param2 == VehicleCommand.PX4_CUSTOM_MAIN_MODE_OFFBOARD
            fresh = time.monotonic() - self._heartbeat_s < COM_OF_LOSS_T_S
            if wants_offboard and fresh:
                self.offboard = True
                result = VehicleCommandAck.VEHICLE_CMD_RESULT_ACCEPTED
            else:
                result = VehicleCommandAck.VEHICLE_CMD_RESULT_TEMPORARILY_REJECTED
        self._ack.write(VehicleCommandAck(timestamp=_now_us(), command=command.command, result=result,
                                          target_system=command.source_system,
                                          target_component=command.source_component, from_external=False))


# --------------------------------------------------------------------------- command line


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m sitl_stub.px4",
                                     description="PX4 stand-in on DDS: the topics, names and QoS of PX4's "
                                                 "uXRCE-DDS bridge for one release.")
    parser.add_argument("--release", required=True, help="PX4 release whose messages to speak (1.15 .. 1.18)")
    parser.add_argument("--domain-id", type=int, default=0, help="DDS domain (PX4's UXRCE_DDS_DOM_ID), default 0")
    parser.add_argument("--namespace", default="", help="topic namespace (PX4's uxrce_dds_client -n), default none")
    parser.add_argument("--loopback", action="store_true", help="keep DDS traffic on lo (tests, local runs)")
    parser.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    parser.add_argument("--record", default=None, metavar="PATH", help="record every sample to PATH")
    for base, default_hz in DEFAULT_RATES_HZ.items():
        option = "--" + base.removeprefix("vehicle_").replace("_", "-") + "-hz"
        parser.add_argument(option, dest=base, type=float, default=default_hz, metavar="HZ",
                            help=f"fmu/out/{base} rate, 0 leaves it out (default {default_hz:g})")
    return parser


async def _serve(args: argparse.Namespace, config: PeerConfig, recorder: DdsRecorder | None) -> dict[str, Any]:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    if args.duration is not None:
        loop.call_later(args.duration, stop.set)
    async with DdsLink(domain_id=config.domain_id, namespace=config.namespace, release=config.release,
                       config=loopback_config() if args.loopback else None, recorder=recorder) as link:
        peer = Px4Peer(link, config)
        print("ready", json.dumps({"topics": peer.topics()}), flush=True)
        await peer.run(stop)
        return peer.summary()


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    recorder = None
    try:
        config = PeerConfig(release=args.release, domain_id=args.domain_id, namespace=args.namespace,
                            rates_hz={base: getattr(args, base) for base in DEFAULT_RATES_HZ})
        DdsLink(domain_id=config.domain_id, namespace=config.namespace, release=config.release)  # checks only
        if args.duration is not None and not args.duration > 0:
            raise DdsConfigError(f"--duration {args.duration!r}: use a positive number of seconds")
        if args.record:
            recorder = DdsRecorder(args.record)
    except (DdsConfigError, RecordPathError, RecordFormatError) as exc:
        print(f"python -m sitl_stub.px4: error: {exc}", file=sys.stderr)
        return 2
    with recorder if recorder is not None else contextlib.nullcontext():
        summary = asyncio.run(_serve(args, config, recorder))
    print("summary", json.dumps(summary), flush=True)
    return 0
