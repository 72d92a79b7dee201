# Hexacopter in + configuration (rotor 1 on the nose), firefly-class parameters.
# Rotors numbered clockwise seen from above.
name: hex_plus
description: Hex +, firefly-class parameters (1.5 kg, 0.215 m arms)
inertia_kg_m2: [0.0347563, 0.0458929, 0.0977]
mass_kg: 1.5
arm_length_m: 0.215
thrust_coefficient: 8.54858e-6
drag_coefficient: 1.367773e-7
max_rotor_speed_rad_s: 838.0
motor_time_constant_s: 0.025
rotors:
  - {azimuth_deg: 0, spin: cw}
  - {azimuth_deg: 60, spin: ccw}
  - {azimuth_deg: 120, spin: cw}
  - {azimuth_deg: 180, spin: ccw}
  - {azimuth_deg: 240, spin: cw}
  - {azimuth_deg: 300, spin: ccw}
