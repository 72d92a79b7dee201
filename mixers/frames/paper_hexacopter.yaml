# The hexacopter of Sisson et al., Section IV, Table I. Gives eq. (21) exactly.
# Mass, rotor speed limit and motor lag are not in the paper: chosen so that hover
# (783 rad/s) sits mid-range and the paper's commands never saturate.
name: paper_hexacopter
description: Sisson et al. Table I hexacopter (rotors at 0, -60, ..., 60 deg; cw/ccw alternating)
inertia_kg_m2: [10.0, 10.0, 14.0]
mass_kg: 30.0
arm_length_m: 1.0
thrust_coefficient: 8.0e-5     # k_l, N/(rad/s)^2
drag_coefficient: 6.0e-6       # k_d, N m/(rad/s)^2
max_rotor_speed_rad_s: 1200.0
motor_time_constant_s: 0.05
rotors:
  - {azimuth_deg: 0, spin: cw}
  - {azimuth_deg: -60, spin: ccw}
  - {azimuth_deg: -120, spin: cw}
  - {azimuth_deg: 180, spin: ccw}
  - {azimuth_deg: 120, spin: cw}
  - {azimuth_deg: 60, spin: ccw}
