# The octorotor SITL stack with a zenoh router, for one vehicle.
#   docker compose -f docker/compose.yaml up --build
# A ground station on the host: QGroundControl listens on UDP 14550 and sees the vehicle
# (the autopilot sends there through host.docker.internal); MAVProxy or MAVSDK can also
# reach the autopilot's own ports, published below. Zenoh subscribers on the host join
# the router at tcp/localhost:7447 (`octo-gcs watch --zenoh-mode client --zenoh-connect tcp/localhost:7447`).
# Ports are published on 127.0.0.1 only (OCTO_PUBLISH=0.0.0.0 for every interface); the
# host's side of each can be moved (OCTO_GCS_PORT, OCTO_API_PORT, OCTO_ZENOH_PORT).
# The autopilot is healthy while the simulator link steps (gcs_tools/healthcheck.py).
name: octo-sitl

x-octo: &octo
  image: octo-absmc-sitl:latest
  build:
    context: ..
    dockerfile: docker/Dockerfile
  restart: unless-stopped

services:
  zenohd:
    image: eclipse/zenoh:1.10.2
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    ports:
      - "${OCTO_PUBLISH:-127.0.0.1}:${OCTO_ZENOH_PORT:-7447}:7447/tcp"
    restart: unless-stopped

  sitl:
    <<: *octo
    # No healthcheck of its own: a connection to 4560 would replace the autopilot's (one peer
    # at a time), and the autopilot's healthcheck proves both ends step.
    command: ["octo-sitl", "--listen", "tcpin:0.0.0.0:4560", "--realtime", "--profile", "ideal"]

  autopilot:
    <<: *octo
    command: ["octo-autopilot", "--sim", "tcp:sitl:4560", "--realtime",
              "--gcs", "udp:0.0.0.0:18570:host.docker.internal:14550:10",
              "--gcs", "udp:0.0.0.0:14580:host.docker.internal:14540:50",
              "--gcs", "udp:0.0.0.0:14590:bridge:14560:50",
              "--gcs", "udp:127.0.0.1:14595:127.0.0.1:14596:10"]
    depends_on:
      - sitl
    extra_hosts:
      - "host.docker.internal:host-gateway"
    ports:
      - "${OCTO_PUBLISH:-127.0.0.1}:${OCTO_GCS_PORT:-18570}:18570/udp"
      - "${OCTO_PUBLISH:-127.0.0.1}:${OCTO_API_PORT:-14580}:14580/udp"
    healthcheck:
      # healthy while simulated time advances in the autopilot's ATTITUDE (its last --gcs endpoint)
      test: ["CMD", "python", "-m", "gcs_tools.healthcheck", "--listen", "127.0.0.1:14596", "--timeout", "4"]
      interval: 10s
      timeout: 6s
      start_period: 30s
      retries: 3

  bridge:
    <<: *octo
    command: ["octo-gcs", "bridge", "--connect", "udpin:0.0.0.0:14560",
              "--zenoh-mode", "client", "--zenoh-connect", "tcp/zenohd:7447", "--no-zenoh-multicast"]
    depends_on:
      zenohd:
        condition: service_started
      autopilot:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c",
             "import socket, sys\ns = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)\ntry:\n    s.bind(('0.0.0.0', 14560))\nexcept OSError:\n    sys.exit(0)\nsys.exit(1)"]
      interval: 5s
      timeout: 3s
      retries: 5
