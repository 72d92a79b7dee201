"""The control loop flying the scenario's plant in-process, message by message, with hooks to
tamper with the telemetry (the pure :class:`companion.loop.ControlLoop`, no sockets)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.config import ServiceConfig
from companion.loop import ControlLoop, build_loop
from mixers.plants import make_plant
from mixers.scenario import Scenario, load_scenario

#: (time_boot_ms, p, q, r) samples to deliver for one step, given k, its time and the true rates.
Tamper = Callable[[int, int, np.ndarray], list[tuple[int, float, float, float]]]


def honest(k: int, t_ms: int, x: np.ndarray) -> list[tuple[int, float, float, float]]:
    return [(t_ms, float(x[0]), float(x[1]), float(x[2]))]


@dataclass
class Flight:
    loop: ControlLoop
    scenario: Scenario
    x: np.ndarray  # (N, 3) true rates of the plant
    x_r: np.ndarray  # (N, 3) reference model (the same in every run: it depends on r only)
    commands: list[list[float]] = field(default_factory=list)
    theta_norm: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def error_at(self, t_s: float) -> float:
        """||x - x_r|| (rad/s) at the step nearest ``t_s``."""
        k = round(t_s * self.scenario.rate_hz)
        return float(np.linalg.norm(self.x[k] - self.x_r[k]))


def fly(scenario_name: str = "paper", tamper: Tamper = honest, *, config: ServiceConfig | None = None,
        duration_s: float | None = None) -> Flight:
    """Fly ``scenario_name``; each step the plant's true rates go through ``tamper``."""
    scenario = load_scenario(scenario_name)
    companion_mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    loop, _ = build_loop(config or ServiceConfig(), scenario, companion_mav)
    vehicle = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    plant = make_plant(scenario)
    schedule = scenario.fault_schedule()
    command_map = scenario.command_map()
    assert command_map is not None
    steps = round((duration_s or scenario.duration_s) * scenario.rate_hz)
    period_ms = 1000.0 / scenario.rate_hz
    l = scenario.frame.motor_count
    x = np.empty((steps, 3))
    x_r = np.empty((steps, 3))
    theta_norm = np.empty(steps)
    heartbeat = vehicle.heartbeat_encode(mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4)
    heartbeat.pack(vehicle)
    loop.handle(heartbeat, 0.0)
    reference_model = scenario.design()
    xr = np.zeros(3)
    r = scenario.reference_samples()
    u = np.zeros(l)
    flight = Flight(loop=loop, scenario=scenario, x=x, x_r=x_r)
    for k in range(steps):
        t_ms = round(k * period_ms)
        x[k] = plant.rates_rad_s
        x_r[k] = xr
        for sample_ms, p, q, rr in tamper(k, t_ms, x[k].copy()):
            msg = vehicle.attitude_encode(sample_ms & 0xFFFFFFFF, 0, 0, 0, p, q, rr)
            msg.pack(vehicle)
            for command in loop.handle(msg, sample_ms * 1e-3):
                controls = [float(np.float32(c)) for c in command.controls[:l]]  # float32 on the wire
                flight.commands.append(list(command.controls))
                u = command_map.from_normalised(np.array(controls))
        theta_norm[k] = np.linalg.norm(loop.theta_hat)
        xr = reference_model.A_r @ xr + reference_model.B_r @ r[min(k, len(r) - 1)]
        plant.step(u, schedule.effectiveness_at(k / scenario.rate_hz))
    flight.theta_norm = theta_norm
    return flight


@pytest.fixture(scope="session")
def flight():
    """``flight(scenario_name, tamper, config=..., duration_s=...)``: see :func:`fly`."""
    return fly


def lyapunov_series(e: np.ndarray, theta_hat: np.ndarray, theta_star: np.ndarray, *, P: np.ndarray,
                    B: np.ndarray, lam: np.ndarray, eta0: float, gamma: float, lambda_max_mmt: float,
                    m_star: float) -> np.ndarray:
    """V(k) = ln(1 + e^T P e) + (xi / eta0) tr(theta~^T Lambda theta~) of eq. (15) along a run,
    theta~ = theta_hat(k) - theta*, with xi = (1/gamma + lambda_max(B^T P B)) / (2 - eta0 lambda_max(M M^T) m*)
    (Section III-C). e: (N, n); theta_hat: (N, l, n_v); theta_star: (l, n_v)."""
    xi = (1.0 / gamma + np.linalg.eigvalsh(B.T @ P @ B).max()) / (2.0 - eta0 * lambda_max_mmt * m_star)
    assert xi > 0
    values = []
    for e_k, theta_hat_k in zip(e, theta_hat, strict=True):
        tilde = theta_hat_k - theta_star
        values.append(np.log1p(e_k @ P @ e_k) + xi / eta0 * np.trace(tilde.T @ lam @ tilde))
    return np.array(values)


@pytest.fixture(scope="session")
def lyapunov():
    """:func:`lyapunov_series` for the tests of the adaptive laws (test modules cannot import each other)."""
    return lyapunov_series
