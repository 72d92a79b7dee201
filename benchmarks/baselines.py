"""The autopilot baselines against the product on the same rigid body, noise and motor fault (docs/baselines.md).

    .venv/bin/python benchmarks/baselines.py [--scenarios DIR] [--duration S] [--eta 0.7]

For each base scenario (``hover_motor_fault_hex_x``: hex_x at 400 Hz; ``hover_motor_fault``: the paper's
hexacopter at 100 Hz; motor 1 to ``--eta`` at 5 s, hover, rate loop only) and each gyro noise (0 and
1 deg/s), every controller of :data:`CONTROLLERS` flies the same scenario with only its ``controller:``
and ``allocation:`` sections changed. Printed per run (markdown): peak and RMS of the true rate error
``||w - r||`` after the fault, peak per axis, the largest tilt, and the settling time: from the fault to
the last time ``||w - r||`` (and, in a column of its own, ``|p|``) exceeds 2 deg/s ("never" if it still
does in the last second).

``--scenarios DIR`` also writes each run's scenario file, so that one figure is
``companion simulate DIR/<file>.yaml --json`` (whose error is that of the measured, noisy rate).

``--survey`` flies instead the set-up of the baselines survey's unpublished rate-loop sketch (its 4.3):
its hexa-X (2 kg, L 0.275 m, T_max 6.5 N, KM 0.05, J = diag(0.03, 0.03, 0.05), motor lag 30 ms), physics
at 2 kHz, control at 400 Hz, gyro noise 0.002 rad/s, the +90 deg motor to 70 % and 50 % at 1 s, figures
over the 6 s after the fault, so that its table and ours can be set side by side.
"""

from __future__ import annotations

import argparse
import copy
import tempfile
from pathlib import Path

import numpy as np
import yaml

from companion.simulation import simulate
from mixers.allocation.px4_mixer import px4_mix
from mixers.feedback.px4_rate import bandwidth_matched_parameters
from mixers.fields import load_yaml_mapping
from mixers.plants import make_plant
from mixers.scenario import Scenario, resolve_scenario_path, scenario_from_mapping

BASES = ("hover_motor_fault_hex_x", "hover_motor_fault")
NOISES_DEG_S = (0.0, 1.0)
SETTLE_DEG_S = 2.0
FAULT_S = 5.0

#: label -> (feedback (None: the scenario's default), allocator or None for the law's own, adaptation overrides,
#: bandwidth-matched PX4 gains). The reference-model rows name their learning rule.
CONTROLLERS: dict[str, tuple[str | None, str | None, dict[str, object], bool]] = {
    "product (default): indi_on_demand + adaptive (10f), priority desaturation": (None, None, {"eta0": "auto"}, False),
    "INDI + adaptive (10f): the default before indi_on_demand": ("indi", "adaptive",
                                                                 {"eta0": "auto", "law": "filtered"}, False),
    "R0 reference model + pseudo-inverse (no integrator)": ("reference_model", "pseudo_inverse", {}, False),
    "reference model + adaptive (10w): the product before": ("reference_model", "adaptive",
                                                              {"eta0": "auto", "law": "windowed"}, False),
    "reference model + adaptive, filtered law (10f)": ("reference_model", "adaptive",
                                                       {"eta0": "auto", "law": "filtered"}, False),
    "B1a PX4 rate PID + PX4 allocator (stock)": ("px4_rate", None, {}, False),
    "B1b PX4, bandwidth-matched to the reference model": ("px4_rate", None, {}, True),
    "PX4 rate PID + adaptive allocation": ("px4_rate", "adaptive", {"eta0": "auto", "law": "windowed"}, False),
    "PX4 rate PID + adaptive, filtered law (10f)": ("px4_rate", "adaptive", {"eta0": "auto", "law": "filtered"},
                                                    False),
    "B3 ArduPilot AC_PID + AP_MotorsMatrix (stock)": ("ardupilot_rate", None, {}, False),
    "B2 INDI + WLS (fixed G)": ("indi", None, {}, False),
    "B2a INDI + WLS with LMS (Paparazzi's bound 2)": ("indi", "wls_lms", {}, False),
}


class TrueRateRecorder:
    """A plant that also keeps the true (noise-free) body rates and tilt of every step."""

    def __init__(self, plant) -> None:  # type: ignore[no-untyped-def]
        self.plant = plant
        self.true_rates: list[np.ndarray] = []

    def __getattr__(self, name: str):  # type: ignore[no-untyped-def]
        return getattr(self.plant, name)

    def step(self, u, effectiveness, speeds) -> None:  # type: ignore[no-untyped-def]
        self.true_rates.append(np.array(self.plant.true_rates_rad_s))
        self.plant.step(u, effectiveness, speeds)


#: The survey's sketch vehicle (its 4.3 and 5.3), rotors as ArduPilot lists a hexa-X: motor 1 is the +90 deg one.
SURVEY_FRAME = {
    "name": "survey_hexa_x", "description": "the baselines survey's 2 kg hexa-X",
    "inertia_kg_m2": [0.03, 0.03, 0.05], "mass_kg": 2.0, "arm_length_m": 0.275,
    "thrust_coefficient": 6.5e-6, "drag_coefficient": 0.05 * 6.5e-6, "max_rotor_speed_rad_s": 1000.0,
    "motor_time_constant_s": 0.03,
    "rotors": [{"azimuth_deg": 90, "spin": "cw"}, {"azimuth_deg": -90, "spin": "ccw"},
               {"azimuth_deg": -30, "spin": "cw"}, {"azimuth_deg": 150, "spin": "ccw"},
               {"azimuth_deg": 30, "spin": "ccw"}, {"azimuth_deg": -150, "spin": "cw"}],
}
SURVEY_FAULT_S = 1.0


def variant(base: str, label: str, noise_deg_s: float, eta: float, duration_s: float | None,
            fault_s: float = FAULT_S, vehicle: str | None = None) -> dict:
    """The scenario mapping of one run."""
    feedback, allocator, adaptation, matched = CONTROLLERS[label]
    mapping = copy.deepcopy(load_yaml_mapping(resolve_scenario_path(base), "scenario"))
    if vehicle is not None:
        mapping["vehicle"] = vehicle
        mapping.setdefault("simulation", {})["physics_rate_hz"] = 2000.0
    if feedback is None:
        mapping.pop("controller", None)
    else:
        mapping["controller"] = {"feedback": feedback}
    allocation = mapping.setdefault("allocation", {})
    allocation.pop("allocator", None)
    if allocator is not None:
        allocation["allocator"] = allocator
    mapping["adaptation"].update(adaptation)
    mapping.setdefault("simulation", {})["gyro_noise_deg_s"] = noise_deg_s
    mapping["faults"] = [{"time_s": fault_s, "motor": 1, "effectiveness": eta}]
    if duration_s is not None:
        mapping["duration_s"] = duration_s
    if matched:
        scenario = scenario_from_mapping(mapping, name=base)
        # per axis |lambda| of A_m: its row norms for these block-diagonal models (2.06, 2.06, 0.1 rad/s)
        omega = np.linalg.norm(scenario.continuous_A, axis=1)
        mapping["controller"]["parameters"] = bandwidth_matched_parameters(
            scenario.frame, px4_mix(scenario.frame).torque_units_Nm, omega)
    return mapping


def fly(scenario: Scenario, fault_s: float = FAULT_S) -> dict[str, float | str]:
    """The figures of one run (module docstring)."""
    recorder = TrueRateRecorder(make_plant(scenario))
    trajectory = simulate(scenario, plant=recorder)  # type: ignore[arg-type]
    w = np.array(recorder.true_rates)
    error_deg_s = np.rad2deg(np.linalg.norm(w - trajectory.r, axis=1))
    axis_deg_s = np.rad2deg(np.abs(w - trajectory.r))
    after = trajectory.t_s >= fault_s
    last_second = trajectory.t_s >= trajectory.t_s[-1] - 1.0

    def settle(signal: np.ndarray) -> str:
        above = np.flatnonzero(after & (signal > SETTLE_DEG_S))
        if above.size == 0:
            return "0"
        if np.any(signal[last_second] > SETTLE_DEG_S):
            return "never"
        return f"{trajectory.t_s[above[-1]] - fault_s:.2f}"

    peak = axis_deg_s[after].max(axis=0)
    return {
        "peak_deg_s": float(error_deg_s[after].max()),
        "rms_deg_s": float(np.sqrt(np.mean(error_deg_s[after] ** 2))),
        "peak_p": float(peak[0]), "peak_q": float(peak[1]), "peak_r": float(peak[2]),
        "tilt_deg": float(np.rad2deg(np.nanmax(trajectory.tilt_rad))),
        "settle_s": settle(error_deg_s),
        "settle_p_s": settle(axis_deg_s[:, 0]),
    }


def _print_header(title: str) -> None:
    print(f"\n{title}")
    print("| controller | peak \\|e\\| (deg/s) | RMS \\|e\\| | peak p / q / r | max tilt (deg) "
          "| settle \\|e\\| to 2 deg/s (s) | settle \\|p\\| (s) |")
    print("|---|---|---|---|---|---|---|")


def _print_row(label: str, row: dict[str, float | str]) -> None:
    print(f"| {label} | {row['peak_deg_s']:.2f} | {row['rms_deg_s']:.3f} | "
          f"{row['peak_p']:.1f} / {row['peak_q']:.1f} / {row['peak_r']:.1f} | {row['tilt_deg']:.1f} | "
          f"{row['settle_s']} | {row['settle_p_s']} |", flush=True)


def survey(scenarios: Path | None) -> None:
    """The survey's rate-loop set-up (module docstring)."""
    with tempfile.TemporaryDirectory() as folder:
        frame_path = Path(folder) / "survey_hexa_x.yaml"
        frame_path.write_text(yaml.safe_dump(SURVEY_FRAME, sort_keys=False))
        noise_deg_s = float(np.rad2deg(0.002))
        for eta in (0.7, 0.5):
            _print_header(f"survey hexa-X, +90 deg motor to {eta} at {SURVEY_FAULT_S:g} s, gyro noise 0.002 rad/s")
            for label in CONTROLLERS:
                mapping = variant(BASES[0], label, noise_deg_s, eta, SURVEY_FAULT_S + 6.0, SURVEY_FAULT_S,
                                  str(frame_path))
                if scenarios is not None:
                    stored = dict(mapping, vehicle="survey_hexa_x.yaml")
                    (scenarios / f"survey_{_stem(label)}_eta{eta:g}.yaml").write_text(
                        yaml.safe_dump(stored, sort_keys=False))
                _print_row(label, fly(scenario_from_mapping(mapping, name="survey"), SURVEY_FAULT_S))
        if scenarios is not None:
            (scenarios / "survey_hexa_x.yaml").write_text(frame_path.read_text())


def _stem(label: str) -> str:
    feedback, allocator, adaptation, matched = CONTROLLERS[label]
    law = f"_{adaptation['law']}" if "law" in adaptation else ""
    return f"{feedback or 'default'}_{allocator or 'own'}{law}{'_matched' if matched else ''}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", type=Path, help="write each run's scenario file into this folder")
    parser.add_argument("--duration", type=float, help="override duration_s (35 s in the base scenarios)")
    parser.add_argument("--eta", type=float, default=0.65, help="effectiveness of motor 1 after the fault")
    parser.add_argument("--survey", action="store_true", help="fly the baselines survey's sketch set-up instead")
    args = parser.parse_args()
    if args.scenarios is not None:
        args.scenarios.mkdir(parents=True, exist_ok=True)
    if args.survey:
        survey(args.scenarios)
        return
    for base in BASES:
        for noise in NOISES_DEG_S:
            _print_header(f"{base}, motor 1 to {args.eta} at {FAULT_S:g} s, gyro noise {noise:g} deg/s")
            for label in CONTROLLERS:
                mapping = variant(base, label, noise, args.eta, args.duration)
                if args.scenarios is not None:
                    (args.scenarios / f"{base}_{_stem(label)}_eta{args.eta:g}_noise{noise:g}.yaml").write_text(
                        yaml.safe_dump(mapping, sort_keys=False))
                _print_row(label, fly(scenario_from_mapping(mapping, name=base)))


if __name__ == "__main__":
    main()
