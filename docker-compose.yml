# uavfl in containers: a Flower SuperLink, N UAVs (replicas of one `uav` service: one SuperNode
# + UAV worker each), a one-shot `submit` service that trains and exits, and the path planner on a
# host port.
#
#   scripts/build-wheels                      # once per code change: wheels/ for the offline build
#   docker compose build                      # image uavfl:latest (BASE_IMAGE build arg below)
#   docker compose up -d                      # comes up in order: superlink -> UAVs -> submit
#   UAVFL_UAVS=5 UAVFL_SCENARIO=city-18 docker compose up -d     # 5 UAVs over the city
#   docker compose logs -f submit             # training progress; exits 0 when the run completed
#   curl -s 127.0.0.1:8080/healthz            # 503 until the first global model lands, then 200
#   curl -s -X POST 127.0.0.1:8080/plan -H 'content-type: application/json' \
#        -d '{"start": [5050, 5000], "goal": [6750, 5000], "p0": 0.4}'
#   docker compose down -v                    # stop (UAVs before the SuperLink) and drop volumes
#
# N is UAVFL_UAVS (3): the number of `uav` replicas and what every UAV and `submit` are told.
# Each replica claims its own UAV id 0..N-1 on the shared `fleet` volume (docker/entrypoint.sh,
# uavfl.client.claim; a restarted replica gets its id back) and keeps its data in its own folder
# there, /fleet/SCENARIO-NUAVS/uav-ID. `--scale uav=M` alone, with M != UAVFL_UAVS, is refused:
# M > N replicas find no free id, M < N leaves `submit` waiting for N.
# The scenario is UAVFL_SCENARIO (paper-18; or uma-av-18, city-18): the UAVs fly and measure in
# it, the ServerApp evaluates in it (run config), the planner plans over it.
#
# TLS + SuperNode authentication: docker-compose.tls.yml (overlay; see its header).
# Other settings from the environment (or an .env file): UAVFL_ROUNDS (3), UAVFL_LOCAL_STEPS
# (10), UAVFL_RUN (latest: the output folder /runs/NAME; a folder that holds a finished run is not
# overwritten, so use a new name or `down -v` to train again),
# UAVFL_PLANNER_PORT (8080, bound on 127.0.0.1 only), UAVFL_IMAGE (uavfl:latest),
# UAVFL_BASE_IMAGE (python:3.11-slim).

name: uavfl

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

services:
  superlink:
    <<: *image
    # --database: the run survives a SuperLink restart. The ServerApp runs in this container
    # (Flower starts it here) and writes the training output to /runs/latest (run config out-dir).
    # uavfl.server.superlink is flower-superlink with the same flags (its one-API middlewares
    # kept to their API's paths: server/superlink.py).
    command: [python, -m, uavfl.server.superlink,
              --insecure, --disable-runtime-dependency-installation,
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

  # The UAVs: UAVFL_UAVS replicas of this one service. Before it starts, each replica claims its
  # UAV id on the shared `fleet` volume (UAVFL_CLAIM_DIR: docker/entrypoint.sh) and runs
  # `uavfl node` with "{uav_id}" replaced by it: its own mission (id K of N), its own data folder,
  # its own SuperNode. The seed is `uavfl train`'s default; each UAV's draws also depend on its id.
  uav:
    <<: *image
    command: [uavfl, node, --superlink, "superlink:8000", --uav-id, "{uav_id}",
              --num-uavs, "${UAVFL_UAVS:-3}", --scenario, "${UAVFL_SCENARIO:-paper-18}",
              --data-dir, "/fleet/${UAVFL_SCENARIO:-paper-18}-${UAVFL_UAVS:-3}uavs/uav-{uav_id}",
              --seed, "0"]
    environment:
      <<: *env
      UAVFL_CLAIM_DIR: /fleet/claims
      UAVFL_UAVS: ${UAVFL_UAVS:-3}
    volumes:
      - fleet:/fleet
    deploy:
      replicas: ${UAVFL_UAVS:-3}
    depends_on:
      superlink:
        condition: service_healthy
    restart: on-failure:5
    stop_grace_period: 30s
    healthcheck:
      # Ready = the SuperNode's local API answers: `uavfl node` starts the SuperNode only once its
      # worker has loaded the UAV's data, and stops it when the worker dies.
      test: ["CMD-SHELL", "python -c \"import socket; socket.create_connection(('127.0.0.1', 9094), 2).close()\""]
      interval: 5s
      timeout: 5s
      retries: 3
      start_period: 300s

  # Submits the training run once every UAV replica is ready, streams progress, exits 0 when it completed.
  # No --root-certificates: insecure (the local default; TLS in docker-compose.tls.yml).
  submit:
    <<: *image
    command: [uavfl, submit, --superlink, "superlink:8000", --uavs, "${UAVFL_UAVS:-3}",
              --min-uavs, "${UAVFL_UAVS:-3}", --scenario, "${UAVFL_SCENARIO:-paper-18}",
              --rounds, "${UAVFL_ROUNDS:-3}", --local-steps, "${UAVFL_LOCAL_STEPS:-10}",
              --out, "/runs/${UAVFL_RUN:-latest}"]
    volumes:
      - runs:/runs:ro   # only to print each round's metrics as they land
    depends_on:
      superlink: {condition: service_healthy}
      uav: {condition: service_healthy}   # every replica
    restart: "no"

  # Serves the latest global model; starts before any model exists and follows the folder.
  planner:
    <<: *image
    command: [uavfl, serve, --model, "/runs/${UAVFL_RUN:-latest}", --scenario,
              "${UAVFL_SCENARIO:-paper-18}", --host, 0.0.0.0, --port, "8080"]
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
  fleet:   # UAV id claims and every UAV's data folder
