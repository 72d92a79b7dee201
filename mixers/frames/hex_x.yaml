# Hexacopter in X configuration with RotorS "firefly" parameters (docs/reference.md section 6).
# Rotors numbered clockwise seen from above, starting front-right.
name: hex_x
description: Hex X, RotorS firefly parameters (1.5 kg, 0.215 m arms)
inertia_kg_m2: [0.0347563, 0.0458929, 0.0977]
mass_kg: 1.5
arm_length_m: 0.215
thrust_coefficient: 8.54858e-6
drag_coefficient: 1.367773e-7     # moment constant 0.016 m times k_l
max_rotor_speed_rad_s: 838.0
motor_time_constant_s: 0.025
rotors:
  - {azimuth_deg: 30, spin: ccw}
  - {azimuth_deg: 90, spin: cw}
  - {azimuth_deg: 150, spin: ccw}
  - {azimuth_deg: 210, spin: cw}
  - {azimuth_deg: 270, spin: ccw}
  - {azimuth_deg: 330, spin: cw}
