# syntax=docker/dockerfile:1
# The policy worker, CPU build: serves a diffusion-policy checkpoint over websocket + msgpack
# (`blendagger worker`). With no checkpoint in the volume it records scripted MuJoCo Lift
# demonstrations and trains the default cpu-small policy first (docker/worker-entrypoint.sh),
# as `blendagger up` does. Build from the repository root:
#   docker build -f docker/worker.Dockerfile -t blendagger-worker .
ARG BASE=python:3.11-slim-bookworm
FROM ${BASE}

RUN apt-get update \
    && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
       libegl1 libgl1 libgles2 libglib2.0-0 \
    && rm -rf /var/lib/apt/lists/*

# See server.Dockerfile: CPU torch from TORCH_INDEX_URL, or from wheels mounted at /wheels.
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
# worker: torch, diffusers, faiss; sim: MuJoCo + robosuite for the first-run default checkpoint.
# evdev (pynput's, through robosuite) builds from source: a compiler (and Python's headers where
# the base lacks them) only for this step.
RUN apt-get update \
    && headers="$(python3 -c 'import os, sysconfig; print("" if os.path.exists(sysconfig.get_paths()["include"] + "/Python.h") else "python3-dev")')" \
    && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends gcc libc6-dev $headers \
    && pip install ".[worker,sim]" \
    && apt-get purge -y --auto-remove gcc libc6-dev $headers \
    && rm -rf /var/lib/apt/lists/*
COPY docker/worker-entrypoint.sh /usr/local/bin/worker-entrypoint.sh

ENV MUJOCO_GL=egl
RUN useradd --create-home --uid 1000 blendagger && mkdir -p /var/blendagger \
    && chown blendagger /var/blendagger
USER blendagger
WORKDIR /var/blendagger
VOLUME /var/blendagger
EXPOSE 8001
HEALTHCHECK --interval=10s --timeout=5s --start-period=900s --retries=3 \
  CMD python3 -c "import urllib.request,sys; sys.exit(urllib.request.urlopen('http://127.0.0.1:8001/healthz', timeout=4).status != 200)"
ENTRYPOINT ["/usr/local/bin/worker-entrypoint.sh"]
