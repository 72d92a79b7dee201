# Octocopter in X configuration (rotors at 22.5 + 45 k deg), numbered clockwise from front-right.
name: octo_x
description: Octo X, 3 kg heavy-lift class (0.4 m arms)
inertia_kg_m2: [0.12, 0.12, 0.22]
mass_kg: 3.0
arm_length_m: 0.4
thrust_coefficient: 8.5e-6
drag_coefficient: 1.36e-7
max_rotor_speed_rad_s: 1000.0
motor_time_constant_s: 0.03
rotors:
  - {azimuth_deg: 22.5, spin: ccw}
  - {azimuth_deg: 67.5, spin: cw}
  - {azimuth_deg: 112.5, spin: ccw}
  - {azimuth_deg: 157.5, spin: cw}
  - {azimuth_deg: 202.5, spin: ccw}
  - {azimuth_deg: 247.5, spin: cw}
  - {azimuth_deg: 292.5, spin: ccw}
  - {azimuth_deg: 337.5, spin: cw}
