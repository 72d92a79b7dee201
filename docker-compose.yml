# The paper scenario flown in real time: the SITL stub as the autopilot, the companion
# service beside it, on their own network. Both run the image built from the Dockerfile.
#
#   docker compose up --build                  # sitl -> companion, UDP 14540
#   docker compose --profile router up --build # adds sitl-routed -> router -> companion-routed
#   docker compose --profile router up --build companion-routed sitl-routed   # routed pair only
#
# Direct:  sitl  --udpout-->  companion:14540 (configs/sitl.yaml, udpin://0.0.0.0:14540)
# Routed:  sitl-routed --udpout--> router:14550 (MAVProxy --master=udpin)
#          router --out=udpout--> companion-routed:14541 (configs/routed.yaml, udpin://0.0.0.0:14541)
# The companion locks onto the address its autopilot's heartbeat came from: the stub, or the
# router, which forwards the actuator commands back to its master. `docker compose ps` shows the companion's
# health: its control loop touches /tmp/companion.health (config key health_file).

x-image: &image
  image: adaptive-allocation-companion:0.1.0
  build:
    context: .
    target: companion
  networks: [mavlink]
  restart: on-failure

x-stub: &stub
  <<: *image
  entrypoint: ["sitl-stub"]
  healthcheck:
    disable: true                 # the stub does not write the companion's health file

services:
  companion:
    <<: *image
    command: ["run", "--config", "/etc/companion/config.yaml"]
    volumes:
      - ./configs/sitl.yaml:/etc/companion/config.yaml:ro

  sitl:
    <<: *stub
    command: ["--scenario", "paper", "--connect", "udpout://companion:14540", "--telemetry-hz", "10"]
    depends_on:
      companion:
        condition: service_started

  router:
    profiles: [router]
    image: adaptive-allocation-companion-router:0.1.0
    build:
      context: .
      target: router
    networks: [mavlink]
    restart: on-failure
    command: ["--master=udpin:0.0.0.0:14550", "--out=udpout:companion-routed:14541"]
    depends_on:
      companion-routed:
        condition: service_started

  companion-routed:
    <<: *image
    profiles: [router]
    command: ["run", "--config", "/etc/companion/config.yaml"]
    volumes:
      - ./configs/routed.yaml:/etc/companion/config.yaml:ro

  sitl-routed:
    <<: *stub
    profiles: [router]
    command: ["--scenario", "paper", "--connect", "udpout://router:14550", "--telemetry-hz", "10"]
    depends_on:
      router:
        condition: service_started

networks:
  mavlink: {}
