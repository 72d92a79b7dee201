# Companion against the SITL stub on the same machine or in docker-compose.yml.
#
#   sitl-stub --scenario paper --connect udpout://127.0.0.1:14540 --telemetry-hz 10
#   companion run --config configs/sitl.yaml
#
# The stub sends HEARTBEAT and ATTITUDE to UDP 14540 (the offboard/companion port);
# the companion listens there and locks onto the address of the first autopilot heartbeat. Keys and units:
# companion/config.py. Both sides must fly the same scenario.
scenario: paper                    # installed scenario name, or a path relative to this file
connect: udpin://0.0.0.0:14540     # all interfaces: the stub reaches it as companion:14540 in compose
output: px4-actuator-control     # px4-actuator-control (#139: PX4 <= 1.13, the stub) | ardupilot-lua | px4-dds
component_id: 191                  # MAV_COMP_ID_ONBOARD_COMPUTER
system_id: null                    # share the autopilot's system id once seen
autopilot:
  system_id: 1                     # the stub's (--system-id, default 1); null only with signing
  component_id: 1
telemetry: attitude                # ATTITUDE #30 rollspeed/pitchspeed/yawspeed, rad/s
sample_rate_hz: null               # known stream rate (rate_hz must equal it); null: measured
reference_source: scenario         # the scenario's reference, as in `companion simulate paper`
max_command_rate_deg_s: 30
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
  stale_after_periods: 5           # 0.5 s at the paper's 10 Hz
  max_plausible_rate_deg_s: 2000
  theta_bound: null
  prediction_margin: 2              # x the frame's one-step limit on |x - (A x + B M u)|
  prediction_floor_deg_s: 3         # least gyro-noise allowance on every axis (the measured one when larger)
  resume_after_s: 1                 # clean telemetry before adaptation resumes after a fall-back
  rate_mismatch: redesign           # measured rate off rate_hz by > 10 %: redesign | refuse
  frozen_after_s: 0.25              # repeated rates while the model predicts motion: sensor frozen
health_rate_hz: 2
checkpoint:
  path: null                       # every SITL run starts from theta_hat = 0
  interval_s: 10
tlog: null                         # e.g. out/sitl.tlog (relative to this file)
health_file: /tmp/companion.health # the Dockerfile's HEALTHCHECK reads this file's age
log_level: INFO
reconnect: true                    # re-open a lost tcp/serial link; false: exit 1
signing: null                      # MAVLink 2 signing: {key_file: /etc/companion/mavlink.key, require: true}
