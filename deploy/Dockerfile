# syntax=docker/dockerfile:1
# Two images from one file (build from the repo root):
#   docker build -f deploy/Dockerfile --target services -t ghost-pnr:latest .
#       sim_robot, recorder, teleop, supervisor, console: no torch, no lerobot (~1/3 the size)
#   docker build -f deploy/Dockerfile --target policy -t ghost-pnr-policy:latest .
#       the policy server (and recorder convert, trainer): the locked `policy` extra too
# Both: uv's own image for the installer, the locked environment built in a builder stage
# with uv's cache on a cache mount (a rebuild after a code change reinstalls nothing),
# only the virtual environment and the code copied into the runtime, an unprivileged user.
# Headless MuJoCo rendering through EGL (Mesa); FFmpeg for lerobot's video decoding.

FROM ghcr.io/astral-sh/uv:0.13.8 AS uv

# the code, once for both images (copied after the environment: a code change
# rebuilds only that last layer)
FROM scratch AS source
WORKDIR /app
COPY schemas/ schemas/
COPY services/ services/
COPY sim_robot/ sim_robot/
COPY recorder/ recorder/
COPY trainer/ trainer/
COPY deploy/ deploy/

FROM python:3.12-slim-bookworm AS runtime
RUN apt-get update \
 && apt-get install -y --no-install-recommends libegl1 libegl-mesa0 libgl1-mesa-dri libgles2 \
 && rm -rf /var/lib/apt/lists/*
ENV PATH=/opt/venv/bin:$PATH MUJOCO_GL=egl PYOPENGL_PLATFORM=egl HF_HUB_OFFLINE=1 \
    PYTHONUNBUFFERED=1
# an unprivileged user owns the data volume's mount point; nothing else is writable
RUN useradd --system --uid 10001 --home-dir /data pnr && mkdir -p /data && chown pnr:pnr /data
WORKDIR /app

FROM python:3.12-slim-bookworm AS build-services
COPY --from=uv /uv /bin/uv
ENV UV_PROJECT_ENVIRONMENT=/opt/venv UV_COMPILE_BYTECODE=1 UV_LINK_MODE=copy \
    UV_PYTHON_DOWNLOADS=never
WORKDIR /app
RUN --mount=type=cache,target=/root/.cache/uv \
    --mount=type=bind,source=uv.lock,target=uv.lock \
    --mount=type=bind,source=pyproject.toml,target=pyproject.toml \
    uv sync --frozen --no-dev --no-install-project

FROM build-services AS build-policy
RUN --mount=type=cache,target=/root/.cache/uv \
    --mount=type=bind,source=uv.lock,target=uv.lock \
    --mount=type=bind,source=pyproject.toml,target=pyproject.toml \
    uv sync --frozen --no-dev --no-install-project --extra policy

FROM runtime AS policy
RUN apt-get update \
 && apt-get install -y --no-install-recommends ffmpeg \
 && rm -rf /var/lib/apt/lists/*
COPY --from=build-policy /opt/venv /opt/venv
COPY --from=source /app /app
USER pnr
CMD ["python", "-m", "deploy", "--help"]

# last, so a plain `docker build` makes the torch-free image
FROM runtime AS services
COPY --from=build-services /opt/venv /opt/venv
COPY --from=source /app /app
USER pnr
# each compose service names its command; this one shows what there is
CMD ["python", "-m", "deploy", "--help"]
