# ellipsoid_ros: the same setup as `make setup`, then the main job (`make demo`).
# Build from the repository root:  docker build -f docker/Dockerfile -t ellipsoid_ros .
# Not built in CI (no Docker engine runs there); scripts/setup.sh, which it calls, is.
FROM python:3.11-slim-bookworm

RUN apt-get update \
    && apt-get install -y --no-install-recommends make git \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /ellipsoid_ros
COPY . .

# Keep DDS traffic inside the container unless the user opens it up.
ENV ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \
    MPLBACKEND=Agg

RUN bash scripts/setup.sh && touch .venv/.setup-stamp

CMD ["make", "demo"]
