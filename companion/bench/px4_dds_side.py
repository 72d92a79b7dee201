"""The PX4 side of a px4-dds latency run: rate samples out over DDS, ActuatorMotors back.

``python -m companion.bench.px4_dds_side --domain-id N --rate-hz HZ --samples N --warmup N --watch-pid PID``
plays PX4 1.16 behind its agent for ``companion run --output px4-dds`` (plain cyclonedds here, no
asyncio: the floor of :mod:`ddsio.bench` on the receiving side, so that the figure is the
companion's and not this process's):

- ``vehicle_status_v1`` armed in OFFBOARD (at once and at 5 Hz), so that the companion owns the
  motors from the first sample;
- the rate samples at ``--rate-hz`` on ``--rates-topic`` (``vehicle_odometry``, or
  ``vehicle_angular_velocity`` with ``vehicle_odometry`` at a quarter of the rate for the attitude),
  level and at rest, ``timestamp_sample`` the sample's key (µs);
- it subscribes to what PX4 subscribes (``actuator_motors``, ``offboard_control_mode``,
  ``vehicle_thrust_setpoint``, ``vehicle_command``), and a thread blocked in a WaitSet times each
  ActuatorMotors against the sample whose ``timestamp_sample`` it carries: from just before the
  write to its arrival.

Prints one JSON object as :mod:`.peers` ``autopilot`` does: round trips (µs), samples, due,
answered, missed (measured samples without an answer 0.25 s after the last), and the CPU of
``--watch-pid`` over the measured window. Loopback only (:func:`ddsio.config.loopback_config`).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any

from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from ddsio._cyclone import delete_entity
from ddsio.config import loopback_config
from ddsio.px4_msgs import message_types
from ddsio.qos import PX4_READER, PX4_WRITER
from ddsio.topics import topic_name

from .peers import percentile_us, process_cpu_s

RELEASE = "1.16"
_MATCH_TIMEOUT_S = 30.0
_DRAIN_S = 0.25
_STATUS_PERIOD_S = 0.2
_BOOT_US = 1_000_000
_SUBSCRIBED = ("actuator_motors", "offboard_control_mode", "vehicle_thrust_setpoint", "vehicle_command")


class FakePx4:
    """The participant, its endpoints and the timing (module docstring)."""

    def __init__(self, domain_id: int, rates_topic: str, rate_hz: float) -> None:
        self._domain = Domain(domain_id, loopback_config())
        self.dp = DomainParticipant(domain_id)
        self.types = message_types(RELEASE)
        self.rates_topic = rates_topic
        self.period_us = round(1e6 / rate_hz)
        self._writers = {base: self._writer(base) for base in
                         dict.fromkeys(("vehicle_status", "vehicle_command_ack", "vehicle_odometry", rates_topic))}
        self._readers = {base: self._reader(base) for base in _SUBSCRIBED}
        self.sent_ns: dict[int, int] = {}
        self.round_trips_ns: list[int] = []
        self.answered: set[int] = set()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        motors = self._readers["actuator_motors"]
        self._condition = ReadCondition(motors, SampleState.NotRead | ViewState.Any | InstanceState.Any)
        self._waitset = WaitSet(self.dp)
        self._waitset.attach(self._condition)
        self._thread = threading.Thread(target=self._receive, name="actuator-motors", daemon=True)
        self._thread.start()

    def _topic(self, base: str) -> Topic:
        cls, version = self.types[base]
        return Topic(self.dp, topic_name(base, version), cls)

    def _writer(self, base: str) -> DataWriter:
        return DataWriter(self.dp, self._topic(base), qos=PX4_WRITER.writer_qos())

    def _reader(self, base: str) -> DataReader:
        return DataReader(self.dp, self._topic(base), qos=PX4_READER.reader_qos())

    def _receive(self) -> None:
        motors = self._readers["actuator_motors"]
        while not self._stop.is_set():
            if self._waitset.wait(100_000_000) == 0:  # 100 ms, so that stop is seen
                continue
            now_ns = time.perf_counter_ns()
            for sample in motors.take(64, condition=self._condition):
                key = getattr(sample, "timestamp_sample", None)  # not a dispose notice
                with self._lock:
                    sent = self.sent_ns.pop(key, None) if key is not None else None
                    if key is not None:
                        self.answered.add(key)
                    if sent is not None:
                        self.round_trips_ns.append(now_ns - sent)

    def wait_for_companion(self) -> None:
        deadline = time.monotonic() + _MATCH_TIMEOUT_S
        while not all(reader.get_matched_publications() for reader in self._readers.values()
                      if reader is not self._readers["vehicle_command"]):
            if time.monotonic() > deadline:
                raise TimeoutError(f"no companion matched within {_MATCH_TIMEOUT_S:g} s")
            time.sleep(0.01)  # waiting for discovery, before any timing

    def _status(self) -> None:
        cls: Any = self.types["vehicle_status"][0]
        self._writers["vehicle_status"].write(cls(arming_state=cls.ARMING_STATE_ARMED,
                                                  nav_state=cls.NAVIGATION_STATE_OFFBOARD))

    def _sample(self, key: int) -> Any:
        cls: Any = self.types[self.rates_topic][0]
        if self.rates_topic == "vehicle_odometry":
            return cls(timestamp=key, timestamp_sample=key, q=[1.0, 0.0, 0.0, 0.0], angular_velocity=[0.0, 0.0, 0.0],
                       position=[0.0, 0.0, -10.0], velocity=[0.0, 0.0, 0.0])
        return cls(timestamp=key, timestamp_sample=key, xyz=[0.0, 0.0, 0.0])

    def stream(self, count: int, start: int, measured: bool) -> None:
        """``count`` samples at the rate from index ``start``; status every 0.2 s; a send that falls more than
        a period behind restarts the schedule rather than bursting."""
        odometry: Any = self.types["vehicle_odometry"][0]
        rates = self._writers[self.rates_topic]
        period_s = self.period_us * 1e-6
        next_s = next_status_s = time.perf_counter()
        for index in range(start, start + count):
            now = time.perf_counter()
            if now >= next_status_s:
                next_status_s = now + _STATUS_PERIOD_S
                self._status()
            if now - next_s > period_s:
                next_s = now
            time.sleep(max(0.0, next_s - now))
            key = _BOOT_US + index * self.period_us
            sample = self._sample(key)
            if self.rates_topic != "vehicle_odometry" and index % 4 == 0:  # the attitude, at a quarter of the rate
                self._writers["vehicle_odometry"].write(odometry(timestamp=key - 1, timestamp_sample=key - 1,
                                                                 q=[1.0, 0.0, 0.0, 0.0]))
            sent_ns = time.perf_counter_ns()
            if measured:
                with self._lock:
                    self.sent_ns[key] = sent_ns
            rates.write(sample)
            next_s += period_s

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        delete_entity(self.dp)
        delete_entity(self._domain)


def run(args: argparse.Namespace) -> dict[str, object]:
    fake = FakePx4(args.domain_id, args.rates_topic, args.rate_hz)
    try:
        fake.wait_for_companion()
        fake._status()
        fake.stream(args.warmup, 0, measured=False)
        cpu0, wall0 = process_cpu_s(args.watch_pid), time.perf_counter()
        fake.stream(args.samples, args.warmup, measured=True)
        deadline = time.perf_counter() + _DRAIN_S
        while time.perf_counter() < deadline:
            with fake._lock:
                if not fake.sent_ns:
                    break
            time.sleep(0.01)
        cpu_s, wall_s = process_cpu_s(args.watch_pid) - cpu0, time.perf_counter() - wall0
        with fake._lock:
            trips = sorted(fake.round_trips_ns)
            missed = len(fake.sent_ns)
    finally:
        fake.close()
    return {"samples": args.samples, "due": args.samples, "answered": len(trips), "missed": missed,
            "p50_us": percentile_us(trips, 0.50), "p99_us": percentile_us(trips, 0.99),
            "max_us": trips[-1] / 1000.0 if trips else math.nan, "cpu_percent": 100.0 * cpu_s / wall_s,
            "wall_s": wall_s}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m companion.bench.px4_dds_side", description=__doc__.split("\n")[0])
    parser.add_argument("--domain-id", type=int, required=True)
    parser.add_argument("--rates-topic", choices=("vehicle_odometry", "vehicle_angular_velocity"),
                        default="vehicle_odometry")
    parser.add_argument("--rate-hz", type=float, default=100.0)
    parser.add_argument("--samples", type=int, default=1000)
    parser.add_argument("--warmup", type=int, default=50)
    parser.add_argument("--watch-pid", type=int, required=True, help="the companion, for its CPU use")
    args = parser.parse_args(argv)
    print(json.dumps(run(args)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
