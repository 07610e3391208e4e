# Troupe: one image for the API server (`troupe serve`) and the queue workers (`troupe worker`).
# Build from the repository root:  docker build -f docker/Dockerfile -t troupe .
# (docker/docker-compose.yml does this for you.)
#
# It installs through the same target as the README, `make setup`: the Makefile's apt step
# adds what is missing (python3 + python3-venv, the shared libraries Open3D loads, nodejs + npm
# for the viewer's three.js), makes /app/.venv with the project installed, and runs `npm ci`.
FROM debian:bookworm-slim

ENV DEBIAN_FRONTEND=noninteractive \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# make itself (everything else comes from `make setup`).
RUN apt-get update \
    && apt-get install -y --no-install-recommends make ca-certificates \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /app
# The learned-evidence models (`make models`, part of `make setup`) go into the image, readable
# by the troupe user; nothing is downloaded at run time.
ENV TROUPE_MODEL_DIR=/app/models
# The whole source first: the project is installed editable, so its packages must be present.
COPY . .
RUN make setup \
    && rm -rf /var/lib/apt/lists/* /root/.cache /root/.npm

RUN useradd --create-home --uid 1000 troupe \
    && mkdir -p /data \
    && chown troupe:troupe /data
USER troupe

# The venv first on PATH: `troupe` and `python` (compose's health check) are the venv's.
ENV PATH=/app/.venv/bin:$PATH \
    TROUPE_DATA_DIR=/data
# Data store: uploads, calibrations, templates, checkpoints, results (shared by all services).
VOLUME ["/data"]
EXPOSE 8000

ENTRYPOINT ["/app/.venv/bin/troupe"]
CMD ["--help"]
