"""Offline closed-loop simulation: the live service's controller against a plant model.

The loop is (7)-(10): at each step k = 0..N-1 (t = k / rate_hz) the controller
sees x(k) and r(k) and returns u(k); the plant then advances with Lambda(t_k)
(initial degradation plus scheduled faults). The controller object is the one
the live service runs on telemetry.
"""

from __future__ import annotations

import numpy as np

from mixers.controller import RateController
from mixers.design import Design
from mixers.plants import RatePlant, make_plant
from mixers.scenario import AXES, Scenario

from .trajectory import Trajectory


def simulate(scenario: Scenario, *, design: Design | None = None, controller: RateController | None = None,
             plant: RatePlant | None = None) -> Trajectory:
    """Run ``scenario`` offline; builds the design, controller and plant it names unless given."""
    design = scenario.design() if design is None else design
    controller = scenario.controller(design) if controller is None else controller
    plant = make_plant(scenario) if plant is None else plant
    schedule = scenario.fault_schedule()
    steps, l = scenario.step_count, scenario.frame.motor_count
    t_s = scenario.times_s()
    r = scenario.reference_samples()
    x = np.empty((steps, AXES))
    x_r = np.empty((steps, AXES))
    u = np.empty((steps, l))
    theta = np.empty((steps, l, controller.allocator.axis_count))
    effectiveness = np.empty((steps, l))
    specific_force = np.full(steps, np.nan)
    tilt = np.full(steps, np.nan)
    for k in range(steps):
        x[k] = plant.rates_rad_s
        force, angle = plant.specific_force_z_m_s2, plant.tilt_rad
        if force is not None:
            specific_force[k] = force
        if angle is not None:
            tilt[k] = angle
        output = controller.step(x[k], r[k])
        x_r[k] = output.x_r
        u[k] = output.u
        theta[k] = controller.theta_hat
        effectiveness[k] = schedule.effectiveness_at(t_s[k])
        plant.step(u[k], effectiveness[k], output.speeds)
    return Trajectory(t_s=t_s, x=x, x_r=x_r, r=r, u=u, theta_hat=theta, effectiveness=effectiveness,
                      speeds=controller.inputs.speeds, specific_force_z_m_s2=specific_force, tilt_rad=tilt)
