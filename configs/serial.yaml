# Companion on a real vehicle: autopilot on the companion's UART (Raspberry Pi /dev/ttyAMA0).
# Installed by deploy/systemd/companion.service as /etc/companion/config.yaml.
#
# Before flying, read the README's compatibility table: the companion sends
# SET_ACTUATOR_CONTROL_TARGET (#139), which only PX4 up to v1.13 accepts. PX4 v1.14+
# removed it and ArduPilot never had it; they ignore these commands (docs/reference.md section 3).
#
# The scenario names the airframe (frame geometry, inertia, control rate, reference model,
# adaptation). `sine` flies the paper's 10 kg m^2 hexacopter, a placeholder only: write a
# scenario for your vehicle, put it beside this file and name it here (e.g. vehicle.yaml).
# With reference_source: mavlink the scenario's reference is unused and the learning-rate
# bound (19) is computed for max_command_rate_deg_s on every axis; `eta0: max` (as in `sine`)
# follows it. `paper` would not do here: its eta0 = 8.3585e5, overridden for the paper's
# 5 deg/s envelope, is 85 times the bound for a 30 deg/s one.
scenario: sine
connect: serial:///dev/ttyAMA0?baud=921600   # the autopilot's TELEM port, MAVLink 2
output: px4-actuator-control     # px4-actuator-control (#139: PX4 <= 1.13, the stub) | ardupilot-lua | px4-dds
component_id: 191                  # MAV_COMP_ID_ONBOARD_COMPUTER
system_id: null                    # share the autopilot's system id once seen
autopilot:
  system_id: 1                     # only this autopilot's messages are used
  component_id: 1
telemetry: highres_imu             # HIGHRES_IMU #105 gyro (rad/s); or attitude (ATTITUDE #30)
sample_rate_hz: null               # known stream rate (rate_hz must equal it); null: measured
reference_source: mavlink          # body rates from SET_ATTITUDE_TARGET, not the scenario's
max_command_rate_deg_s: 30         # envelope of live commands: the bound (19) is computed for it
actuator_group: 0
operators: []                       # senders whose SET_ATTITUDE_TARGET counts: [{system_id: 255, component_id: 190}]
px4_dds:                           # read by output px4-dds only (PX4 1.15+ over uXRCE-DDS)
  domain_id: 0                     # PX4's UXRCE_DDS_DOM_ID
  namespace: null                  # PX4's uxrce_dds_client -n; null: none
  release: "1.16"                  # "1.15" | "1.16" | "1.17" | "1.18": the message layouts
  rates_topic: vehicle_odometry    # or vehicle_angular_velocity (a custom export, up to 400 Hz)
  engage: false                    # true: request offboard and arm once the heartbeat ran 1 s
  record: null                     # DDS record of every sample in and out (companion replay)
safety:
  stale_after_periods: 5           # no valid gyro sample for 5 periods -> stop commanding
  max_plausible_rate_deg_s: 2000   # beyond a typical gyro range: a corrupt sample, skipped
  theta_bound: null                # or a Frobenius radius for theta_hat, sized from a SITL run
  prediction_margin: 2              # x the frame's one-step limit on |x - (A x + B M u)|
  prediction_floor_deg_s: 3         # least gyro-noise allowance on every axis (the measured one when larger)
  resume_after_s: 1                 # clean telemetry before adaptation resumes after a fall-back
  rate_mismatch: redesign           # measured rate off rate_hz by > 10 %: redesign | refuse
  frozen_after_s: 0.25              # repeated rates while the model predicts motion: sensor frozen
health_rate_hz: 2
checkpoint:
  path: /var/lib/companion/theta_hat.json   # StateDirectory=companion in the systemd unit
  interval_s: 10
tlog: /var/log/companion/companion.tlog     # LogsDirectory=companion; every packet in and out
health_file: null                  # systemd's watchdog (WatchdogSec=) plays this role
log_level: INFO
reconnect: true                    # re-open a lost tcp/serial link; false: exit 1
signing: null                      # MAVLink 2 signing: {key_file: /etc/companion/mavlink.key, require: true}
