"""Fuzzing the receive paths of the companion and of the stub (hypothesis).

Input: datagrams "from the autopilot's own address" (and ids 1/1) holding valid-CRC packets
of every message type of the dialect, with any field values (NaN, inf, huge, extremes of
the integer types), MAVLink 1 and 2 mixed, some truncated, interleaved with plausible
rate samples so that the adaptive law runs. Invariants: no exception escapes the receive
callback; every actuator command sent is finite and within [0, 1]; theta_hat stays in its
safe set; the stub's handlers never raise and its state stays finite.

CI runs ``FUZZ_EXAMPLES`` (default 25) examples per target, a few seconds; run more by hand:
``FUZZ_EXAMPLES=5000 pytest tests/test_fuzz_receive.py``.
"""

from __future__ import annotations

import math
import os
import struct
from types import ModuleType
from typing import Any

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega, common

from companion.config import ServiceConfig
from companion.service import Service
from mavio.codec import MavlinkCodec
from mavio.url import parse_url
from mixers.scenario import load_scenario
from sitl_stub.endpoint import StubEndpoint
from sitl_stub.vehicle import Vehicle, VehicleConfig

EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "25"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize=not os.environ.get("FUZZ_EXAMPLES"),
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
AUTOPILOT_ADDRESS = ("127.0.0.1", 14580)

_INT_RANGES = {
    "int8_t": (-2**7, 2**7 - 1), "uint8_t": (0, 2**8 - 1), "int16_t": (-2**15, 2**15 - 1),
    "uint16_t": (0, 2**16 - 1), "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1),
    "int64_t": (-2**63, 2**63 - 1), "uint64_t": (0, 2**64 - 1), "uint8_t_mavlink_version": (0, 255),
}
FLOATS = st.one_of(st.floats(width=32), st.sampled_from([math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 0.0]),
                   st.floats(min_value=-40.0, max_value=40.0))


def field_value(kind: str, length: int) -> st.SearchStrategy[Any]:
    if kind == "char":
        return st.binary(min_size=0, max_size=length)
    if kind in ("float", "double"):
        scalar = FLOATS
    else:
        low, high = _INT_RANGES[kind]
        scalar = st.one_of(st.integers(low, high), st.sampled_from([low, high]))
    return st.lists(scalar, min_size=length, max_size=length) if length else scalar


@st.composite
def any_packet(draw: st.DrawFn, dialect: ModuleType) -> bytes:
    """A valid-CRC packet of any message type from ids 1/1, MAVLink 1 or 2, maybe truncated."""
    msg_id = draw(st.sampled_from(sorted(dialect.mavlink_map)))
    cls = dialect.mavlink_map[msg_id]
    values = [draw(field_value(kind, length)) for kind, length in zip(cls.fieldtypes, cls.array_lengths, strict=True)]
    msg = cls(*values)
    mav = dialect.MAVLink(None, srcSystem=1, srcComponent=draw(st.sampled_from([1, 1, 1, 191, 0])))
    try:
        packet = msg.pack(mav, force_mavlink1=draw(st.booleans()) and msg_id < 256)
    except (struct.error, OverflowError, TypeError):
        return b""  # e.g. a MAVLink 1 frame cannot carry this payload: nothing is sent
    if draw(st.integers(0, 9)) == 0:
        packet = packet[: draw(st.integers(0, len(packet)))]
    return bytes(packet)


def rate_sample(dialect: ModuleType, t_ms: int, rates: tuple[float, float, float]) -> bytes:
    mav = dialect.MAVLink(None, srcSystem=1, srcComponent=1)
    return bytes(dialect.MAVLink_attitude_message(t_ms, 0, 0, 0, *rates).pack(mav))


def heartbeat(dialect: ModuleType) -> bytes:
    mav = dialect.MAVLink(None, srcSystem=1, srcComponent=1)
    return bytes(dialect.MAVLink_heartbeat_message(
        dialect.MAV_TYPE_HEXAROTOR, dialect.MAV_AUTOPILOT_PX4, 0, 0, 4, 3).pack(mav))


class FakeLink:
    """Stands in for a udpin link: records what is sent; the receive path is the real one."""

    def __init__(self) -> None:
        self.address = parse_url("udpin://127.0.0.1:0")
        self.datagrams = True
        self.closed = False
        self.sent: list[bytes] = []
        self.locked = False
        self.peer: object = None

    def send(self, data: bytes) -> None:
        self.sent.append(data)

    def lock_peer(self, source: object) -> None:
        self.locked, self.peer = True, source


def traffic(dialect: ModuleType) -> st.SearchStrategy[list[tuple[str, Any]]]:
    """Datagrams: fuzzed packets (1-4 per datagram) between plausible samples, 10 Hz."""
    fuzz = st.lists(any_packet(dialect), min_size=1, max_size=4).map(lambda ps: ("fuzz", b"".join(ps)))
    sample = st.tuples(*[st.floats(-0.5, 0.5)] * 3).map(lambda rates: ("sample", rates))
    return st.lists(st.one_of(fuzz, sample), min_size=5, max_size=60)


@FUZZ
@given(events=traffic(ardupilotmega))
def test_companion_receive_path(events: list[tuple[str, Any]]) -> None:
    scenario = load_scenario("paper")
    service = Service(ServiceConfig(scenario="paper", connect="udpin://127.0.0.1:0"), scenario)
    link = FakeLink()
    service.link = link  # type: ignore[assignment]
    service._on_bytes(heartbeat(ardupilotmega), AUTOPILOT_ADDRESS)
    t_ms = 0
    for kind, payload in events:
        if kind == "sample":
            t_ms += 100
            service._on_bytes(rate_sample(ardupilotmega, t_ms, payload), AUTOPILOT_ADDRESS)
        else:
            service._on_bytes(payload, AUTOPILOT_ADDRESS)
    reader = MavlinkCodec(255, 190, dialect="ardupilotmega")
    motors = scenario.frame.motor_count
    for msg in reader.parse(b"".join(link.sent)):
        if msg.get_type() == "SET_ACTUATOR_CONTROL_TARGET":
            assert all(math.isfinite(c) and 0.0 <= c <= 1.0 for c in msg.controls[:motors]), msg.controls
    theta = service.loop.theta_hat
    assert np.all(np.isfinite(theta)) and np.linalg.norm(theta) <= service.loop.monitor.radius


@FUZZ
@given(events=traffic(common))
def test_stub_receive_path(events: list[tuple[str, Any]]) -> None:
    vehicle = Vehicle(load_scenario("paper"), VehicleConfig(lockstep=True))
    link = FakeLink()
    endpoint = StubEndpoint(vehicle, link, MavlinkCodec(1, 1))  # type: ignore[arg-type]
    companion = common.MAVLink(None, srcSystem=1, srcComponent=191)
    endpoint._on_bytes(bytes(common.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3).pack(companion)), ("c", 1))
    for kind, payload in events:
        data = payload
        if kind == "sample":  # here: a plausible actuator command from the companion
            controls = [0.5 + 0.1 * payload[0]] * 6 + [0.0, 0.0]
            data = bytes(common.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, controls).pack(companion))
        endpoint._on_bytes(data, ("c", 1))
    assert endpoint.handler_errors == 0
    assert np.all(np.isfinite(vehicle.plant.rates_rad_s))
