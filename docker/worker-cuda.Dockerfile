# syntax=docker/dockerfile:1
# The policy worker on an NVIDIA GPU (`--device cuda`). Needs the NVIDIA container toolkit on the
# host (`docker run --gpus all`, or the `gpus` entry in docker/compose.yaml's worker-cuda
# profile). Build from the repository root:
#   docker build -f docker/worker-cuda.Dockerfile -t blendagger-worker-cuda .
# The base is NVIDIA's CUDA runtime on Ubuntu 24.04 (Python 3.12, which the project supports).
ARG BASE=nvidia/cuda:12.8.1-cudnn-runtime-ubuntu24.04
FROM ${BASE}

RUN apt-get update \
    && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
       python3 python3-venv python3-pip libegl1 libgl1 libgles2 libglib2.0-0 \
    && rm -rf /var/lib/apt/lists/*

ENV PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1
RUN python3 -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH
# PyPI's default Linux torch wheel is the CUDA build; the range is the one pyproject declares.
RUN pip install "torch>=2.4,<2.14"

WORKDIR /app
COPY pyproject.toml README.md LICENSE ./
COPY server ./server
COPY policy_worker ./policy_worker
COPY robot_adapters ./robot_adapters
COPY web_client ./web_client
# evdev (pynput's, through robosuite) builds from source: a compiler (and Python's headers where
# the base lacks them) only for this step.
RUN apt-get update \
    && headers="$(python3 -c 'import os, sysconfig; print("" if os.path.exists(sysconfig.get_paths()["include"] + "/Python.h") else "python3-dev")')" \
    && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends gcc libc6-dev $headers \
    && pip install ".[worker,sim]" \
    && apt-get purge -y --auto-remove gcc libc6-dev $headers \
    && rm -rf /var/lib/apt/lists/*
COPY docker/worker-entrypoint.sh /usr/local/bin/worker-entrypoint.sh

ENV MUJOCO_GL=egl WORKER_DEVICE=cuda
RUN useradd --create-home --uid 1001 blendagger && mkdir -p /var/blendagger \
    && chown blendagger /var/blendagger
USER blendagger
WORKDIR /var/blendagger
VOLUME /var/blendagger
EXPOSE 8001
HEALTHCHECK --interval=10s --timeout=5s --start-period=900s --retries=3 \
  CMD python3 -c "import urllib.request,sys; sys.exit(urllib.request.urlopen('http://127.0.0.1:8001/healthz', timeout=4).status != 200)"
ENTRYPOINT ["/usr/local/bin/worker-entrypoint.sh"]
