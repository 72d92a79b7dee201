# hex_x flown by the ArduPilot personality (sitl-stub --autopilot ardupilot): a square-wave
# rate command within the vehicle's authority and a 40 % loss of motor 3 half-way through.
# rate_hz is the companion's sample rate: the bridge script sends AAC_SAMP at 100 Hz (the
# personality's own rate loop runs at 400 Hz whatever this says).
vehicle: hex_x
model: rigid_body
rate_hz: 100
duration_s: 40
reference_model:
  continuous_A: [[-8.0, 0.0, 0.0], [0.0, -8.0, 0.0], [0.0, 0.0, -4.0]]
reference:
  type: square
  amplitude_deg_s: [10, 10, 5]
  frequency_hz: [0.5, 0.4, 0.3]
effectiveness: [1, 1, 1, 1, 1, 1]
faults:
  - {time_s: 20.0, motor: 3, effectiveness: 0.6}
adaptation:
  enabled: true
  eta0: max
  R: 1.0
