"""Write your own output: the allocation mathematics used directly, with no MAVLink at all.

Runs a scenario's rate controller (:meth:`mixers.scenario.Scenario.controller`, the object the
service runs on telemetry) against the scenario's own plant model, and writes what an
integrator of another autopilot would need each control period - the per-motor command in
[0, 1] of :class:`mixers.actuation.MotorCommandMap` - as JSON lines, one object per step.

    python examples/custom_output.py [OUT.jsonl]    # default: standard output
"""

from __future__ import annotations

import json
import sys

import numpy as np

from mixers.actuation import MotorCommandMap
from mixers.plants import make_plant
from mixers.scenario import load_scenario


def main(argv: list[str]) -> None:
    scenario = load_scenario("square_fault")
    design = scenario.design()
    controller = scenario.controller(design)
    plant = make_plant(scenario)
    command_map = MotorCommandMap.for_frame(scenario.frame)
    faults = scenario.fault_schedule()
    references = scenario.reference_samples()
    commands = np.empty(scenario.frame.motor_count)
    out = open(argv[0], "w", encoding="utf-8") if argv else sys.stdout
    try:
        for k, t_s in enumerate(scenario.times_s()):
            output = controller.step(plant.rates_rad_s, references[k])
            command_map.to_normalised(output.u, commands, output.speeds)
            out.write(json.dumps({"t_s": round(float(t_s), 6), "motors": [round(float(c), 6) for c in commands],
                                  "error_rad_s": float(np.linalg.norm(output.e))}) + "\n")
            plant.step(output.u, faults.effectiveness_at(t_s), output.speeds)
    finally:
        if out is not sys.stdout:
            out.close()


if __name__ == "__main__":
    main(sys.argv[1:])
