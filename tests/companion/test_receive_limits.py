"""The service's receive path under a refusal storm and a stranger's flood (no sockets)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion import service as service_module
from companion.config import CheckpointConfig, ServiceConfig
from companion.service import STATUSTEXT_PER_S, Service
from mavio.codec import MavlinkCodec
from mavio.tlog import TlogWriter, read_tlog
from mavio.url import parse_url
from mixers.scenario import load_scenario

AUTOPILOT = ("127.0.0.1", 14580)
OPERATOR = ("127.0.0.1", 14550)
STRANGER = ("127.0.0.1", 40000)


class FakeLink:
    def __init__(self) -> None:
        self.address = parse_url("udpin://127.0.0.1:0")
        self.datagrams = True
        self.closed = False
        self.sent: list[bytes] = []

    def send(self, data: bytes) -> None:
        self.sent.append(data)

    def lock_peer(self, source: object) -> None:
        pass


def locked_service(tmp_path: Path) -> tuple[Service, FakeLink]:
    config = ServiceConfig(scenario="sine", connect="udpin://127.0.0.1:0", reference_source="mavlink",
                           operators=((255, 190),), tlog=tmp_path / "run.tlog")
    service = Service(config, load_scenario("sine"))
    link = FakeLink()
    service.link = link  # type: ignore[assignment]
    service.tlog = TlogWriter(tmp_path / "run.tlog")
    autopilot = MavlinkCodec(1, 1, dialect="ardupilotmega")
    service._on_bytes(autopilot.encode(autopilot.mav.heartbeat_encode(
        mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4)), AUTOPILOT)
    return service, link


def statustexts(link: FakeLink) -> list[str]:
    reader = MavlinkCodec(255, 190, dialect="ardupilotmega")
    return [m.text for m in reader.parse(b"".join(link.sent)) if m.get_type() == "STATUSTEXT"]


def test_a_refusal_storm_is_a_few_statustexts_a_second(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    now_s = [1000.0]
    monkeypatch.setattr(service_module.time, "monotonic", lambda: now_s[0])  # the whole storm in one second
    service, link = locked_service(tmp_path)  # its lock-on texts are reported in this second too
    operator = MavlinkCodec(255, 190, dialect="ardupilotmega")
    for _ in range(8000):  # the storm: NaN rate commands, 8,000 per second
        service._on_bytes(operator.encode(operator.mav.set_attitude_target_encode(
            0, 1, 191, 0, [1, 0, 0, 0], math.nan, 0.0, 0.0, 0.5)), OPERATOR)
    service._report_events(1000.5)
    service._report_events(1001.0)  # a new second: the suppressed count is reported
    service.tlog.close()
    texts = statustexts(link)
    assert service.loop.counters.operator_rejected == 8000
    refused = [t for t in texts if t.startswith("companion: rate command")]  # first chunk of each
    lock_on = [t for t in texts if t.startswith(("companion: output", "companion: scenario", "companion: locked onto"))]
    assert len(lock_on) == 3
    assert len(refused) + len(lock_on) == STATUSTEXT_PER_S, "five texts in the second, whatever they say"
    summaries = [t for t in texts if "more messages suppressed" in t]
    # Reported as they happen, none is lost to the loop's bounded queue: every one not sent is counted.
    assert summaries == [f"companion: {8000 - len(refused)} more messages suppressed in the la"]  # 50-char chunk
    assert len(texts) <= 2 * (STATUSTEXT_PER_S + 1), "each text is at most two STATUSTEXT chunks"


def test_checkpoint_temp_files_left_by_a_kill_are_removed_at_start(tmp_path: Path) -> None:
    leftover = tmp_path / ".theta.json.4242.tmp"
    leftover.write_text('{"half": ')
    config = ServiceConfig(scenario="sine", connect="udpin://127.0.0.1:0",
                           checkpoint=CheckpointConfig(path=tmp_path / "theta.json"))
    Service(config, load_scenario("sine"))._load_checkpoint()
    assert not leftover.exists()


def test_heartbeat_status_follows_a_state_change_in_the_same_supervision_pass(tmp_path: Path) -> None:
    import asyncio

    from companion.loop import LoopState

    service, link = locked_service(tmp_path)
    autopilot = MavlinkCodec(1, 1, dialect="ardupilotmega")
    service._on_bytes(autopilot.encode(autopilot.mav.attitude_encode(100, 0, 0, 0, 0.0, 0.0, 0.0)), AUTOPILOT)

    async def main() -> list[int]:
        supervise = asyncio.create_task(service._supervise())
        try:
            async with asyncio.timeout(10):
                while service.loop.state is not LoopState.STALE:  # telemetry stopped: stale after 5 periods
                    await asyncio.sleep(0.01)
        finally:
            supervise.cancel()
        reader = MavlinkCodec(255, 190, dialect="ardupilotmega")
        return [m.system_status for m in reader.parse(b"".join(link.sent)) if m.get_type() == "HEARTBEAT"]

    states = asyncio.run(main())
    service.tlog.close()
    # The moment the loop is STALE, its HEARTBEAT already says so (not at the next 1 Hz beat).
    assert states[-1] == mavlink.MAV_STATE_CRITICAL


def test_the_receive_path_fed_without_a_running_event_loop_reports_events() -> None:
    """Tools and tests feed ``Service._on_bytes`` directly, with no event loop: an event after
    valid samples (here the fall-back on implausible telemetry) is reported and no stale timer
    is armed (test_fuzz_receive found it with this traffic: it raised "no running event loop")."""
    scenario = load_scenario("paper")
    service = Service(ServiceConfig(scenario="paper", connect="udpin://127.0.0.1:0"), scenario)
    link = FakeLink()
    service.link = link  # type: ignore[assignment]
    autopilot = MavlinkCodec(1, 1, dialect="ardupilotmega")
    service._on_bytes(autopilot.encode(autopilot.mav.heartbeat_encode(
        mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4)), AUTOPILOT)
    period_ms = round(1000 * scenario.period_s)
    for k in range(1, 9):  # yaw rate 0, 0.5, 0, 0.5 rad/s: every other sample beyond one period's physics
        service._on_bytes(autopilot.encode(autopilot.mav.attitude_encode(
            k * period_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5 * (1 - k % 2))), AUTOPILOT)
    assert service.loop.counters.skipped_unpredicted == 4
    assert service._stale_timer is None
    assert any("samples implausible" in t for t in statustexts(link))


def test_the_tlog_records_each_sample_before_its_answer_stamped_on_arrival(tmp_path: Path) -> None:
    """The received sample is written to the tlog after the answer left (off the answer time),
    but still before the answer, stamped when it arrived; unanswered messages are recorded too."""
    service, _ = locked_service(tmp_path)
    autopilot = MavlinkCodec(1, 1, dialect="ardupilotmega")
    period_ms = round(1000 * load_scenario("sine").period_s)
    for k in range(1, 6):
        service._on_bytes(autopilot.encode(autopilot.mav.attitude_encode(
            k * period_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)), AUTOPILOT)
        service._on_bytes(autopilot.encode(autopilot.mav.sys_status_encode(0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)),
                          AUTOPILOT)
    service.tlog.close()
    records = list(read_tlog(tmp_path / "run.tlog"))
    kinds = [m.get_type() for _, m in records if m.get_type() != "STATUSTEXT"]
    assert kinds[:2] == ["HEARTBEAT", "HEARTBEAT"]  # the autopilot's, then ours on locking on
    assert kinds[2:] == ["ATTITUDE", "SET_ACTUATOR_CONTROL_TARGET", "SYS_STATUS"] * 5
    stamps = [t for t, _ in records]
    assert stamps == sorted(stamps)


def test_a_message_whose_handling_raised_is_still_in_the_tlog(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    service, _ = locked_service(tmp_path)
    autopilot = MavlinkCodec(1, 1, dialect="ardupilotmega")

    def broken_handle(*args: object, **kwargs: object) -> list:
        raise RuntimeError("handler bug")

    monkeypatch.setattr(service.loop, "handle", broken_handle)
    with pytest.raises(RuntimeError, match="handler bug"):
        service._on_bytes(autopilot.encode(autopilot.mav.attitude_encode(100, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)),
                          AUTOPILOT)
    service.tlog.close()
    assert [m.get_type() for _, m in read_tlog(tmp_path / "run.tlog")][-1] == "ATTITUDE"
