# Column map of the CrazyPAD controller logs for `companion identify --map` (frame crazyflie21).
# Bitcraze's body frame is x forward, y left, z up, and the log's r_pitch is already -gyro.y
# (positive nose up, as FRD's q); FRD's r is minus Bitcraze's yaw rate, FRD's z minus its z.
time: timestamp
time_unit: ms
rates: [controller.r_roll, controller.r_pitch, -controller.r_yaw]
motors: [m1, m2, m3, m4]
motor_range: [0, 65535]
# Thrust is close to linear in the command near hover (Bitcraze's thrust-stand table: 28.6 g at
# 56.25 %, 32.8 g at 62.5 %, a local exponent of 1.3); hover is about 61 % here.
motor_thrust: linear
specific_force_z: -controller.accelz
specific_force_unit: g
