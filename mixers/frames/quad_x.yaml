# Quadrotor in X configuration, Iris-class parameters. Numbered clockwise from front-right;
# diagonal pairs share a spin direction.
name: quad_x
description: Quad X, Iris-class parameters (1.5 kg, 0.25 m arms)
inertia_kg_m2: [0.029125, 0.029125, 0.055225]
mass_kg: 1.5
arm_length_m: 0.25
thrust_coefficient: 5.84e-6
drag_coefficient: 3.504e-7        # moment constant 0.06 m times k_l
max_rotor_speed_rad_s: 1100.0
motor_time_constant_s: 0.02
rotors:
  - {azimuth_deg: 45, spin: ccw}
  - {azimuth_deg: 135, spin: cw}
  - {azimuth_deg: 225, spin: ccw}
  - {azimuth_deg: 315, spin: cw}
