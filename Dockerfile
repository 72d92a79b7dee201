# Companion service image: `companion` (and the `sitl-stub` simulated vehicle) with runtime
# dependencies only, at the exact versions of deploy/docker/constraints.txt (no matplotlib:
# `--plot` needs the `plot` extra). Default target: the service.
#
#   docker build -t adaptive-allocation-companion:0.1.0 .
#   docker run --rm -p 14540:14540/udp \
#       -v "$PWD/configs/sitl.yaml:/etc/companion/config.yaml:ro" adaptive-allocation-companion:0.1.0
#
# Configuration: mount a config file (format: companion/config.py) at
# /etc/companion/config.yaml, or pass other `companion` arguments as the command.
# The image's own /etc/companion/config.yaml is configs/sitl.yaml.
# State: /var/lib/companion (checkpoints), owned by the `companion` user.
# Health: the service rewrites `health_file` (configs/sitl.yaml: /tmp/companion.health), a JSON
# object with the loop's "state", every second. Healthy: written less than 5 s ago and state
# ACTIVE (answering telemetry); WAITING for an autopilot after the 30 s start period, STALE
# telemetry, a stalled service or no file at all is unhealthy.
# tests/test_packaging.py runs this stage's `pip install` lines in a fresh virtual environment.

FROM python:3.11-slim-bookworm AS runtime

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1

RUN groupadd --system --gid 10001 companion \
    && useradd --system --uid 10001 --gid companion --no-create-home \
        --home-dir /var/lib/companion --shell /usr/sbin/nologin companion \
    && install -d -o companion -g companion -m 0750 /var/lib/companion /var/log/companion

# The source tree as .dockerignore leaves it (no .git, .venv, caches or build output).
COPY . /tmp/src
RUN pip install --no-cache-dir -c /tmp/src/deploy/docker/constraints.txt /tmp/src \
    && install -D -m 0644 /tmp/src/configs/sitl.yaml /etc/companion/config.yaml \
    && rm -rf /tmp/src

USER 10001:10001
WORKDIR /var/lib/companion
VOLUME ["/var/lib/companion"]
# 14540: companion/offboard link (udpin in configs/sitl.yaml); 14541: behind a router.
EXPOSE 14540/udp 14541/udp

HEALTHCHECK --interval=5s --timeout=3s --start-period=30s --retries=3 \
    CMD ["python", "-c", "import json, os, sys, time; p = '/tmp/companion.health'; sys.exit(0 if os.path.exists(p) and time.time() - os.path.getmtime(p) < 5 and json.load(open(p)).get('state') == 'ACTIVE' else 1)"]

ENTRYPOINT ["companion"]
CMD ["run", "--config", "/etc/companion/config.yaml"]


# MAVLink router for docker-compose.yml's `router` profile: MAVProxy, headless. A full
# MAVProxy install pulls GUI stacks (~1.4 GB, docs/reference.md section 4); without its GUI
# dependencies it needs only these on top of the runtime stage.
FROM runtime AS router
USER 0:0
RUN pip install --no-cache-dir --no-deps MAVProxy==1.8.75 \
    && pip install --no-cache-dir defusedxml==0.7.1 pynmeagps==1.1.8
USER 10001:10001
WORKDIR /tmp
HEALTHCHECK NONE
ENTRYPOINT ["mavproxy.py", "--daemon", "--state-basedir=/tmp"]
CMD ["--master=udpin:0.0.0.0:14550", "--out=udpout:companion-routed:14541"]


# The default target (last stage): the service.
FROM runtime AS companion
