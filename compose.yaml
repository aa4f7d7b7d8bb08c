# motionlearn as a small cluster on ONE Docker host (docs/deploy.md):
#
#   docker compose up -d --build                  # migrate, Ray head + 1 Ray worker, queue worker, API
#   docker compose up -d --scale ray-worker=4     # 4 Ray workers (RAY_WORKER_CPUS runs each, default 1)
#   MOTIONLEARN_URL=http://127.0.0.1:8000 .venv/bin/motionlearn submit haea-grid --runs 30 --follow
#   docker compose down                           # the data stays in the volume motionlearn-data
#
# Services: ray-head (`ray start --head`), ray-worker (`ray start --address=ray-head:6379`, scalable),
# migrate (`motionlearn db upgrade`, once, before the API and the queue worker start), api
# (`motionlearn api`), worker (`motionlearn worker` with RAY_ADDRESS=ray-head:6379).
#
# The SQLite file lives in the named volume motionlearn-data, mounted by migrate, api and worker only
# (the Ray nodes never touch the database). SQLite over a volume shared by containers is fine on one
# Docker host (one kernel: WAL and file locks work); it is NOT fine across hosts (NFS and other
# network file systems break SQLite's locking): do not put this volume on a network share.

name: motionlearn

x-image: &image
  image: motionlearn:${MOTIONLEARN_TAG:-local}
  build:
    context: .
    dockerfile: Dockerfile
  init: true  # tini as PID 1: forwards SIGTERM to the command and reaps Ray's many child processes

x-ray-env: &ray-env
  # Ray's ports (GCS 6379, raylets, object managers, worker ports, dashboard agent) are reachable only
  # inside this project's private compose network, and none of them is published except the dashboard,
  # on the host's loopback: so Ray's token authentication is off here, as on a local `ray.init`.
  # Nodes on several hosts (a network others can reach) need RAY_AUTH_MODE=token and the same
  # RAY_AUTH_TOKEN on every node and driver instead.
  RAY_AUTH_MODE: ${RAY_AUTH_MODE:-disabled}
  RAY_USAGE_STATS_ENABLED: "0"

x-data-env: &data-env
  MOTIONLEARN_DATA_DIR: /data

x-ray-node: &ray-node
  <<: *image
  shm_size: 1gb  # Ray's object store lives in /dev/shm (Docker's default: 64 MB); see --object-store-memory

services:
  ray-head:
    <<: *ray-node
    command:
      - ray
      - start
      - --head
      - --block
      - --port=6379
      - --num-cpus=${RAY_HEAD_CPUS:-0}  # 0: the head only coordinates; runs go to the ray-worker replicas
      - --object-store-memory=536870912
      - --dashboard-host=0.0.0.0
      - --dashboard-port=8265
      - --disable-usage-stats
    environment: *ray-env
    ports:
      # The Ray dashboard accepts job submissions (arbitrary code): on the host's loopback only.
      - "127.0.0.1:${RAY_DASHBOARD_PORT:-8265}:8265"
    healthcheck:
      test: ["CMD", "ray", "status", "--address=ray-head:6379"]
      interval: 10s
      timeout: 15s
      retries: 6
      start_period: 60s
    restart: unless-stopped

  ray-worker:
    <<: *ray-node
    command:
      - ray
      - start
      - --address=ray-head:6379
      - --block
      - --num-cpus=${RAY_WORKER_CPUS:-1}  # runs this replica executes at once; scale with --scale ray-worker=N
      - --object-store-memory=536870912
      - --disable-usage-stats
    environment: *ray-env
    depends_on:
      ray-head:
        condition: service_healthy
    restart: unless-stopped

  migrate:
    <<: *image
    command: ["motionlearn", "db", "upgrade"]
    environment: *data-env
    volumes:
      - motionlearn-data:/data
    restart: "no"

  api:
    <<: *image
    command: ["motionlearn", "api", "--host", "0.0.0.0", "--port", "8000"]
    environment:
      <<: *data-env
      # Set it (e.g. in .env) to require 'Authorization: Bearer <token>' on every write; clients pass
      # the same value as MOTIONLEARN_API_TOKEN or --token.
      MOTIONLEARN_API_TOKEN: ${MOTIONLEARN_API_TOKEN:-}
      MOTIONLEARN_PROTECT_READS: ${MOTIONLEARN_PROTECT_READS:-false}
    ports:
      # 0.0.0.0 inside the container only makes the published port work; on the host it is bound to
      # 127.0.0.1 unless MOTIONLEARN_PUBLISH says otherwise (e.g. 0.0.0.0:8000, with a token).
      - "${MOTIONLEARN_PUBLISH:-127.0.0.1:8000}:8000"
    volumes:
      - motionlearn-data:/data
    depends_on:
      migrate:
        condition: service_completed_successfully
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=5)"]
      interval: 10s
      timeout: 10s
      retries: 3
      start_period: 30s
    restart: unless-stopped

  worker:
    <<: *ray-node
    # A Ray driver attaches to a raylet on its own host (ray.init(address=...) finds none in a container
    # of its own and gives up): so this container first joins the cluster as a node with 0 CPUs (no run
    # is scheduled here), then runs the queue worker, which connects through RAY_ADDRESS.
    command:
      - sh
      - -c
      - ray start --address=ray-head:6379 --num-cpus=0 --object-store-memory=536870912 --disable-usage-stats && exec motionlearn worker
    environment:
      <<: [*ray-env, *data-env]
      RAY_ADDRESS: ray-head:6379
    volumes:
      - motionlearn-data:/data
    depends_on:
      migrate:
        condition: service_completed_successfully
      ray-head:
        condition: service_healthy
    stop_grace_period: 30s  # SIGTERM: claiming stops, runs in flight go back to the queue at once
    restart: unless-stopped

volumes:
  motionlearn-data:
