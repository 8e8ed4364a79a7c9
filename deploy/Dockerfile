# The Python services (sim_robot, recorder, teleop, policy_server, supervisor) in one image.
# Headless MuJoCo rendering through EGL (Mesa); FFmpeg for lerobot's video decoding.
# Build from the repo root: docker build -f deploy/Dockerfile -t ghost-pnr .
FROM python:3.12-slim-bookworm

RUN apt-get update \
 && apt-get install -y --no-install-recommends libegl1 libegl-mesa0 libgl1-mesa-dri libgles2 ffmpeg \
 && rm -rf /var/lib/apt/lists/*
RUN pip install --no-cache-dir uv==0.13.8

WORKDIR /app
ENV UV_PROJECT_ENVIRONMENT=/opt/venv UV_COMPILE_BYTECODE=1 UV_LINK_MODE=copy
COPY pyproject.toml uv.lock ./
RUN uv sync --frozen --no-dev --no-install-project
COPY schemas/ schemas/
COPY services/ services/
COPY sim_robot/ sim_robot/
COPY recorder/ recorder/
COPY trainer/ trainer/
COPY deploy/ deploy/
COPY README.md ./

ENV PATH=/opt/venv/bin:$PATH MUJOCO_GL=egl PYOPENGL_PLATFORM=egl HF_HUB_OFFLINE=1 PYTHONUNBUFFERED=1
# an unprivileged user owns the data volume's mount point; nothing else is writable
RUN useradd --system --uid 10001 --home-dir /data pnr && mkdir -p /data && chown pnr:pnr /data
USER pnr
# each compose service names its command; this one shows what there is
CMD ["python", "-m", "deploy", "--help"]
