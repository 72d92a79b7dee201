# Bitcraze Crazyflie 2.1 nano quadrotor, quad X, motors numbered as Bitcraze's M1..M4 (file order):
# M1 front right, M2 rear right, M3 rear left, M4 front left (Crazyflie 2.X getting-started guide, the
# firmware mixer of power_distribution_stock.c). Bitcraze's body frame is x forward, y left, z up; here it
# is FRD, so a motor at Bitcraze (x, y) sits at azimuth atan2(-y, x): 45, 135, 225, 315 deg.
# Spin seen from above: M1 ccw, M2 cw, M3 ccw, M4 cw (Bitcraze's propeller-mounting figure; a positive
# yaw-torque demand of the firmware speeds up the clockwise M2 and M4).
name: crazyflie21
description: Crazyflie 2.1 quad X (27 g bare, 0.046 m arms), Bitcraze firmware constants and Foerster (ETH 2015)
# Foerster, "System identification of the Crazyflie 2.0 nano quadrocopter", BSc thesis, ETH Zurich 2015,
# as Bitcraze's firmware carries it (physical_constants.c: 16.6, 16.6, 29.3 e-6 kg m^2 on the diagonal;
# products 0.83, 0.72, 1.8 e-6 in Bitcraze's FLU axes, whose xy and xz change sign in FRD).
inertia_kg_m2:
  - [16.6e-6, -0.83e-6, -0.72e-6]
  - [-0.83e-6, 16.6e-6, 1.8e-6]
  - [-0.72e-6, 1.8e-6, 29.3e-6]
# CF_MASS of the firmware (physicalConstants.h): a bare vehicle. The decks a flight carries (uSD card,
# positioning) add mass that is not known here; a baseline flight of the same vehicle cancels it.
mass_kg: 0.027
arm_length_m: 0.046                 # ARM_LENGTH, platform_defaults_cf2.h (centre to motor axis)
# k_l from Bitcraze's thrust-stand figure used in open simulators: 14.5 g of thrust at 2500 rad/s.
thrust_coefficient: 2.28e-8         # N / (rad/s)^2
# Reaction torque 0.005964552 m times the thrust (Foerster, THRUST_TO_TORQUE_m of the firmware).
drag_coefficient: 1.36e-10          # N m / (rad/s)^2
# Full command: a + b = 0.0915 + 0.0677 = 0.159 N per motor (Foerster's PWM-to-thrust fit) = k_l w_max^2.
max_rotor_speed_rad_s: 2642.0       # about 25 000 rpm (Bitcraze, "Measuring propeller RPM part 3", 2015)
# That post: 0 to 25 000 rpm in about 180 ms, i.e. about three time constants of a first-order lag.
motor_time_constant_s: 0.06
rotors:
  - {azimuth_deg: 45, spin: ccw}    # M1 front right
  - {azimuth_deg: 135, spin: cw}    # M2 rear right
  - {azimuth_deg: 225, spin: ccw}   # M3 rear left
  - {azimuth_deg: 315, spin: cw}    # M4 front left
