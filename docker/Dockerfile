# The octorotor SITL stack: octo-sitl, octo-autopilot, octo-gcs and octo-sim in one image.
# Build from the repository root:  docker build -f docker/Dockerfile -t octo-absmc-sitl .
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    NUMBA_CACHE_DIR=/home/octo/.cache/numba

RUN groupadd --system --gid 10001 octo \
    && useradd --system --uid 10001 --gid octo --create-home --home-dir /home/octo octo

WORKDIR /opt/octo
COPY pyproject.toml README.md constraints.txt ./
COPY octo_core ./octo_core
COPY sitl ./sitl
COPY autopilot ./autopilot
COPY gcs_tools ./gcs_tools
# the versions CI tests (constraints.txt), not whatever is newest on the day of the build
RUN pip install --no-cache-dir -c constraints.txt .

USER 10001:10001
WORKDIR /home/octo
# Compile the numeric kernels once at build time so the first flight starts at once.
RUN octo-sim demo step --in-process --duration 0.1 --no-figures --out /tmp/warmup && rm -rf /tmp/warmup

# What the container serves: the autopilot's MAVLink endpoints, ground stations (18570) and
# APIs (14580). Not 14550/14540: the autopilot sends there, to the ground station's host.
# Not 4560: the simulator link between octo-sitl and octo-autopilot stays inside (one
# container, or the compose network). Not 7447: zenoh is the router's (eclipse/zenoh).
EXPOSE 18570/udp 14580/udp
CMD ["octo-sim", "--help"]
