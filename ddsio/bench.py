"""What getting samples into asyncio costs: receive latency between two processes on loopback.

A child process (``python -m ddsio.bench --publish``) writes ActuatorMotors at a fixed rate, each
carrying its ``time.monotonic_ns()`` in ``timestamp`` (one clock for both processes on Linux) and
its index in ``timestamp_sample`` (the first :data:`SETTLE_S` worth are not timed). This
process receives them two ways, one after the other, and notes ``now - sent`` per sample:

* ``waitset``: a thread blocked in a Cyclone WaitSet on a read condition, taking and decoding each
  sample as it wakes (the floor: nothing between Cyclone and our code);
* ``asyncio``: a :class:`~ddsio.participant.DdsLink` reader, whose listener hands over to the event
  loop with ``call_soon_threadsafe`` (how the companion receives), timed in ``on_sample``.

The difference of the medians is the latency the asyncio hand-off adds. The CPU time of this
process over the run shows that neither way spins. Figures are printed, never asserted
(tests/ddsio/test_bench.py runs it briefly); docs/px4_dds.md section 6 has measured ones.

Usage: ``python -m ddsio.bench [--rates 100 400] [--duration 5] [--domain-id N]``.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import random
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass

from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet
from cyclonedds.domain import DomainParticipant
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from ddsio._cyclone import delete_entity
from ddsio.config import loopback_config, validate_domain_id
from ddsio.errors import DdsConfigError
from ddsio.participant import DdsLink
from ddsio.px4_msgs import ActuatorMotors
from ddsio.qos import COMPANION_READER

__all__ = ["LatencyResult", "format_table", "main", "run_benchmark"]

_RELEASE = "1.16"
_TOPIC = "rt/fmu/in/actuator_motors"
_MATCH_TIMEOUT_S = 20.0
#: The first samples, this long at the rate, are not timed (caches and the child's start settling).
SETTLE_S = 0.5


@dataclass(frozen=True, slots=True)
class LatencyResult:
    """Receive latency of one way at one rate.

    Attributes
    ----------
    mode : str
        ``"waitset"`` or ``"asyncio"``.
    rate_hz : float
        Publication rate.
    sent, timed : int
        Samples written by the child, and timed here (all but the first ``SETTLE_S`` worth, if
        none was lost).
    p50_us, p90_us, p99_us, max_us : float
        Latency percentiles, µs.
    cpu_percent : float
        CPU time of this process over the run, % of one core.
    """

    mode: str
    rate_hz: float
    sent: int
    timed: int
    p50_us: float
    p90_us: float
    p99_us: float
    max_us: float
    cpu_percent: float


def _percentile(sorted_us: list[float], q: float) -> float:
    if not sorted_us:
        return math.nan
    return sorted_us[min(len(sorted_us) - 1, int(q * len(sorted_us)))]


def _result(mode: str, rate_hz: float, sent: int, latencies_us: list[float], cpu_s: float,
            wall_s: float) -> LatencyResult:
    ordered = sorted(latencies_us)
    return LatencyResult(mode, rate_hz, sent, len(ordered), _percentile(ordered, 0.5), _percentile(ordered, 0.9),
                         _percentile(ordered, 0.99), ordered[-1] if ordered else math.nan, 100.0 * cpu_s / wall_s)


def _publisher(domain_id: int, rate_hz: float, count: int) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "ddsio.bench", "--publish", "--domain-id", str(domain_id),
                             "--rates", str(rate_hz), "--count", str(count)], stdout=subprocess.PIPE, text=True)


def _sent(child: subprocess.Popen[str], timeout_s: float) -> int:
    out, _ = child.communicate(timeout=timeout_s)
    return int(out.strip().rsplit(" ", 1)[-1]) if child.returncode == 0 and out.strip() else 0


def _timed(sample: object, now_ns: int, settle_count: int, latencies_us: list[float]) -> None:
    if isinstance(sample, ActuatorMotors) and sample.timestamp_sample >= settle_count:  # not a dispose notice
        latencies_us.append((now_ns - sample.timestamp) / 1000)


def _measure_waitset(domain_id: int, rate_hz: float, duration_s: float) -> LatencyResult:
    # Plain cyclonedds on purpose: the floor the asyncio path is compared with.
    from cyclonedds.domain import Domain

    domain = Domain(domain_id, loopback_config())
    dp = DomainParticipant(domain_id)
    reader = DataReader(dp, Topic(dp, _TOPIC, ActuatorMotors), qos=COMPANION_READER.reader_qos())
    condition = ReadCondition(reader, SampleState.NotRead | ViewState.Any | InstanceState.Any)
    waitset = WaitSet(dp)
    waitset.attach(condition)
    latencies_us: list[float] = []
    settle_count = int(rate_hz * SETTLE_S)
    stop = threading.Event()

    def receive() -> None:
        while not stop.is_set():
            if waitset.wait(100_000_000) == 0:  # 100 ms, so that stop is seen
                continue
            now_ns = time.monotonic_ns()
            for sample in reader.take(64, condition=condition):
                _timed(sample, now_ns, settle_count, latencies_us)

    thread = threading.Thread(target=receive, name="waitset-receiver")
    thread.start()
    child = _publisher(domain_id, rate_hz, int(rate_hz * (duration_s + SETTLE_S)))
    cpu0, wall0 = time.process_time(), time.monotonic()
    try:
        sent = _sent(child, duration_s + SETTLE_S + _MATCH_TIMEOUT_S)
    finally:
        stop.set()
        thread.join(timeout=5)
        cpu_s, wall_s = time.process_time() - cpu0, time.monotonic() - wall0
        delete_entity(dp)
        delete_entity(domain)
    return _result("waitset", rate_hz, sent, latencies_us, cpu_s, wall_s)


async def _measure_asyncio(domain_id: int, rate_hz: float, duration_s: float) -> LatencyResult:
    latencies_us: list[float] = []
    settle_count = int(rate_hz * SETTLE_S)

    def on_sample(sample: ActuatorMotors) -> None:
        _timed(sample, time.monotonic_ns(), settle_count, latencies_us)

    async with DdsLink(domain_id=domain_id, release=_RELEASE, config=loopback_config()) as link:
        link.reader("actuator_motors", on_sample=on_sample)
        child = _publisher(domain_id, rate_hz, int(rate_hz * (duration_s + SETTLE_S)))
        cpu0, wall0 = time.process_time(), time.monotonic()
        # Waited for in a thread: the event loop does nothing but receive meanwhile.
        sent = await asyncio.to_thread(_sent, child, duration_s + SETTLE_S + _MATCH_TIMEOUT_S)
        cpu_s, wall_s = time.process_time() - cpu0, time.monotonic() - wall0
    return _result("asyncio", rate_hz, sent, latencies_us, cpu_s, wall_s)


def run_benchmark(rates_hz: Sequence[float] = (100.0, 400.0), duration_s: float = 5.0,
                  domain_id: int | None = None) -> list[LatencyResult]:
    """Measure both ways at each rate (``duration_s`` each) and print the table.

    Parameters
    ----------
    rates_hz : sequence of float
        Publication rates, Hz (0 < rate <= 2000).
    duration_s : float
        Timed samples per run last this long, s.
    domain_id : int or None
        DDS domain; None picks one in 100..230 (other DDS users of the host are unlikely there).
    """
    for rate_hz in rates_hz:
        if not 0 < rate_hz <= 2000:
            raise DdsConfigError(f"rate {rate_hz!r} Hz: use 0 < rate <= 2000")
    if not duration_s > 0:
        raise DdsConfigError(f"duration {duration_s!r} s: use a positive number")
    domain = validate_domain_id(random.SystemRandom().randint(100, 230) if domain_id is None else domain_id)
    results = []
    for rate_hz in rates_hz:
        results.append(_measure_waitset(domain, rate_hz, duration_s))
        results.append(asyncio.run(_measure_asyncio(domain, rate_hz, duration_s)))
    print(format_table(results), flush=True)
    return results


def format_table(results: Sequence[LatencyResult]) -> str:
    """The results, and per rate the latency asyncio adds to the WaitSet floor (difference of medians)."""
    lines = [f"{'mode':<8} {'rate':>6} {'sent':>6} {'timed':>6} {'p50 us':>8} {'p90 us':>8} {'p99 us':>8} "
             f"{'max us':>9} {'CPU %':>6}"]
    for r in results:
        lines.append(f"{r.mode:<8} {r.rate_hz:>6g} {r.sent:>6} {r.timed:>6} {r.p50_us:>8.0f} {r.p90_us:>8.0f} "
                     f"{r.p99_us:>8.0f} {r.max_us:>9.0f} {r.cpu_percent:>6.1f}")
    by_rate: dict[float, dict[str, LatencyResult]] = {}
    for r in results:
        by_rate.setdefault(r.rate_hz, {})[r.mode] = r
    for rate_hz, modes in by_rate.items():
        if {"waitset", "asyncio"} <= modes.keys():
            added = modes["asyncio"].p50_us - modes["waitset"].p50_us
            lines.append(f"added by the asyncio hand-off at {rate_hz:g} Hz: {added:.0f} us (p50)")
    return "\n".join(lines)


def _publish(domain_id: int, rate_hz: float, count: int) -> int:
    """The child: wait for a reader, then write ``count`` samples at ``rate_hz``; prints ``sent N``."""
    from cyclonedds.domain import Domain
    from cyclonedds.pub import DataWriter

    from ddsio.qos import COMPANION_WRITER

    domain = Domain(domain_id, loopback_config())
    dp = DomainParticipant(domain_id)
    writer = DataWriter(dp, Topic(dp, _TOPIC, ActuatorMotors), qos=COMPANION_WRITER.writer_qos())
    deadline = time.monotonic() + _MATCH_TIMEOUT_S
    while not writer.get_matched_subscriptions():
        if time.monotonic() > deadline:
            print("sent 0", flush=True)
            return 1
        time.sleep(0.01)  # the child's own start-up wait, before any timing
    period_ns = int(1e9 / rate_hz)
    next_ns = time.monotonic_ns()
    sample = ActuatorMotors(control=[0.5] * 4 + [math.nan] * 8)
    for index in range(count):
        sample.timestamp_sample = index
        sample.timestamp = time.monotonic_ns()
        writer.write(sample)
        next_ns += period_ns
        time.sleep(max(0.0, (next_ns - time.monotonic_ns()) / 1e9))
    time.sleep(0.2)  # let the last samples leave before the participant goes
    print(f"sent {count}", flush=True)
    delete_entity(dp)
    delete_entity(domain)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ddsio.bench", description=__doc__.split("\n\n")[0])
    parser.add_argument("--rates", type=float, nargs="+", default=[100.0, 400.0], metavar="HZ")
    parser.add_argument("--duration", type=float, default=5.0, metavar="S")
    parser.add_argument("--domain-id", type=int, default=None)
    parser.add_argument("--publish", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--count", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.publish:
        return _publish(args.domain_id, args.rates[0], args.count)
    try:
        run_benchmark(args.rates, args.duration, args.domain_id)
    except DdsConfigError as exc:
        print(f"python -m ddsio.bench: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
