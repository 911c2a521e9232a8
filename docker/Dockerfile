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
COPY pyproject.toml README.md ./
COPY sitl ./sitl
COPY autopilot ./autopilot
COPY gcs_tools ./gcs_tools
RUN pip install --no-cache-dir .

USER 10001:10001
WORKDIR /home/octo
# Compile the numeric kernels once at build time so the first flight starts at once.
RUN octo-sim demo step --in-process --duration 0.1 --no-figures --out /tmp/warmup && rm -rf /tmp/warmup

# simulator link (PX4 simulator API), ground stations, APIs
EXPOSE 4560/tcp 14550/udp 14540/udp 18570/udp 14580/udp
CMD ["octo-sim", "--help"]
