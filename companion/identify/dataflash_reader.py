"""ArduPilot DataFlash logs (``.bin``), read with pymavlink's ``DFReader``.

- Rates and specific force: ``IMU`` (instance 0): ``GyrX..GyrZ`` (rad/s, FRD, after the gyro filter:
  the rate controller's input), ``AccZ`` (m/s^2, about -g in hover), ``TimeUS``.
- Outputs: ``RCOU`` ``C1..C14`` (PWM in us). Motor i + 1 is the channel whose ``SERVOn_FUNCTION`` is
  33 + i (``PARM``), channel i + 1 without those parameters; PWM spans ``MOT_PWM_MIN``..``MOT_PWM_MAX``
  (1000..2000 us when unset or 0).

Each IMU sample takes the RCOU stamped nearest to it within half a sample period; thrust is linear
in the command (``MOT_THST_EXPO`` linearises it).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .log import FlightLog, LogError, checked_flight, nearest_samples

_PWM_RANGE_US = (1000.0, 2000.0)
_MOTOR1_FUNCTION = 33
_CHANNELS = 14


class DataflashReader:
    name = "dataflash"

    def read(self, path: Path, *, motor_count: int) -> FlightLog:
        from pymavlink.DFReader import DFReader_binary

        try:
            reader = DFReader_binary(str(path))
        except Exception as exc:  # DFReader raises struct.error, IndexError, ValueError... on bad files
            raise LogError(f"{path}: not a readable DataFlash log ({type(exc).__name__}: {exc})") from None
        imu: list[tuple[float, ...]] = []
        rcou: list[tuple[float, list[float]]] = []
        params: dict[str, float] = {}
        try:
            while True:
                msg = reader.recv_match(type=["IMU", "RCOU", "PARM"])
                if msg is None:
                    break
                kind = msg.get_type()
                if kind == "IMU" and getattr(msg, "I", 0) == 0:
                    imu.append((msg.TimeUS * 1e-6, msg.GyrX, msg.GyrY, msg.GyrZ, getattr(msg, "AccZ", np.nan)))
                elif kind == "RCOU":
                    pwm = [float(getattr(msg, f"C{c}", np.nan)) for c in range(1, _CHANNELS + 1)]
                    rcou.append((msg.TimeUS * 1e-6, pwm))
                elif kind == "PARM":
                    params[str(msg.Name)] = float(msg.Value)
        finally:
            reader.close()
        if len(imu) < 2:
            raise LogError(f"{path}: no IMU messages: the log has no body rates")
        if not rcou:
            raise LogError(f"{path}: no RCOU messages: the log has no motor outputs")
        channels = _motor_channels(params, motor_count, path)
        samples = np.array(imu, dtype=float)
        t_s = samples[:, 0]
        stamps = np.array([t for t, _ in rcou])
        values = np.array([v for _, v in rcou], dtype=float)[:, channels]
        low = params.get("MOT_PWM_MIN") or _PWM_RANGE_US[0]
        high = params.get("MOT_PWM_MAX") or _PWM_RANGE_US[1]
        period_s = float(np.median(np.diff(t_s)))
        motors = (nearest_samples(t_s, stamps, values, tolerance_s=0.5 * period_s) - low) / (high - low)
        force = samples[:, 4] if np.any(np.isfinite(samples[:, 4])) else None
        return checked_flight(
            path=path, format=self.name, t_s=t_s, rates_rad_s=samples[:, 1:4], motors_norm=motors,
            motor_thrust="linear", specific_force_z_m_s2=force,
            sources={"rates": "IMU", "outputs": "RCOU " + ",".join(f"C{c + 1}" for c in channels),
                     "specific_force": "IMU.AccZ" if force is not None else "none"},
            rates_field="IMU",
        )


def _motor_channels(params: dict[str, float], motor_count: int, path: Path) -> list[int]:
    """0-based RCOU channel of each motor: from ``SERVOn_FUNCTION`` when the log has them."""
    functions = {int(value): int(name[5:-9]) - 1 for name, value in params.items()
                 if name.startswith("SERVO") and name.endswith("_FUNCTION") and name[5:-9].isdigit()}
    if not functions:
        return list(range(motor_count))
    channels = []
    for i in range(motor_count):
        channel = functions.get(_MOTOR1_FUNCTION + i)
        if channel is None or channel >= _CHANNELS:
            raise LogError(f"{path}: PARM: no SERVOn_FUNCTION = {_MOTOR1_FUNCTION + i} (motor {i + 1}) among "
                           f"channels 1..{_CHANNELS}")
        channels.append(channel)
    return channels
