#!/usr/bin/env bash
# Build the images and start the lab with podman on a machine that reaches only Debian's and
# PyPI's package servers (no image registry): the base image is made with debootstrap from
# Debian's packages and imported, PyTorch's CPU wheel comes from a local folder ($WHEELS), and
# PostgreSQL is docker/postgres-local.Dockerfile. Run as root from anywhere:
#   docker/build-here.sh build [server|worker|postgres ...]   debootstrap base + the images
#   docker/build-here.sh up        make-secrets.sh, then the pod: postgres, worker, server
#   docker/build-here.sh smoke     up, wait for the server's /healthz and a staff REST call
#   docker/build-here.sh down      stop and remove the containers (volumes are kept)
# Where an image registry is reachable, use `docker compose` with compose.yaml instead.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT="$(pwd)"
WHEELS="${WHEELS:-/opt/wheels}"            # holds torch-2.13.0+cpu-*.whl
CA_BUNDLE="${CA_BUNDLE:-/etc/ssl/certs/ca-certificates.crt}"  # the host's trusted CAs
WORK="${WORK:-/var/tmp/blendagger-containers}"
BASE=localhost/blendagger-base:bookworm
# This host's kernel refuses raising rlimits (no CAP_SYS_RESOURCE) and runs cgroups v1+v2
# (crun refuses hybrid mode): runc and lowered limits work. A containers.conf of our own says so
# for every container podman starts, the pod's infra container included.
mkdir -p "$WORK"
cat > "$WORK/containers.conf" <<CONF
[containers]
default_ulimits = ["nofile=20000:20000", "nproc=4096:4096"]
[engine]
runtime = "${PODMAN_RUNTIME:-runc}"
CONF
export CONTAINERS_CONF="$WORK/containers.conf"
PODMAN=(podman)
LIMITS=(--ulimit nofile=20000:20000 --ulimit nproc=4096:4096)

ensure_tools() {
  local missing=()
  command -v podman >/dev/null || missing+=(podman)
  command -v runc >/dev/null || missing+=(runc)
  command -v debootstrap >/dev/null || missing+=(debootstrap)
  if [ ${#missing[@]} -gt 0 ]; then
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}"
  fi
}

build_base() {
  if podman image exists "$BASE"; then return; fi
  local mirror
  mirror="$(awk '/^URIs:/{print $2; exit}' /etc/apt/sources.list.d/debian.sources 2>/dev/null || true)"
  mirror="${MIRROR:-${mirror:-http://deb.debian.org/debian}}"
  rm -rf "$WORK/rootfs" && mkdir -p "$WORK"
  debootstrap --variant=minbase --include=python3,python3-venv,python3-pip,ca-certificates \
    bookworm "$WORK/rootfs" "$mirror"
  rm -rf "$WORK"/rootfs/var/cache/apt/archives/*.deb
  tar -C "$WORK/rootfs" -c . | podman import --change 'CMD ["/bin/bash"]' - "$BASE"
}

build_images() {
  mkdir -p "$WORK"
  printf '[global]\ncert = /etc/ssl/certs/ca-certificates.crt\n' > "$WORK/pip.conf"
  local mounts=(-v "$WHEELS:/wheels:ro" -v "$CA_BUNDLE:/etc/ssl/certs/ca-certificates.crt:ro"
    -v "$WORK/pip.conf:/etc/pip.conf:ro")
  local image images=("$@")
  [ ${#images[@]} -gt 0 ] || images=(server worker postgres)
  for image in "${images[@]}"; do
    local file="docker/$image.Dockerfile"
    [ "$image" = postgres ] && file=docker/postgres-local.Dockerfile
    # --format docker: OCI images have no HEALTHCHECK.
    "${PODMAN[@]}" build --format docker "${LIMITS[@]}" "${mounts[@]}" --build-arg BASE="$BASE" \
      -f "$file" -t "blendagger-$image:latest" "$ROOT"
  done
}

up() {
  docker/make-secrets.sh
  local s="$ROOT/docker/secrets"
  podman pod exists blendagger || podman pod create --name blendagger -p "${BLENDAGGER_PORT:-8000}:8000"
  # One pod shares a network namespace: the services reach each other on 127.0.0.1, so the
  # server's worker URL and database host differ from compose.yaml's service names.
  sed 's/@postgres:5432/@127.0.0.1:5432/' "$s/db_url" > "$s/db_url.pod"
  "${PODMAN[@]}" run -d "${LIMITS[@]}" --pod blendagger --name blendagger-postgres \
    -e POSTGRES_USER=blendagger -e POSTGRES_DB=blendagger -e POSTGRES_PASSWORD_FILE=/run/secrets/db_password \
    -v "$s/db_password:/run/secrets/db_password:ro" -v blendagger-pgdata:/var/lib/postgresql/data \
    blendagger-postgres:latest
  "${PODMAN[@]}" run -d "${LIMITS[@]}" --pod blendagger --name blendagger-worker \
    -e WORKER_API_KEY_FILE=/run/secrets/worker_api_key -e WORKER_DEMOS="${WORKER_DEMOS:-20}" \
    -e WORKER_TRAIN_STEPS="${WORKER_TRAIN_STEPS:-}" \
    -v "$s/worker_api_key:/run/secrets/worker_api_key:ro" -v blendagger-var:/var/blendagger \
    blendagger-worker:latest
  wait_http http://127.0.0.1:8001/healthz "${WORKER_WAIT_S:-1500}" blendagger-worker
  "${PODMAN[@]}" run -d "${LIMITS[@]}" --pod blendagger --name blendagger-server \
    -e BLENDAGGER_STAFF_TOKEN_FILE=/run/secrets/staff_token -e BLENDAGGER_DB_URL_FILE=/run/secrets/db_url \
    -v "$s/staff_token:/run/secrets/staff_token:ro" -v "$s/worker_api_key:/run/secrets/worker_api_key:ro" \
    -v "$s/db_url.pod:/run/secrets/db_url:ro" -v blendagger-var:/var/blendagger \
    blendagger-server:latest serve --host=0.0.0.0 --port=8000 --var-dir=/var/blendagger \
    --recorder-dir=/var/blendagger/episodes --no-scene-view \
    --worker.url=ws://127.0.0.1:8001 --worker.api-key-file=/run/secrets/worker_api_key \
    --checkpoint-roots=/var/blendagger
  wait_http http://127.0.0.1:8000/healthz 300 blendagger-server
}

wait_http() {  # URL TIMEOUT_S CONTAINER
  local deadline=$((SECONDS + $2))
  until "${PODMAN[@]}" exec "$3" python3 -c "import urllib.request as u; u.urlopen('$1', timeout=3)" 2>/dev/null; do
    if [ $SECONDS -ge $deadline ]; then
      echo "$3: $1 did not answer in $2 s; its log:" >&2
      podman logs --tail 40 "$3" >&2
      return 1
    fi
    sleep 5
  done
  echo "$3: $1 answers ($SECONDS s)"
}

smoke() {
  up
  local token
  token="$(cat docker/secrets/staff_token)"
  "${PODMAN[@]}" exec blendagger-server python3 -c "
import json, urllib.request as u
health = json.load(u.urlopen('http://127.0.0.1:8000/healthz', timeout=5))
print('healthz:', json.dumps(health)[:400])
request = u.Request('http://127.0.0.1:8000/api/experiments', headers={'Authorization': 'Bearer $token'})
print('GET /api/experiments:', u.urlopen(request, timeout=5).status)
"
  "${PODMAN[@]}" exec blendagger-postgres psql -U blendagger -d blendagger -h /run/postgresql -c '\dt' | head -20
}

down() {
  podman pod rm -f blendagger 2>/dev/null || true
}

ensure_tools
case "${1:-}" in
  build) shift; build_base; build_images "$@" ;;
  up) up ;;
  smoke) smoke ;;
  down) down ;;
  *) sed -n '2,12p' "$0"; exit 2 ;;
esac
