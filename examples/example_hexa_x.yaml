# A frame file of your own: the hexa-X the autopilot baselines are worked out on (docs/reference.md
# section 8, docs/baselines.md). L = 0.275 m, C_T = k_l w_max^2 = 6.5 N, K_M = k_d / k_l = 0.05 m; the
# motor list is ArduPilot's hexa-X (AP_MotorsMatrix, motor i at azimuth_deg, spin seen from above).
# Load it with `mixers.geometry.load_frame("examples/example_hexa_x.yaml")` or `--frame` with this path.
name: example_hexa_x
inertia_kg_m2: [0.03, 0.03, 0.05]
mass_kg: 2.0
arm_length_m: 0.275
thrust_coefficient: 6.5e-6
drag_coefficient: 3.25e-7          # 0.05 m x 6.5e-6
max_rotor_speed_rad_s: 1000.0
motor_time_constant_s: 0.03
rotors:
  - {azimuth_deg: 90, spin: cw}
  - {azimuth_deg: -90, spin: ccw}
  - {azimuth_deg: -30, spin: cw}
  - {azimuth_deg: 150, spin: ccw}
  - {azimuth_deg: 30, spin: ccw}
  - {azimuth_deg: -150, spin: cw}
