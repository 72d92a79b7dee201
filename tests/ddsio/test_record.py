"""Record files: complete records, append-only, flushed, a truncated tail ignored, replay bit for bit."""

from __future__ import annotations

import math

import pytest

from ddsio.errors import RecordFormatError, RecordPathError
from ddsio.px4_msgs import ActuatorMotors, VehicleOdometry, VehicleStatusV4, dds_type_name
from ddsio.record import MAGIC, DdsRecord, DdsRecorder, decode_record, read_records

MOTORS = ActuatorMotors(timestamp=0, timestamp_sample=17, reversible_flags=2,
                        control=[0.1, 0.2, 0.3, 0.4, 0.0, -0.25] + [math.nan] * 6)
STATUS = VehicleStatusV4(timestamp=99, arming_state=2, nav_state=14, nav_state_display=14)


def _write(path, samples):
    with DdsRecorder(path) as recorder:
        for index, (direction, topic, sample) in enumerate(samples):
            recorder.write(direction, topic, dds_type_name(type(sample)), sample.serialize(), time_us=1000 + index)


def test_records_come_back_and_replay_bit_for_bit(tmp_path):
    path = tmp_path / "flight.ddsrec"
    _write(path, [("out", "rt/fmu/in/actuator_motors", MOTORS), ("in", "rt/fmu/out/vehicle_status_v4", STATUS)])
    records = list(read_records(path))
    assert [(r.time_us, r.direction, r.topic, r.type_name) for r in records] == [
        (1000, "out", "rt/fmu/in/actuator_motors", "px4_msgs::msg::dds_::ActuatorMotors_"),
        (1001, "in", "rt/fmu/out/vehicle_status_v4", "px4_msgs::msg::dds_::VehicleStatus_")]
    motors = decode_record(records[0], "1.18")
    assert motors.serialize() == records[0].payload == MOTORS.serialize()  # NaN channels included
    assert motors.control[:6] == pytest.approx(MOTORS.control[:6]) and all(map(math.isnan, motors.control[6:]))
    assert decode_record(records[1], "1.18") == STATUS


def test_appending_keeps_earlier_records_and_one_magic(tmp_path):
    path = tmp_path / "flight.ddsrec"
    _write(path, [("out", "rt/fmu/in/actuator_motors", MOTORS)])
    _write(path, [("out", "rt/fmu/in/actuator_motors", MOTORS)])
    assert path.read_bytes().count(MAGIC) == 1
    assert len(list(read_records(path))) == 2


def test_a_truncated_last_record_is_ignored(tmp_path):
    path = tmp_path / "cut.ddsrec"
    _write(path, [("in", "rt/fmu/out/vehicle_odometry", VehicleOdometry(timestamp=i)) for i in range(3)])
    data = path.read_bytes()
    for cut in (1, 10, 50):
        path.write_bytes(data[:-cut])
        assert [decode_record(r, "1.16").timestamp for r in read_records(path)] == [0, 1]


def test_records_are_flushed_within_a_second(tmp_path, monkeypatch):
    from ddsio import record

    clock = [100.0]
    monkeypatch.setattr(record.time, "monotonic", lambda: clock[0])
    path = tmp_path / "live.ddsrec"
    with DdsRecorder(path) as recorder:
        recorder.write("out", "rt/fmu/in/actuator_motors", "t", MOTORS.serialize(), time_us=1)
        assert len(list(read_records(path))) == 0  # still in the process buffer
        clock[0] += record.FLUSH_INTERVAL_S
        recorder.write("out", "rt/fmu/in/actuator_motors", "t", MOTORS.serialize(), time_us=2)
        assert len(list(read_records(path))) == 2  # pushed to the OS: a reader sees both, each complete


@pytest.mark.parametrize(("data", "message"), [
    (b"TLOGDATA", r"is not a DDS record file"),
    (MAGIC + b"\x00" * 8 + b"X\x01\x01\x00\x04" + b"ab" + b"\x00\x01\x00\x00", r"record at byte 8: direction b'X'"),
    (MAGIC + b"\x00" * 8 + b"I\x00\x01\x00\x04" + b"b" + b"\x00\x01\x00\x00", r"record at byte 8: lengths topic 0"),
])
def test_malformed_files_are_named(tmp_path, data, message):
    path = tmp_path / "bad.ddsrec"
    path.write_bytes(data)
    with pytest.raises(RecordFormatError, match=message):
        list(read_records(path))


def test_recorder_refuses_a_missing_directory_and_a_foreign_file(tmp_path):
    with pytest.raises(RecordPathError, match="does not exist"):
        DdsRecorder(tmp_path / "nowhere" / "x.ddsrec")
    foreign = tmp_path / "flight.tlog"
    foreign.write_bytes(b"\x00" * 20)
    with pytest.raises(RecordFormatError, match="not appending to a file of another format"):
        DdsRecorder(foreign)


def test_decode_names_a_type_that_does_not_fit_the_topic():
    record = DdsRecord(0, "in", "rt/fmu/out/vehicle_status_v1", "px4_msgs::msg::dds_::VehicleStatus_",
                       STATUS.serialize())
    with pytest.raises(RecordFormatError, match="not a PX4 topic"):
        decode_record(DdsRecord(0, "in", "chatter", "std_msgs::msg::dds_::String_", b"\x00\x01\x00\x00"), "1.16")
    assert decode_record(record, "1.18") == STATUS
    wrong = DdsRecord(0, "in", "rt/fmu/out/vehicle_odometry", "px4_msgs::msg::dds_::VehicleStatus_", b"")
    with pytest.raises(RecordFormatError, match="is not 'px4_msgs::msg::dds_::VehicleOdometry_'"):
        decode_record(wrong, "1.16")
