"""Each `companion identify` reader on a file of its format, and bad logs (exit 2, one line).

No real PX4 ULog or ArduPilot DataFlash log with a licence that lets the repository ship it is at
hand, so the tests write them:

- DataFlash: with pymavlink's own DFReader (``make_format_msgbuf`` and ``make_msgbuf`` of a reader
  opened on a file holding only the FMT definition), the library the reader uses.
- ULog: pyulog 1.3.0 writes only a log it has read (``ULog.write_ulog``; it has no public way to
  build one from data), so the test encodes a minimal log by the ULog specification (header, flag
  bits, formats, subscriptions, data), has pyulog parse it and write it again, and reads pyulog's
  output. The bytes the reader sees are pyulog's own; what the encoding gets right is checked by
  pyulog parsing the same values back.

The tlog reader is tested on the real ArduCopter tlogs of tests/data/flights (too slow to identify
from: exit 2 naming the rate), on ArduPilot's ATTITUDE and SERVO_OUTPUT_RAW written with pymavlink, and,
with the stub's own tlogs (HIGHRES_IMU, ACTUATOR_OUTPUT_STATUS), in test_identify_stub.py.
"""

import dataclasses
import json
import struct
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.identify import identify_logs, read_log
from mavio.tlog import TlogWriter
from mixers.geometry import GRAVITY_M_S2, Frame, effectiveness_matrix, load_frame, thrust_vector

FLIGHTS = Path(__file__).resolve().parents[1] / "data" / "flights"
RATE_HZ = 200.0
WEAK = 3  # motor 3 at 0.7 in the synthetic flight


def lag_free_quad() -> Frame:
    """quad_x with (almost) no motor lag: the synthetic flight's plant has none, and the replay models the
    frame's lag (companion.identify.estimator.speed_squared), which this flight's per-sample swings would read as
    a 2 % gain on the healthy motors."""
    return dataclasses.replace(load_frame("quad_x"), motor_time_constant_s=1e-6)


def synthetic_flight(duration_s: float = 20.0, seed: int = 1) -> dict[str, np.ndarray]:
    """A quad_x hovering with motor 3 at 0.7: rates (rad/s), commands c in 0..1 (linear thrust) that
    produce exactly those rates through the rigid-body rate plant, and the specific force."""
    frame = load_frame("quad_x")
    lam = np.ones(4)
    lam[WEAK - 1] = 0.7
    rng = np.random.default_rng(seed)
    n = round(duration_s * RATE_HZ)
    rates = rng.normal(0.0, 0.01, (n, 3))
    dt = 1.0 / RATE_HZ
    moments = (np.diff(rates, axis=0, append=rates[-1:]) / dt) @ frame.inertia_kg_m2.T
    A = np.vstack([effectiveness_matrix(frame) * lam, thrust_vector(frame) * lam])
    weight = frame.mass_kg * GRAVITY_M_S2
    w2 = np.linalg.solve(A, np.column_stack([moments, np.full(n, weight)]).T).T
    commands = w2 / frame.max_rotor_speed_rad_s**2
    return {"t_s": np.arange(n) * dt + 5.0, "rates": rates, "commands": commands,
            "f_z": np.full(n, -weight / frame.mass_kg)}


# --- DataFlash, written with pymavlink ---------------------------------------------------------

def write_dataflash(path: Path, flight: dict[str, np.ndarray], *, with_outputs: bool = True) -> None:
    from pymavlink.DFReader import DFFormat, DFReader_binary

    fmt_fmt = struct.pack("<BBB", 0xA3, 0x95, 0x80) + struct.pack(
        "<BB4s16s64s", 0x80, 89, b"FMT", b"BBnNZ", b"Type,Length,Name,Format,Columns")
    path.write_bytes(fmt_fmt)
    reader = DFReader_binary(str(path))
    formats = [DFFormat(0, "PARM", 0, "QNf", "TimeUS,Name,Value"),
               DFFormat(0, "IMU", 0, "QBffffff", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ"),
               DFFormat(0, "RCOU", 0, "QHHHHHHHHHHHHHH", "TimeUS," + ",".join(f"C{c}" for c in range(1, 15)))]
    data = bytearray(fmt_fmt)
    for fmt in formats:
        reader.add_format(fmt)
        data += reader.make_format_msgbuf(fmt)
    parm, imu, rcou = formats
    for name, value in (("MOT_PWM_MIN", 1100.0), ("MOT_PWM_MAX", 1900.0)):
        data += reader.make_msgbuf(parm, [0, name.encode(), value])
    pwm = 1100.0 + 800.0 * flight["commands"]
    for k, t in enumerate(flight["t_s"]):
        us = round(t * 1e6)
        data += reader.make_msgbuf(imu, [us, 0, *flight["rates"][k], 0.0, 0.0, flight["f_z"][k]])
        if with_outputs:
            data += reader.make_msgbuf(rcou, [us, *np.round(pwm[k]).astype(int), *[0] * 10])
    reader.close()
    path.write_bytes(bytes(data))


def test_dataflash_reader_reads_what_pymavlink_wrote(tmp_path):
    flight = synthetic_flight()
    path = tmp_path / "flight.bin"
    write_dataflash(path, flight)
    log = read_log(path, motor_count=4)
    assert log.sources["outputs"] == "RCOU C1,C2,C3,C4"
    assert_allclose(log.t_s, flight["t_s"], rtol=0, atol=1e-6)  # whole microseconds
    assert_allclose(log.rates_rad_s, flight["rates"], rtol=1e-6, atol=1e-9)  # float32
    assert_allclose(log.motors_norm, flight["commands"], rtol=0, atol=0.5 / 800)  # PWM whole us over 800 us
    report = identify_logs(path, lag_free_quad())
    # 0.7 within 0.02 (measured 0.703; the others 0.997 .. 1.001): PWM rounding and the pairing of samples.
    assert report.weakest_motor == WEAK
    assert_allclose(report.effectiveness, [1, 1, 0.7, 1], rtol=0, atol=0.02)


# --- ULog, encoded by the specification and written by pyulog ------------------------------------

_ULOG_TOPICS = {
    "vehicle_angular_velocity": ("float[3] xyz;", lambda f, k: [*f["rates"][k]]),
    "actuator_motors": ("float[12] control;", lambda f, k: [*f["commands"][k], *[np.nan] * 8]),
    "sensor_combined": ("float[3] gyro_rad;float[3] accelerometer_m_s2;",
                        lambda f, k: [*f["rates"][k], 0.0, 0.0, f["f_z"][k]]),
}


def _ulog_message(kind: bytes, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), kind[0]) + payload


def encode_ulog(flight: dict[str, np.ndarray], topics: list[str]) -> bytes:
    data = bytearray(b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", 0))
    data += _ulog_message(b"B", bytes(16) + bytes(24))  # flag bits: no compat/incompat flags, no appended data
    for name in topics:
        data += _ulog_message(b"F", f"{name}:uint64_t timestamp;{_ULOG_TOPICS[name][0]}".encode())
    for msg_id, name in enumerate(topics):
        data += _ulog_message(b"A", struct.pack("<BH", 0, msg_id) + name.encode())
    for k, t in enumerate(flight["t_s"]):
        for msg_id, name in enumerate(topics):
            values = _ULOG_TOPICS[name][1](flight, k)
            data += _ulog_message(b"D", struct.pack(f"<HQ{len(values)}f", msg_id, round(t * 1e6), *values))
    return bytes(data)


def write_ulog(path: Path, flight: dict[str, np.ndarray], topics: list[str]) -> None:
    from pyulog import ULog

    encoded = path.with_suffix(".encoded.ulg")
    encoded.write_bytes(encode_ulog(flight, topics))
    ULog(str(encoded)).write_ulog(str(path))


def test_ulog_reader_reads_what_pyulog_wrote(tmp_path):
    flight = synthetic_flight()
    path = tmp_path / "flight.ulg"
    write_ulog(path, flight, list(_ULOG_TOPICS))
    log = read_log(path, motor_count=4)
    assert log.sources == {"rates": "vehicle_angular_velocity", "outputs": "actuator_motors",
                           "specific_force": "sensor_combined.accelerometer_m_s2[2]"}
    assert_allclose(log.rates_rad_s, flight["rates"], rtol=1e-6, atol=1e-9)  # float32
    assert_allclose(log.motors_norm, flight["commands"], rtol=1e-6, atol=1e-9)
    report = identify_logs(path, lag_free_quad())
    # Measured 0.703 (the others 0.997 .. 1.001), as the DataFlash flight: the same samples.
    assert report.weakest_motor == WEAK
    assert_allclose(report.effectiveness, [1, 1, 0.7, 1], rtol=0, atol=0.01)


# --- tlog with ATTITUDE and SERVO_OUTPUT_RAW (ArduPilot's stream), written with pymavlink -------------

@pytest.mark.timeout(120)
def test_tlog_attitude_and_servo_output_raw_in_the_logs_pwm_range(tmp_path):
    """ArduPilot's stream: rates from ATTITUDE, outputs as PWM (whole us) in SERVO_OUTPUT_RAW, its range from
    the MOT_PWM_MIN and MOT_PWM_MAX the log's PARAM_VALUE messages give (1100..1900 here, not 1000..2000)."""
    flight = synthetic_flight()
    low_us, high_us = 1100.0, 1900.0
    pwm = np.rint(low_us + flight["commands"] * (high_us - low_us)).astype(int)
    messages = [mavlink.MAVLink_param_value_message(name.encode(), value, 9, 500, index)
                for index, (name, value) in enumerate((("MOT_PWM_MIN", low_us), ("MOT_PWM_MAX", high_us)))]
    for t, x, p in zip(flight["t_s"], flight["rates"], pwm, strict=True):
        messages.append(mavlink.MAVLink_attitude_message(round(t * 1e3), 0, 0, 0, *x))
        messages.append(mavlink.MAVLink_servo_output_raw_message(round(t * 1e6), 0, *p, *([0] * 4)))
    path = tmp_path / "ardupilot.tlog"
    _tlog(path, messages)
    log = read_log(path, motor_count=4)
    assert log.sources["rates"] == "ATTITUDE" and log.sources["outputs"] == "SERVO_OUTPUT_RAW"
    assert_allclose(log.motors_norm, flight["commands"], rtol=0, atol=0.5 / (high_us - low_us) + 1e-12)
    report = identify_logs(path, lag_free_quad())
    assert report.weakest_motor == WEAK
    assert_allclose(report.effectiveness, [1, 1, 0.7, 1], rtol=0, atol=0.01)  # measured 0.705 for motor 3


# --- bad logs -------------------------------------------------------------------------------------

def _tlog(path: Path, messages: list) -> None:
    mav = mavlink.MAVLink(None, 1, 1)
    with TlogWriter(path) as writer:
        for i, msg in enumerate(messages):
            writer.write(msg.pack(mav), time_us=1_000_000 + i)


def _error(run_cli, *args: str) -> str:
    result = run_cli("companion", "identify", *args)
    assert result.returncode == 2, (result.stdout, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    return lines[0]


@pytest.mark.timeout(120)
def test_real_ardupilot_tlog_is_too_slow(run_cli):
    line = _error(run_cli, str(FLIGHTS / "arducopter-quad-2018-09-17.tlog"))
    assert "ATTITUDE: rates at 1.78 Hz, identification needs 20 Hz or more" in line


@pytest.mark.timeout(120)
def test_tlog_without_rates(run_cli, tmp_path):
    path = tmp_path / "heartbeats.tlog"
    _tlog(path, [mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3) for _ in range(5)])
    assert f"{path}: no ATTITUDE or HIGHRES_IMU messages" in _error(run_cli, str(path))


@pytest.mark.timeout(120)
def test_tlog_without_outputs(run_cli, tmp_path):
    path = tmp_path / "attitude.tlog"
    _tlog(path, [mavlink.MAVLink_attitude_message(10 * k, 0, 0, 0, 0, 0, 0) for k in range(50)])
    assert "no ACTUATOR_OUTPUT_STATUS, SERVO_OUTPUT_RAW or SET_ACTUATOR_CONTROL_TARGET messages" in _error(
        run_cli, str(path))


@pytest.mark.timeout(120)
def test_dataflash_without_outputs(run_cli, tmp_path):
    path = tmp_path / "imu.bin"
    write_dataflash(path, synthetic_flight(2.0), with_outputs=False)
    assert f"{path}: no RCOU messages" in _error(run_cli, str(path))


@pytest.mark.timeout(120)
def test_ulog_without_outputs(run_cli, tmp_path):
    path = tmp_path / "rates.ulg"
    write_ulog(path, synthetic_flight(2.0), ["vehicle_angular_velocity"])
    assert "no actuator_motors or actuator_outputs topic" in _error(run_cli, str(path))


@pytest.mark.timeout(120)
def test_too_short(run_cli, tmp_path):
    path = tmp_path / "short.ulg"
    write_ulog(path, synthetic_flight(6.0), list(_ULOG_TOPICS))
    line = _error(run_cli, str(path))
    assert "s of airborne samples with outputs, identification needs 11.5 s" in line


def _csv(tmp_path: Path, flight: dict[str, np.ndarray]) -> Path:
    path = tmp_path / "flight.csv"
    rows = ["t,p,q,r,m1,m2,m3,m4"] + [",".join(f"{v:.9g}" for v in (t, *x, *c))
                                      for t, x, c in zip(flight["t_s"], flight["rates"], flight["commands"],
                                                         strict=True)]
    path.write_text("\n".join(rows) + "\n", encoding="utf-8")
    return path


def _map(tmp_path: Path, **changes: object) -> Path:
    mapping = {"time": "t", "time_unit": "s", "rates": ["p", "q", "r"], "motors": ["m1", "m2", "m3", "m4"],
               "motor_range": [0, 1], "motor_thrust": "linear", **changes}
    path = tmp_path / "map.yaml"
    path.write_text(json.dumps(mapping), encoding="utf-8")
    return path


@pytest.mark.timeout(120)
def test_csv_map_and_gzip(tmp_path):
    import gzip

    flight = synthetic_flight()
    plain = _csv(tmp_path, flight)
    packed = tmp_path / "flight.csv.gz"
    packed.write_bytes(gzip.compress(plain.read_bytes()))
    flipped = _map(tmp_path, rates=["p", "-q", "r"])
    log = read_log(packed, motor_count=4, map_path=flipped)
    assert_allclose(log.rates_rad_s[:, 1], -flight["rates"][:, 1], rtol=1e-8)
    report = identify_logs(plain, lag_free_quad(), map_path=_map(tmp_path))
    assert report.weakest_motor == WEAK  # measured 0.706 against 0.7


@pytest.mark.timeout(120)
@pytest.mark.parametrize(("changes", "expected"), [
    ({"rates": ["p", "q", "yaw_rate"]}, "column 'yaw_rate' (from the map) is not in the header"),
    ({"motors": []}, "motors: at least one motor column is needed"),
    ({"colour": "red"}, "unknown key 'colour'"),
    ({"time_unit": "min"}, "time_unit"),
])
def test_csv_bad_map(run_cli, tmp_path, changes, expected):
    path = _csv(tmp_path, synthetic_flight(2.0))
    line = _error(run_cli, str(path), "--map", str(_map(tmp_path, **changes)))
    assert expected in line


@pytest.mark.timeout(120)
def test_csv_without_map_and_unknown_format(run_cli, tmp_path):
    path = _csv(tmp_path, synthetic_flight(2.0))
    assert "a CSV log needs --map MAP.yaml" in _error(run_cli, str(path))
    other = tmp_path / "flight.txt"
    other.write_text("x", encoding="utf-8")
    assert "unknown log format" in _error(run_cli, str(other))


@pytest.mark.timeout(120)
def test_frame_with_another_motor_count(run_cli, tmp_path):
    path = _csv(tmp_path, synthetic_flight(2.0))
    line = _error(run_cli, str(path), "--map", str(_map(tmp_path)), "--frame", "hex_x")
    assert f"{path}: the map names 4 motor columns, the frame has 6 motors" in line
