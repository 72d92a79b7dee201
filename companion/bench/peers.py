"""The processes a latency run starts: ``python -m companion.bench.peers ROLE ...``.

Roles:

- ``autopilot``: plays the autopilot. Sends HEARTBEAT (1 Hz) and ATTITUDE at ``--rate-hz``
  to ``--target``, times every SET_ACTUATOR_CONTROL_TARGET (#139) that answers a sample
  (matched by ``time_usec = time_boot_ms * 1000``, the sample's own time) and prints one
  JSON object, ``{"peers": [...]}``, one entry per target: round trips in microseconds,
  samples, due (samples due an answer), answered, missed, #139 received, and the CPU use
  of its ``--watch-pid`` over its measured windows (``/proc/PID/stat`` utime + stime, all
  threads). With several ``--target`` (each with its ``--watch-pid``), the targets take
  turns: ``--rounds`` rounds, in each a warm-up and ``samples / rounds`` measured samples
  to every target in order, so that a drift of the machine over seconds or minutes falls
  on all of them alike. A target waiting for its turn gets heartbeats but no telemetry,
  and its autopilot clock jumps by the wall time it waited (a telemetry gap, as a real
  autopilot's would).
- ``autopilot-ardupilot``: the same, playing ArduPilot with the shipped Lua bridge
  (:mod:`.ardupilot_side`): AAC_SAMP out, AAC_MIX tables back (``--scenario``: the
  companion's, for the frame, rate and reference).
- ``echo``: the floor. A bare asyncio DatagramProtocol with pymavlink that answers each
  ATTITUDE with a fixed #139 (no control work), on the event loop the companion runs on
  (:mod:`mavio.eventloop`); it answers a vehicle's HEARTBEAT (a lockstep stub waits for
  one) and with ``--report-after N`` prints the wall time from its 1st to its Nth answer.
- ``mavsdk-callback``, ``mavsdk-asyncio``: the same echo written with MAVSDK-Python 4.x
  MavlinkDirect, answering from its callback thread (its fastest path) or through its
  asyncio API.
- ``mavsdk-offboard``: answers each ATTITUDE with ``Offboard.set_actuator_control`` (from
  the callback thread); the autopilot counts how many #139 reach the wire.

``echo`` prints ``listening on udpin://HOST:PORT``; the MAVSDK roles listen on the port
they are given (``--port``). Every role ends after ``--duration`` seconds or on SIGTERM.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import math
import os
import select
import signal
import socket
import sys
import threading
import time
from collections.abc import Sequence

#: MAVLink 2 framing: magic, then len, incompat, compat, seq, sysid, compid, msgid (3 bytes).
_MAGIC_V2 = 0xFD
_HEADER_LEN_V2 = 10
_MSG_ID_SET_ACTUATOR_CONTROL_TARGET = 139
#: Any fixed command will do for the floor: it does no control work.
FIXED_CONTROLS = [0.5] * 6 + [0.0] * 2
AUTOPILOT_SYSTEM_ID = 1
AUTOPILOT_COMPONENT_ID = 1
_HANDSHAKE_PERIOD_S = 0.02
_HANDSHAKE_TIMEOUT_S = 30.0
_DRAIN_S = 0.25
_HEARTBEAT_PERIOD_S = 1.0


def process_cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid``, all its threads (``/proc/PID/stat``)."""
    with open(f"/proc/{pid}/stat", encoding="ascii") as stat:
        # Fields after the parenthesised name (which may hold spaces): utime is field 14.
        fields = stat.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def percentile_us(sorted_ns: Sequence[int], fraction: float) -> float:
    """Nearest-rank percentile of sorted nanosecond values, in microseconds."""
    if not sorted_ns:
        return math.nan
    rank = max(1, math.ceil(fraction * len(sorted_ns)))
    return sorted_ns[rank - 1] / 1000.0


def reply_time_usec(data: bytes) -> int | None:
    """``time_usec`` of a MAVLink 2 #139 datagram, else None (header read by hand: the
    autopilot must not spend its time in pymavlink while it times the peer)."""
    if len(data) < _HEADER_LEN_V2 + 1 or data[0] != _MAGIC_V2:
        return None
    if int.from_bytes(data[7:10], "little") != _MSG_ID_SET_ACTUATOR_CONTROL_TARGET:
        return None
    payload = data[_HEADER_LEN_V2:_HEADER_LEN_V2 + data[1]]
    # MAVLink 2 trims trailing zero bytes of a payload; time_usec is its first field.
    return int.from_bytes(payload[:8].ljust(8, b"\0"), "little")


# --------------------------------------------------------------------------- autopilot


class FakeAutopilot:
    """Plays PX4: sends telemetry on a blocking UDP socket and times the answers (see module docstring).

    Subclasses play another autopilot by overriding :meth:`heartbeat`, :meth:`sample_packet`,
    :meth:`read_answer` and :data:`answer_every`.
    """

    #: The peer answers every this many samples it receives.
    answer_every = 1

    def __init__(self, target: tuple[str, int], rate_hz: float) -> None:
        from pymavlink.dialects.v20 import common as mavlink

        self._mavlink = mavlink
        self.mav = mavlink.MAVLink(None, srcSystem=AUTOPILOT_SYSTEM_ID, srcComponent=AUTOPILOT_COMPONENT_ID)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.target = target
        self.period_s = 1.0 / rate_hz
        self.sample_ms = 1000.0  # autopilot clock of the next sample (ms since boot)
        self.next_heartbeat_s = 0.0
        self.replies_139 = 0
        self.sample_times: list[int] = []  # time key of every sample sent, in order
        self.answered_times: set[int] = set()  # time keys the peer answered
        self.sent_ns: dict[int, int] = {}  # time key -> send time, for the measured samples
        self.round_trips_ns: list[int] = []
        self.last_sample_s: float | None = None  # perf_counter time the last sample was sent

    def close(self) -> None:
        self.sock.close()

    def _send(self, msg: object) -> None:
        self.sock.sendto(msg.pack(self.mav), self.target)  # type: ignore[attr-defined]
        self.mav.seq = (self.mav.seq + 1) % 256

    def heartbeat(self) -> object:
        m = self._mavlink
        return m.MAVLink_heartbeat_message(m.MAV_TYPE_HEXAROTOR, m.MAV_AUTOPILOT_PX4,
                                           m.MAV_MODE_FLAG_SAFETY_ARMED, 0, m.MAV_STATE_ACTIVE, 3)

    def sample_packet(self) -> tuple[bytes, int]:
        """The next rate sample (ATTITUDE at ``sample_ms``) and its time key, the ``time_usec``
        of the #139 that answers it."""
        time_boot_ms = round(self.sample_ms)
        phase = time_boot_ms * 1e-3
        msg = self._mavlink.MAVLink_attitude_message(
            time_boot_ms, 0.0, 0.0, 0.0, 0.01 * math.sin(phase), 0.01 * math.cos(phase), 0.005)
        return msg.pack(self.mav), time_boot_ms * 1000

    def read_answer(self, data: bytes) -> int | None:
        """Time key of the sample an answer datagram answers, else None."""
        time_usec = reply_time_usec(data)
        if time_usec is not None:
            self.replies_139 += 1
        return time_usec

    def awaiting_answers(self) -> bool:
        """Whether a measured sample may still be answered (after the last one was sent)."""
        return bool(self.sent_ns)

    def report(self) -> dict[str, object]:
        """What this autopilot saw beside the round trips and the #139 count (for the JSON line)."""
        return {}

    def _heartbeat_if_due(self, now_s: float) -> None:
        if now_s >= self.next_heartbeat_s:
            self.next_heartbeat_s = now_s + _HEARTBEAT_PERIOD_S
            self._send(self.heartbeat())

    def _send_sample(self, measured: bool) -> None:
        packet, key = self.sample_packet()
        self.sample_ms += self.period_s * 1000.0
        self.mav.seq = (self.mav.seq + 1) % 256
        sent_ns = time.perf_counter_ns()
        self.sock.sendto(packet, self.target)
        self.last_sample_s = sent_ns * 1e-9
        self.sample_times.append(key)
        if measured:
            self.sent_ns[key] = sent_ns

    def catch_up_clock(self) -> None:
        """After a wait longer than a period without sending a sample (a handshake retry, a turn
        of another target): the clock of the next sample moves on by the wall time waited."""
        if self.last_sample_s is not None:
            waited_s = time.perf_counter() - self.last_sample_s - self.period_s
            self.sample_ms += max(0.0, waited_s) * 1000.0

    def give_up_waiting(self) -> None:
        """The measured samples still unanswered stay missed: an answer that comes later is
        not a round trip of this window."""
        self.sent_ns.clear()

    def receive_until(self, deadline_s: float) -> bool:
        """Read answers until ``deadline_s`` (perf_counter seconds); True if any answer came."""
        answered = False
        while True:
            timeout = deadline_s - time.perf_counter()
            if timeout <= 0.0:
                return answered
            readable, _, _ = select.select([self.sock], [], [], timeout)
            if not readable:
                return answered
            while True:
                try:
                    data = self.sock.recv(2048)
                except BlockingIOError:
                    break
                received_ns = time.perf_counter_ns()
                key = self.read_answer(data)
                if key is None:
                    continue
                answered = True
                self.answered_times.add(key)
                sent_ns = self.sent_ns.pop(key, None)
                if sent_ns is not None:
                    self.round_trips_ns.append(received_ns - sent_ns)

    def handshake(self) -> None:
        """HEARTBEAT and a sample every 20 ms until the peer answers (it has found us)."""
        deadline = time.perf_counter() + _HANDSHAKE_TIMEOUT_S
        while time.perf_counter() < deadline:
            self._heartbeat_if_due(time.perf_counter())
            self.next_heartbeat_s = min(self.next_heartbeat_s, time.perf_counter() + _HANDSHAKE_PERIOD_S)
            self.catch_up_clock()
            self._send_sample(measured=False)
            if self.receive_until(time.perf_counter() + _HANDSHAKE_PERIOD_S):
                return
        raise TimeoutError(f"no answer from {self.target} within {_HANDSHAKE_TIMEOUT_S:g} s")

    def stream(self, samples: int, *, measured: bool, waiting: Sequence[FakeAutopilot] = ()) -> None:
        """``samples`` samples at the rate; answers read in between; the autopilots ``waiting``
        for their turn get their heartbeats. A send that falls more than a period behind
        restarts the schedule rather than bursting."""
        next_s = time.perf_counter()
        for _ in range(samples):
            now = time.perf_counter()
            self._heartbeat_if_due(now)
            for other in waiting:
                other._heartbeat_if_due(now)
            if now - next_s > self.period_s:
                next_s = now
            self.receive_until(next_s)
            self._send_sample(measured)
            next_s += self.period_s
        self.receive_until(next_s)


def due_and_missed(sample_times: Sequence[int], answered: set[int] | frozenset[int], first: int,
                   every: int, end: int | None = None) -> tuple[int, int]:
    """Samples from index ``first`` to ``end`` (default: the last) that were due an answer, and
    how many of those got none.

    A peer that answers every ``every``-th sample it counts is due on the sample ``every``
    after the last one it answered (before ``first`` too). An answer off that grid means the
    peer's count moved (a sample never reached it): the grid restarts there, and the due
    sample before it counts as missed.
    """
    anchor = next((i for i in range(first - 1, -1, -1) if sample_times[i] in answered), None)
    due = missed = 0
    for i in range(first, len(sample_times) if end is None else end):
        hit = sample_times[i] in answered
        if hit and (anchor is None or (i - anchor) % every):
            anchor = i
        if anchor is not None and (i - anchor) % every == 0:
            due += 1
            missed += not hit
    return due, missed


@dataclasses.dataclass
class _Windows:
    """What one target's measured windows add up to."""

    bounds: list[tuple[int, int]] = dataclasses.field(default_factory=list)  # [first, end) into sample_times
    cpu_s: float = 0.0
    wall_s: float = 0.0
    replies_139: int = 0


def _measure_window(autopilot: FakeAutopilot, pid: int, samples: int, warmup: int,
                    waiting: Sequence[FakeAutopilot], windows: _Windows) -> None:
    autopilot.catch_up_clock()
    autopilot.stream(warmup, measured=False, waiting=waiting)
    first, replies_before = len(autopilot.sample_times), autopilot.replies_139
    cpu_start_s, wall_start_s = process_cpu_s(pid), time.perf_counter()
    autopilot.stream(samples, measured=True, waiting=waiting)
    drain_deadline = time.perf_counter() + _DRAIN_S
    while autopilot.awaiting_answers() and time.perf_counter() < drain_deadline:
        autopilot.receive_until(min(drain_deadline, time.perf_counter() + 0.01))
    cpu_end_s, wall_end_s = process_cpu_s(pid), time.perf_counter()
    autopilot.give_up_waiting()
    windows.bounds.append((first, len(autopilot.sample_times)))
    windows.cpu_s += cpu_end_s - cpu_start_s
    windows.wall_s += wall_end_s - wall_start_s
    windows.replies_139 += autopilot.replies_139 - replies_before


def _result(autopilot: FakeAutopilot, samples: int, windows: _Windows) -> dict[str, object]:
    trips = sorted(autopilot.round_trips_ns)
    due = missed = 0
    for first, end in windows.bounds:
        window_due, window_missed = due_and_missed(autopilot.sample_times, autopilot.answered_times, first,
                                                   autopilot.answer_every, end)
        due, missed = due + window_due, missed + window_missed
    return {
        "samples": samples,
        "due": due,
        "answered": len(trips),
        "missed": missed,
        "p50_us": percentile_us(trips, 0.50),
        "p90_us": percentile_us(trips, 0.90),
        "p99_us": percentile_us(trips, 0.99),
        "max_us": trips[-1] / 1000.0 if trips else math.nan,
        "cpu_percent": 100.0 * windows.cpu_s / windows.wall_s,
        "wall_s": windows.wall_s,
        "windows": len(windows.bounds),
        "replies_139": windows.replies_139,
        **autopilot.report(),
    }


def run_autopilot(args: argparse.Namespace) -> int:
    autopilots: list[FakeAutopilot] = []
    try:
        for target in args.target:
            host, port = target.rsplit(":", 1)
            if args.role == "autopilot-ardupilot":
                from .ardupilot_side import FakeArdupilot

                autopilots.append(FakeArdupilot((host, int(port)), args.rate_hz, args.scenario))
            else:
                autopilots.append(FakeAutopilot((host, int(port)), args.rate_hz))
        for autopilot in autopilots:
            autopilot.handshake()
        windows = [_Windows() for _ in autopilots]
        for turn in range(args.rounds):
            # An even share of the samples per round; the remainder goes to the first rounds.
            samples = args.samples // args.rounds + (turn < args.samples % args.rounds)
            for index, (autopilot, pid) in enumerate(zip(autopilots, args.watch_pid, strict=True)):
                waiting = autopilots[:index] + autopilots[index + 1:]
                _measure_window(autopilot, pid, samples, args.warmup, waiting, windows[index])
    finally:
        for autopilot in autopilots:
            autopilot.close()
    peers = [_result(autopilot, args.samples, window) for autopilot, window in zip(autopilots, windows, strict=True)]
    print(json.dumps({"peers": peers}), flush=True)
    return 0


# --------------------------------------------------------------------------- echo


def run_echo(args: argparse.Namespace) -> int:
    from pymavlink.dialects.v20 import common as mavlink

    from mavio import eventloop

    class EchoProtocol(asyncio.DatagramProtocol):
        def __init__(self) -> None:
            self.parser = mavlink.MAVLink(None, srcSystem=AUTOPILOT_SYSTEM_ID, srcComponent=191)
            self.parser.robust_parsing = True
            self.encoder = mavlink.MAVLink(None, srcSystem=AUTOPILOT_SYSTEM_ID, srcComponent=191)
            self.transport: asyncio.DatagramTransport | None = None
            self.answers = 0
            self.first_answer_s = 0.0

        def connection_made(self, transport: asyncio.BaseTransport) -> None:
            self.transport = transport  # type: ignore[assignment]

        def datagram_received(self, data: bytes, addr: tuple) -> None:
            for msg in self.parser.parse_buffer(data) or ():
                msg_id = msg.get_msgId()
                if msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE:
                    answer = mavlink.MAVLink_set_actuator_control_target_message(
                        msg.time_boot_ms * 1000, 0, msg.get_srcSystem(), msg.get_srcComponent(), FIXED_CONTROLS)
                    self.transport.sendto(answer.pack(self.encoder), addr)  # type: ignore[union-attr]
                    self._count_answer()
                elif msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT and msg.type != mavlink.MAV_TYPE_ONBOARD_CONTROLLER:
                    # A lockstep stub waits for its peer's heartbeat before its first sample.
                    beat = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                                             mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
                    self.transport.sendto(beat.pack(self.encoder), addr)  # type: ignore[union-attr]

        def _count_answer(self) -> None:
            """With ``--report-after N``: print the wall seconds from the 1st to the Nth answer."""
            self.answers += 1
            if self.answers == 1:
                self.first_answer_s = time.perf_counter()
            elif self.answers == args.report_after:
                wall_s = time.perf_counter() - self.first_answer_s
                print(json.dumps({"answers": self.answers, "wall_s": wall_s}), flush=True)

    async def serve() -> None:
        loop = asyncio.get_running_loop()
        transport, _ = await loop.create_datagram_endpoint(EchoProtocol, local_addr=("127.0.0.1", 0))
        stop = asyncio.Event()
        for signum in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(signum, stop.set)
        host, port = transport.get_extra_info("sockname")[:2]
        print(f"echo: listening on udpin://{host}:{port}", flush=True)
        try:
            async with asyncio.timeout(args.duration):
                await stop.wait()
        except TimeoutError:
            pass
        transport.close()

    eventloop.run(serve())
    return 0


# --------------------------------------------------------------------------- MAVSDK


def _answer_json(fields_json: str, target_system: int, target_component: int) -> str:
    time_boot_ms = json.loads(fields_json)["time_boot_ms"]
    return json.dumps({"time_usec": time_boot_ms * 1000, "group_mlx": 0, "target_system": target_system,
                       "target_component": target_component, "controls": FIXED_CONTROLS})


def _wait_for_sigterm(duration_s: float) -> None:
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    stop.wait(duration_s)


def run_mavsdk_threaded(args: argparse.Namespace) -> int:
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage
    from mavsdk.plugins.offboard import ActuatorControl, ActuatorControlGroup, Offboard

    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
    sdk.add_any_connection(f"udpin://127.0.0.1:{args.port}")
    system = sdk.first_autopilot(timeout_s=_HANDSHAKE_TIMEOUT_S)
    if system is None:
        print("mavsdk: no autopilot heartbeat", file=sys.stderr)
        return 1
    direct = MavlinkDirect(system)
    if args.role == "mavsdk-offboard":
        offboard = Offboard(system)
        command = ActuatorControl([ActuatorControlGroup(FIXED_CONTROLS)])

        def on_attitude(message: MavlinkMessage, _user_data: object) -> None:
            offboard.set_actuator_control(command)
    else:
        def on_attitude(message: MavlinkMessage, _user_data: object) -> None:
            direct.send_message(MavlinkMessage(
                "SET_ACTUATOR_CONTROL_TARGET", 0, 0, message.system_id, message.component_id,
                _answer_json(message.fields_json, message.system_id, message.component_id)))

    handle = direct.subscribe_message("ATTITUDE", on_attitude)
    _wait_for_sigterm(args.duration)
    direct.unsubscribe_message(handle)
    sdk.destroy()
    return 0


def run_mavsdk_asyncio(args: argparse.Namespace) -> int:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
    from mavsdk.plugins.mavlink_direct import MavlinkMessage

    async def serve() -> None:
        loop = asyncio.get_running_loop()
        stop = asyncio.Event()
        for signum in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(signum, stop.set)
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{args.port}")
            system = await sdk.first_autopilot(timeout_s=_HANDSHAKE_TIMEOUT_S)
            if system is None:
                raise TimeoutError("mavsdk: no autopilot heartbeat")
            direct = MavlinkDirectAsync(system)

            async def echo() -> None:
                async for message in direct.subscribe_message("ATTITUDE"):
                    await direct.send_message(MavlinkMessage(
                        "SET_ACTUATOR_CONTROL_TARGET", 0, 0, message.system_id, message.component_id,
                        _answer_json(message.fields_json, message.system_id, message.component_id)))

            task = asyncio.create_task(echo())
            try:
                async with asyncio.timeout(args.duration):
                    await stop.wait()
            except TimeoutError:
                pass
            task.cancel()
            direct.destroy()

    asyncio.run(serve())
    return 0


# --------------------------------------------------------------------------- CLI

_ROLES = {"autopilot": run_autopilot, "autopilot-ardupilot": run_autopilot, "echo": run_echo,
          "mavsdk-callback": run_mavsdk_threaded, "mavsdk-offboard": run_mavsdk_threaded,
          "mavsdk-asyncio": run_mavsdk_asyncio}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m companion.bench.peers", description=__doc__.splitlines()[0])
    parser.add_argument("role", choices=sorted(_ROLES))
    parser.add_argument("--duration", type=float, default=600.0, help="seconds before a peer stops by itself")
    parser.add_argument("--report-after", type=int, default=0, metavar="N",
                        help="echo: print the wall time from the 1st to the Nth answer (JSON)")
    parser.add_argument("--port", type=int, default=0, help="MAVSDK roles: UDP port to listen on")
    parser.add_argument("--target", metavar="HOST:PORT", action="append", default=[],
                        help="autopilot: where a peer listens (repeat for peers that take turns)")
    parser.add_argument("--rate-hz", type=float, default=1000.0, help="autopilot: ATTITUDE rate")
    parser.add_argument("--samples", type=int, default=1000, help="autopilot: measured samples per target")
    parser.add_argument("--warmup", type=int, default=200, help="autopilot: samples sent before each measured window")
    parser.add_argument("--watch-pid", type=int, action="append", default=[],
                        help="autopilot: the answering process of each --target, in order, for its CPU use")
    parser.add_argument("--rounds", type=int, default=1,
                        help="autopilot: measured windows per target, the targets taking turns")
    parser.add_argument("--scenario", metavar="SCENARIO",
                        help="autopilot-ardupilot: the companion's scenario (frame, rate, reference)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.role.startswith("autopilot"):
        if not args.target or len(args.watch_pid) != len(args.target):
            print(f"companion.bench.peers: {args.role} needs a --watch-pid for each --target, at least one; "
                  f"found {len(args.target)} --target and {len(args.watch_pid)} --watch-pid", file=sys.stderr)
            return 2
        if not 1 <= args.rounds <= args.samples:
            print(f"companion.bench.peers: --rounds: expected 1 to --samples ({args.samples}), found {args.rounds}",
                  file=sys.stderr)
            return 2
    if args.role == "autopilot-ardupilot" and args.scenario is None:
        print("companion.bench.peers: autopilot-ardupilot needs --scenario", file=sys.stderr)
        return 2
    return _ROLES[args.role](args)


if __name__ == "__main__":
    sys.exit(main())
