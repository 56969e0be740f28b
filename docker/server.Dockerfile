# syntax=docker/dockerfile:1
# The teleoperation server (CPU): FastAPI, the 30 Hz station with MuJoCo (EGL, software
# rendering), the lab's jobs (training and evaluation run here as subprocesses, so the CPU torch
# build is installed too) and the browser pages. Build from the repository root:
#   docker build -f docker/server.Dockerfile -t blendagger-server .
# BASE is any Debian-bookworm-like image with python3 (>= 3.11), python3-venv and pip; the
# default is the official Python image. docker/build-here.sh builds it from a debootstrap base.
ARG BASE=python:3.11-slim-bookworm
FROM ${BASE}

# libegl1/libgl1/libgles2: MuJoCo's EGL renderer (cameras); libglib2.0-0: OpenCV.
RUN apt-get update \
    && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
       libegl1 libgl1 libgles2 libglib2.0-0 \
    && rm -rf /var/lib/apt/lists/*

# PyTorch's CPU wheels: a plain torch requirement would pull the multi-GB CUDA build. Point
# TORCH_INDEX_URL at PyTorch's CPU wheel index, or leave it empty and mount a folder of wheels at
# /wheels (PIP_FIND_LINKS) as docker/build-here.sh does.
ARG TORCH_VERSION=2.13.0
ARG TORCH_INDEX_URL=
ENV PIP_FIND_LINKS=/wheels PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1
RUN python3 -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH
RUN if [ -n "$TORCH_INDEX_URL" ]; then \
      pip install "torch==${TORCH_VERSION}" --index-url "$TORCH_INDEX_URL"; \
    else \
      pip install "torch==${TORCH_VERSION}"; \
    fi

WORKDIR /app
COPY pyproject.toml README.md LICENSE ./
COPY server ./server
COPY policy_worker ./policy_worker
COPY robot_adapters ./robot_adapters
COPY web_client ./web_client
COPY examples ./examples
# evdev (pynput's, through robosuite) builds from source: a compiler (and Python's headers where
# the base lacks them) only for this step.
RUN apt-get update \
    && headers="$(python3 -c 'import os, sysconfig; print("" if os.path.exists(sysconfig.get_paths()["include"] + "/Python.h") else "python3-dev")')" \
    && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends gcc libc6-dev $headers \
    && pip install ".[all]" \
    && apt-get purge -y --auto-remove gcc libc6-dev $headers \
    && rm -rf /var/lib/apt/lists/*

ENV MUJOCO_GL=egl
RUN useradd --create-home --uid 1000 blendagger && mkdir -p /var/blendagger \
    && chown blendagger /var/blendagger
USER blendagger
# Relative paths (var/...) resolve inside the volume, never in the read-only install.
WORKDIR /var/blendagger
VOLUME /var/blendagger
EXPOSE 8000
HEALTHCHECK --interval=10s --timeout=5s --start-period=60s --retries=3 \
  CMD python3 -c "import urllib.request,sys; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4).status != 200)"
# The worker is another container (docker/compose.yaml): serve the station against it.
ENTRYPOINT ["blendagger"]
CMD ["serve", "--host", "0.0.0.0", "--port", "8000", "--var-dir", "/var/blendagger", \
     "--recorder-dir", "/var/blendagger/episodes", "--no-scene-view"]
