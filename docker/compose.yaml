# The octorotor SITL stack with a zenoh router, for one vehicle.
#   docker compose -f docker/compose.yaml up --build
# A ground station on the host: QGroundControl listens on UDP 14550 and sees the vehicle
# (the autopilot sends there through host.docker.internal); MAVProxy or MAVSDK can also
# reach the autopilot's own ports, published below. Zenoh subscribers on the host join
# the router at tcp/localhost:7447 (`octo-gcs watch --zenoh-mode client --zenoh-connect tcp/localhost:7447`).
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
      - "7447:7447/tcp"
    restart: unless-stopped

  sitl:
    <<: *octo
    command: ["octo-sitl", "--listen", "tcpin:0.0.0.0:4560", "--realtime", "--profile", "ideal"]
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 4560), 1).close()"]
      interval: 5s
      timeout: 3s
      retries: 5

  autopilot:
    <<: *octo
    command: ["octo-autopilot", "--sim", "tcp:sitl:4560", "--realtime",
              "--gcs", "udp:0.0.0.0:18570:host.docker.internal:14550:10",
              "--gcs", "udp:0.0.0.0:14580:host.docker.internal:14540:50",
              "--gcs", "udp:0.0.0.0:14590:bridge:14560:50"]
    depends_on:
      sitl:
        condition: service_healthy
    extra_hosts:
      - "host.docker.internal:host-gateway"
    ports:
      - "18570:18570/udp"
      - "14580:14580/udp"
    healthcheck:
      # healthy while the autopilot holds its GCS port (binding it again fails)
      test: ["CMD", "python", "-c",
             "import socket, sys\ns = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)\ntry:\n    s.bind(('0.0.0.0', 18570))\nexcept OSError:\n    sys.exit(0)\nsys.exit(1)"]
      interval: 5s
      timeout: 3s
      retries: 5

  bridge:
    <<: *octo
    command: ["octo-gcs", "bridge", "--connect", "udpin:0.0.0.0:14560",
              "--zenoh-mode", "client", "--zenoh-connect", "tcp/zenohd:7447", "--no-zenoh-multicast"]
    depends_on:
      - zenohd
      - autopilot
    healthcheck:
      test: ["CMD", "python", "-c",
             "import socket, sys\ns = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)\ntry:\n    s.bind(('0.0.0.0', 14560))\nexcept OSError:\n    sys.exit(0)\nsys.exit(1)"]
      interval: 5s
      timeout: 3s
      retries: 5
