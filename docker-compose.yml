# uavfl in containers: a Flower SuperLink, N UAVs (one SuperNode + UAV worker each), a one-shot
# `submit` service that trains and exits, and the path planner on a host port.
#
#   scripts/build-wheels                      # once per code change: wheels/ for the offline build
#   docker compose build                      # image uavfl:latest (BASE_IMAGE build arg below)
#   docker compose up -d                      # comes up in order: superlink -> UAVs -> submit
#   docker compose logs -f submit             # training progress; exits 0 when the run completed
#   curl -s 127.0.0.1:8080/healthz            # 503 until the first global model lands, then 200
#   curl -s -X POST 127.0.0.1:8080/plan -H 'content-type: application/json' \
#        -d '{"start": [5050, 5000], "goal": [6750, 5000], "p0": 0.4}'
#   docker compose down -v                    # stop (UAVs before the SuperLink) and drop volumes
#
# TLS + SuperNode authentication: docker-compose.tls.yml (overlay; see its header).
# Settings from the environment (or an .env file): UAVFL_ROUNDS (3), UAVFL_LOCAL_STEPS (10),
# UAVFL_RUN (latest: the output folder /runs/NAME; a folder that holds a finished run is not
# overwritten, so use a new name or `down -v` to train again),
# UAVFL_PLANNER_PORT (8080, bound on 127.0.0.1 only), UAVFL_IMAGE (uavfl:latest),
# UAVFL_BASE_IMAGE (python:3.11-slim).
#
# HOW TO CHANGE THE NUMBER OF UAVs (N = 3 here):
#   1. set N in `x-num-uavs` below (passed to every UAV and to submit);
#   2. add or remove `uav-K` services (K = 0..N-1: copy a block, replace every K);
#   3. list the same uav-K services under `submit.depends_on` and add one `uav-K-data` volume each;
#   4. with TLS, do the same in docker-compose.tls.yml and run `scripts/make-certs certs N`.

name: uavfl

x-num-uavs: &num-uavs "3"

# Every service runs the same image; `docker compose build` builds it once for all of them.
x-image: &image
  image: ${UAVFL_IMAGE:-uavfl:latest}
  build:
    context: .
    dockerfile: docker/Dockerfile
    args:
      BASE_IMAGE: ${UAVFL_BASE_IMAGE:-python:3.11-slim}
  environment: &env
    # Many small processes per container on shared cores: one math thread each.
    OMP_NUM_THREADS: "1"
    MKL_NUM_THREADS: "1"

# One UAV = one SuperNode + its long-running worker (`uavfl node`), its own data volume.
x-uav: &uav
  <<: *image
  depends_on:
    superlink:
      condition: service_healthy
  restart: on-failure:5
  stop_grace_period: 30s
  healthcheck:
    # Ready = the worker has its data loaded (worker.ready) and the SuperNode's local API answers.
    test: ["CMD-SHELL", "test -f /data/worker.ready && python -c \"import socket; socket.create_connection(('127.0.0.1', 9094), 2).close()\""]
    interval: 5s
    timeout: 5s
    retries: 3
    start_period: 300s

services:
  superlink:
    <<: *image
    # --database: the run survives a SuperLink restart. The ServerApp runs in this container
    # (Flower starts it here) and writes the training output to /runs/latest (run config out-dir).
    command: [flower-superlink, --insecure, --disable-runtime-dependency-installation,
              --database, /state/superlink.db, --host, 0.0.0.0, --port, "8000"]
    environment:
      <<: *env
      UAVFL_CACHE: /state/cache
    volumes:
      - superlink-state:/state
      - runs:/runs
    restart: unless-stopped
    stop_grace_period: 30s
    healthcheck:
      test: ["CMD-SHELL", "python -c \"import socket; socket.create_connection(('127.0.0.1', 8000), 2).close()\""]
      interval: 2s
      timeout: 5s
      retries: 5
      start_period: 120s

  uav-0:
    <<: *uav
    command: [uavfl, node, --superlink, "superlink:8000", --uav-id, "0", --num-uavs, *num-uavs,
              --data-dir, /data, --seed, "0"]
    volumes: [uav-0-data:/data]

  uav-1:
    <<: *uav
    command: [uavfl, node, --superlink, "superlink:8000", --uav-id, "1", --num-uavs, *num-uavs,
              --data-dir, /data, --seed, "1"]
    volumes: [uav-1-data:/data]

  uav-2:
    <<: *uav
    command: [uavfl, node, --superlink, "superlink:8000", --uav-id, "2", --num-uavs, *num-uavs,
              --data-dir, /data, --seed, "2"]
    volumes: [uav-2-data:/data]

  # Submits the training run once every UAV is ready, streams progress, exits 0 when it completed.
  # No --root-certificates: insecure (the local default; TLS in docker-compose.tls.yml).
  submit:
    <<: *image
    command: [uavfl, submit, --superlink, "superlink:8000", --uavs, *num-uavs,
              --min-uavs, *num-uavs, --rounds, "${UAVFL_ROUNDS:-3}",
              --local-steps, "${UAVFL_LOCAL_STEPS:-10}", --out, "/runs/${UAVFL_RUN:-latest}"]
    volumes:
      - runs:/runs:ro   # only to print each round's metrics as they land
    depends_on:
      superlink: {condition: service_healthy}
      uav-0: {condition: service_healthy}
      uav-1: {condition: service_healthy}
      uav-2: {condition: service_healthy}
    restart: "no"

  # Serves the latest global model; starts before any model exists and follows the folder.
  planner:
    <<: *image
    command: [uavfl, serve, --model, "/runs/${UAVFL_RUN:-latest}", --host, 0.0.0.0, --port, "8080"]
    volumes:
      - runs:/runs:ro
    ports:
      - "127.0.0.1:${UAVFL_PLANNER_PORT:-8080}:8080"
    restart: on-failure:5
    healthcheck:
      # Healthy = a model is loaded and plans can be made (the API answers 503 before that).
      test: ["CMD-SHELL", "python -c \"import urllib.request; urllib.request.urlopen('http://127.0.0.1:8080/healthz', timeout=3)\""]
      interval: 5s
      timeout: 5s
      retries: 3
      start_period: 600s

volumes:
  superlink-state:
  runs:
  uav-0-data:
  uav-1-data:
  uav-2-data:
