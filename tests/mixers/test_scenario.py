"""Scenario files: loading, lookup and errors that name the key (mixers.scenario)."""

import copy
import dataclasses

import numpy as np
import pytest
import yaml
from numpy.testing import assert_allclose

from mixers.errors import ConfigError
from mixers.scenario import (
    Fault,
    FaultSchedule,
    load_scenario,
    resolve_scenario_path,
    scenario_from_mapping,
    shipped_scenarios,
)

PAPER = {
    "vehicle": "paper_hexacopter",
    "model": "linear",
    "rate_hz": 10,
    "duration_s": 60,
    "reference_model": {"continuous_A": [[-0.5, -2.0, 0.0], [2.0, -0.5, 0.0], [0.0, 0.0, -0.1]]},
    "reference": {"type": "constant", "value_deg_s": [5, 5, 5]},
    "effectiveness": [1, 0.8, 0.7, 0.9, 1, 0.9],
    "faults": [{"time_s": 30.0, "motor": 3, "effectiveness": 0.5}],
    "adaptation": {"enabled": True, "eta0": 8.3585e5, "R": 1.0},
}


def with_change(path, value):
    data = copy.deepcopy(PAPER)
    target = data
    for key in path[:-1]:
        target = target[key]
    if value is KeyError:
        del target[path[-1]]
    else:
        target[path[-1]] = value
    return data


def test_shipped_paper_scenario_is_section_iv():
    scenario = load_scenario("paper")
    assert scenario.frame.name == "paper_hexacopter"
    assert scenario.step_count == 600
    assert_allclose(scenario.effectiveness, [1, 0.8, 0.7, 0.9, 1, 0.9], rtol=0)
    assert scenario.adaptation.eta0 == 8.3585e5
    assert_allclose(scenario.reference_samples()[0], np.deg2rad([5, 5, 5]), rtol=1e-15)
    assert {"paper", "square_fault", "sine"} <= set(shipped_scenarios())


def test_scenario_by_path_with_relative_vehicle(tmp_path):
    (tmp_path / "frame.yaml").write_text(
        "name: mine\ninertia_kg_m2: [1, 1, 2]\nmass_kg: 1.0\narm_length_m: 0.2\nthrust_coefficient: 1.0e-5\n"
        "drag_coefficient: 1.0e-7\nmax_rotor_speed_rad_s: 1000\nmotor_time_constant_s: 0.02\nrotors:\n"
        + "".join(f"  - {{azimuth_deg: {a}, spin: {s}}}\n"
                  for a, s in ((45, "ccw"), (135, "cw"), (225, "ccw"), (315, "cw")))
    )
    data = with_change(("vehicle",), "frame.yaml")
    data["effectiveness"] = [1, 1, 1, 1]
    data["faults"] = []
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(data))
    scenario = load_scenario(tmp_path / "s.yaml")
    assert scenario.frame.name == "mine" and scenario.frame.motor_count == 4


def test_exponent_floats_without_dot_are_numbers(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text("vehicle: paper_hexacopter\nrate_hz: 1e1\nduration_s: 6e1\nreference_model:\n"
                    "  continuous_A: [[-0.5, -2.0, 0.0], [2.0, -0.5, 0.0], [0.0, 0.0, -0.1]]\n"
                    "reference: {type: constant, value_deg_s: [5, 5, 5]}\nadaptation: {eta0: 8.3585e5}\n")
    scenario = load_scenario(path)
    assert scenario.rate_hz == 10.0 and scenario.adaptation.eta0 == 835850.0


def test_references_sine_and_square():
    data = with_change(("reference",), {"type": "square", "amplitude_deg_s": [5, 5, 5], "frequency_hz": [0.025] * 3})
    scenario = scenario_from_mapping(data)
    r = scenario.reference_samples()
    a = np.deg2rad(5.0)
    # +A while floor(2 f t) is even: 0 <= t < 20 s is +A, 20 <= t < 40 s is -A.
    assert_allclose(r[0], a)
    assert_allclose(r[199], a)
    assert_allclose(r[200], -a)
    assert_allclose(r[400], a)
    data = with_change(("reference",), {"type": "sine", "amplitude_deg_s": [5, 4, 3], "frequency_hz": [0.1, 0.2, 0.0],
                                        "phase_rad": [0, 1.0, 0.5]})
    r = scenario_from_mapping(data).reference_samples()
    t = 2.5
    assert_allclose(r[25], np.deg2rad([5, 4, 3]) * np.sin(2 * np.pi * np.array([0.1, 0.2, 0.0]) * t + [0, 1.0, 0.5]),
                    rtol=1e-13)


def test_fault_schedule_steps_and_ramps():
    schedule = FaultSchedule(np.ones(3), (Fault(time_s=2.0, motor=2, effectiveness=0.0, ramp_s=2.0),
                                          Fault(time_s=1.0, motor=1, effectiveness=0.5)))
    assert_allclose(schedule.effectiveness_at(0.999), [1, 1, 1])
    assert_allclose(schedule.effectiveness_at(1.0), [0.5, 1, 1])
    assert_allclose(schedule.effectiveness_at(3.0), [0.5, 0.5, 1])
    assert_allclose(schedule.effectiveness_at(4.0), [0.5, 0.0, 1])
    assert_allclose(schedule.effectiveness_at(100.0), [0.5, 0.0, 1])


@pytest.mark.parametrize(
    ("path", "value", "message"),
    [
        (("colour",), "red", "scenario: unknown key 'colour'"),
        (("adaptation", "learning_rate"), 1.0, "scenario.adaptation: unknown key 'learning_rate'"),
        (("reference", "value_rad_s"), [1, 1, 1], "scenario.reference: unknown key 'value_rad_s'"),
        (("model",), "quadratic", "scenario.model: 'quadratic' is not one of linear, rigid_body"),
        (("rate_hz",), 0, r"scenario.rate_hz: must be > 0, found 0.0"),
        (("rate_hz",), "fast", "scenario.rate_hz: expected a number, found 'fast'"),
        (("duration_s",), KeyError, "scenario.duration_s: missing"),
        (("vehicle",), "blimp", "frame 'blimp': no such shipped frame"),
        (("reference", "type"), "ramp", "scenario.reference.type: 'ramp' is not one of constant, sine, square"),
        (("reference", "value_deg_s"), [5, 5], r"scenario.reference.value_deg_s: expected 3 entries, found 2"),
        (("reference", "value_deg_s"), [5, ".nan", 5], r"value_deg_s\[1\]: expected a number"),
        (("effectiveness",), [1, 0.8, 0.7, 0.9, 1], "scenario.effectiveness: has 5 entries, the frame has 6 motors"),
        (("effectiveness",), [1, 0.8, 0.0, 0.9, 1, 0.9],
         r"scenario.effectiveness\[2\] \(motor 3\): 0.0 is outside \(0, 1\]"),
        (("effectiveness",), [1, 0.8, 1.5, 0.9, 1, 0.9], r"1.5 is outside \(0, 1\]"),
        (("faults",), [{"time_s": 1.0, "motor": 7, "effectiveness": 0.5}],
         r"scenario.faults\[0\].motor: must be <= 6, found 7"),
        (("faults",), [{"time_s": 1.0, "motor": 0, "effectiveness": 0.5}],
         r"scenario.faults\[0\].motor: must be >= 1, found 0"),
        (("faults",), [{"time_s": 1.0, "motor": 2, "effectiveness": 1.5}],
         r"faults\[0\].effectiveness: must be <= 1.0"),
        (("faults",), [{"time_s": 1.0, "motor": 2, "effect": 0.5}],
         r"scenario.faults\[0\].effectiveness: missing \(required\) \(found unknown key 'effect'"),
        (("adaptation", "eta0"), "fast", "scenario.adaptation.eta0: expected a number, found 'fast'"),
        (("adaptation", "eta0"), -5.0, "scenario.adaptation.eta0: must be > 0, found -5.0"),
        (("adaptation", "R"), [[1, 0], [0, 1]], r"scenario.adaptation.R: expected shape 3 x 3, found 2 x 2"),
        (("adaptation", "enabled"), "yes", "scenario.adaptation.enabled: expected true or false, found 'yes'"),
        (("reference_model", "continuous_A"), [[1, 2, 3]], r"continuous_A: expected shape 3 x 3, found 1 x 3"),
    ],
)
def test_bad_values_name_the_key(path, value, message):
    with pytest.raises(ConfigError, match=message):
        scenario_from_mapping(with_change(path, value))


@pytest.mark.parametrize(("controller", "message"), [
    ({"feedback": "indi", "parameters": {"STABILIZATION_INDI_FILT_CUTOFF": 0}},
     "STABILIZATION_INDI_FILT_CUTOFF: expected a finite number > 0, found 0.0"),
    ({"feedback": "indi_on_demand", "parameters": {"DETECT_SIGMAS": -1}},
     "DETECT_SIGMAS: expected a finite number > 0, found -1.0"),
    ({"feedback": "px4_rate", "parameters": {"MC_ROLLRATE_P": -1}},
     "MC_ROLLRATE_P: expected a finite number >= 0, found -1.0"),
    ({"feedback": "ardupilot_rate", "parameters": {"ATC_RAT_RLL_P": -1}},
     "ATC_RAT_RLL_P: expected a finite number >= 0, found -1.0"),
])
def test_a_feedback_parameter_the_law_does_not_take_is_refused_when_the_file_loads(tmp_path, controller, message):
    """Values are checked with the names, at load (they were only when the law was built, without the file)."""
    path = tmp_path / "mine.yaml"
    path.write_text(yaml.safe_dump({**with_change(("model",), "rigid_body"), "controller": controller}))
    with pytest.raises(ConfigError, match=rf"^scenario file '{path}': scenario.controller.parameters.{message}$"):
        load_scenario(path)


def test_missing_scenario_lists_known():
    with pytest.raises(ConfigError, match=r"scenario 'nope': no such file and no such shipped scenario .*paper"):
        load_scenario("nope")


def test_an_error_in_a_file_names_the_file_the_field_and_the_value(tmp_path):
    path = tmp_path / "mine.yaml"
    path.write_text(yaml.safe_dump(with_change(("rate_hz",), -4)))
    with pytest.raises(ConfigError, match=rf"^scenario file '{path}': scenario.rate_hz: must be > 0, found -4.0$"):
        load_scenario(path)


def test_a_typo_hint_never_names_a_key_already_read():
    """'reference_model' is close to 'reference', but it is a valid key, read before."""
    data = with_change(("reference",), KeyError)
    data["referense"] = PAPER["reference"]
    with pytest.raises(ConfigError, match=r"scenario.reference: missing \(required\) \(found unknown key "
                                          r"'referense': a typo\?\)$"):
        scenario_from_mapping(data)
    with pytest.raises(ConfigError, match=r"^scenario.reference: missing \(required\)$"):
        scenario_from_mapping(with_change(("reference",), KeyError))


def test_adaptation_may_be_left_out():
    """Every adaptation key has a default: no section is the empty one."""
    given = scenario_from_mapping(with_change(("adaptation",), {}))
    left_out = scenario_from_mapping(with_change(("adaptation",), KeyError))
    for field in dataclasses.fields(given.adaptation):
        name = field.name
        assert np.array_equal(getattr(left_out.adaptation, name), getattr(given.adaptation, name)), name
    assert left_out.adaptation.enabled


def test_a_learning_filter_above_half_the_rate_names_the_file_and_the_key(tmp_path):
    """Refused when the scenario is read, not when its controller is built (where the file is not known)."""
    data = yaml.safe_load(resolve_scenario_path("hover_motor_fault").read_text())
    data["adaptation"]["filter_hz"] = 60
    path = tmp_path / "fast_filter.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match=rf"^scenario file '{path}': scenario.adaptation.filter_hz: must be below "
                                          r"half of rate_hz \(50 Hz\), found 60.0$"):
        load_scenario(path)
    data["adaptation"]["filter_hz"] = 49.5
    path.write_text(yaml.safe_dump(data))
    assert load_scenario(path).learning_rule().cutoff_hz == 49.5


def test_bad_yaml_file(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("vehicle: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_scenario(path)
    path.write_text("- a list\n")
    with pytest.raises(ConfigError, match="expected a mapping at the top level, found list"):
        load_scenario(path)


@pytest.mark.parametrize(("feedback", "allocator", "enabled", "flown"), [
    ("reference_model", None, True, "adaptive"),  # today's behaviour for the paper's law
    ("reference_model", None, False, "pseudo_inverse"),
    ("px4_rate", None, True, "px4"),  # naming only the feedback flies the autopilot as it is
    ("ardupilot_rate", None, True, "ardupilot"),
    ("indi", None, True, "wls"),
    ("px4_rate", "adaptive", True, "adaptive"),  # the adaptive allocation behind PX4's rate loop
    ("indi", "wls_lms", True, "wls_lms"),
    ("px4_rate", None, False, "px4"),  # a static allocator does not learn anyway
])
def test_the_feedback_law_names_its_autopilots_allocator(feedback, allocator, enabled, flown):
    data = with_change(("adaptation", "enabled"), enabled)
    data["controller"] = {"feedback": feedback}
    if allocator is not None:
        data["allocation"] = {"allocator": allocator}
    scenario = scenario_from_mapping(data)
    assert scenario.allocator_name == flown
