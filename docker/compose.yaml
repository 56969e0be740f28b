# A lab: the teleoperation server, the policy worker and PostgreSQL, on one host.
#   cd docker && ./make-secrets.sh && docker compose -p blendagger up -d
# Then open http://HOST:8000/ (the staff token is in docker/secrets/staff_token).
# The secrets are files under docker/secrets/ (make-secrets.sh writes random ones; never commit
# them). The server and the worker share the `blendagger-var` volume: checkpoints that the lab's
# training jobs write there are the ones the worker may load (its --checkpoint-roots).
# The GPU worker: `docker compose --profile cuda up -d worker-cuda` and point the server at it
# with BLENDAGGER_WORKER_URL=ws://worker-cuda:8001.
services:
  postgres:
    image: ${BLENDAGGER_POSTGRES_IMAGE:-postgres:16-bookworm}
    environment:
      POSTGRES_USER: blendagger
      POSTGRES_DB: blendagger
      POSTGRES_PASSWORD_FILE: /run/secrets/db_password
    secrets: [db_password]
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U blendagger -d blendagger"]
      interval: 5s
      timeout: 5s
      retries: 20
    restart: unless-stopped

  worker:
    image: ${BLENDAGGER_WORKER_IMAGE:-blendagger-worker:latest}
    build:
      context: ..
      dockerfile: docker/worker.Dockerfile
    environment:
      WORKER_API_KEY_FILE: /run/secrets/worker_api_key
      WORKER_TASK: lift
    secrets: [worker_api_key]
    volumes:
      - blendagger-var:/var/blendagger
    healthcheck:
      test: ["CMD", "python3", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:8001/healthz', timeout=4)"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 900s  # the first start records demos and trains the default policy
    restart: unless-stopped

  worker-cuda:
    profiles: [cuda]
    image: ${BLENDAGGER_WORKER_CUDA_IMAGE:-blendagger-worker-cuda:latest}
    build:
      context: ..
      dockerfile: docker/worker-cuda.Dockerfile
    environment:
      WORKER_API_KEY_FILE: /run/secrets/worker_api_key
      WORKER_DEVICE: cuda
    secrets: [worker_api_key]
    volumes:
      - blendagger-var:/var/blendagger
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]
    healthcheck:
      test: ["CMD", "python3", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:8001/healthz', timeout=4)"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 900s
    restart: unless-stopped

  server:
    image: ${BLENDAGGER_SERVER_IMAGE:-blendagger-server:latest}
    build:
      context: ..
      dockerfile: docker/server.Dockerfile
    command:
      - serve
      - --host=0.0.0.0
      - --port=8000
      - --var-dir=/var/blendagger
      - --recorder-dir=/var/blendagger/episodes
      - --no-scene-view
      - --worker.url=${BLENDAGGER_WORKER_URL:-ws://worker:8001}
      - --worker.api-key-file=/run/secrets/worker_api_key
      - --checkpoint-roots=/var/blendagger
    environment:
      BLENDAGGER_STAFF_TOKEN_FILE: /run/secrets/staff_token
      BLENDAGGER_DB_URL_FILE: /run/secrets/db_url
    secrets: [staff_token, worker_api_key, db_url]
    volumes:
      - blendagger-var:/var/blendagger
    ports:
      - "${BLENDAGGER_PORT:-8000}:8000"
    depends_on:
      postgres:
        condition: service_healthy
      worker:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python3", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:8000/healthz', timeout=4)"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 60s
    restart: unless-stopped

secrets:
  staff_token:
    file: ./secrets/staff_token
  worker_api_key:
    file: ./secrets/worker_api_key
  db_password:
    file: ./secrets/db_password
  db_url:
    file: ./secrets/db_url

volumes:
  pgdata:
  blendagger-var:
