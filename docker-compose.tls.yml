# Overlay: TLS between the UAVs/CLI and the SuperLink, and SuperNode authentication (only UAVs
# whose public key was registered may join). Plain insecure mode stays the default without it.
#
#   scripts/make-certs certs 3      # CA, SuperLink certificate (name "superlink"), UAV key pairs
#   docker compose -f docker-compose.yml -f docker-compose.tls.yml up -d
#   UAVFL_UAVS=5 ...                # N UAVs: make keys for at least N (scripts/make-certs certs 5)
#
# Order: superlink healthy -> `register` adds uav-pubs/uav-K.pub for K = 0..UAVFL_UAVS-1 and exits
# -> the UAV replicas connect with their private keys -> submit. UAVFL_CERTS points at another
# folder (default ./certs). Files are bind-mounted read-only into /certs-src; the entrypoint copies
# them to /run/uavfl/certs for the unprivileged user. Every `uav` replica mounts the folder of UAV
# private keys (uav-keys/), and its entrypoint copies only the key of the id the replica claimed:
# the UAV process (user uavfl) can read its own key and no other (make-certs writes them 0600).
#
# `uav-unregistered` (profile auth-check) is a UAV whose key was never registered: the SuperLink
# must refuse it (scripts/test-containers checks this):
#   docker compose -f docker-compose.yml -f docker-compose.tls.yml run --rm uav-unregistered

x-tls-image: &tls-image
  image: ${UAVFL_IMAGE:-uavfl:latest}
  environment: &tls-env
    OMP_NUM_THREADS: "1"
    MKL_NUM_THREADS: "1"

x-ca: &ca
  type: bind
  source: ${UAVFL_CERTS:-./certs}/ca.crt
  target: /certs-src/ca.crt
  read_only: true

x-uav-tls: &uav-tls
  depends_on:
    register:
      condition: service_completed_successfully

services:
  superlink:
    command: [python, -m, uavfl.server.superlink,
              --disable-runtime-dependency-installation,
              --database, /state/superlink.db, --host, 0.0.0.0, --port, "8000",
              --ssl-ca-certfile, /run/uavfl/certs/ca.crt,
              --ssl-certfile, /run/uavfl/certs/server.pem,
              --ssl-keyfile, /run/uavfl/certs/server.key,
              --enable-supernode-auth]
    volumes:
      - *ca
      - {type: bind, source: "${UAVFL_CERTS:-./certs}/server.pem", target: /certs-src/server.pem, read_only: true}
      - {type: bind, source: "${UAVFL_CERTS:-./certs}/server.key", target: /certs-src/server.key, read_only: true}

  # Registers the public keys of UAVs 0..UAVFL_UAVS-1 with the SuperLink, then exits (a key
  # registered before, e.g. after a restart with the persistent database, counts as done).
  register:
    <<: *tls-image
    command: [uavfl-register-keys, /run/uavfl/certs/uav-pubs, --superlink, "superlink:8000",
              --root-certificates, /run/uavfl/certs/ca.crt]
    environment:
      <<: *tls-env
      UAVFL_UAVS: ${UAVFL_UAVS:-3}
    volumes:
      - *ca
      - {type: bind, source: "${UAVFL_CERTS:-./certs}/uav-pubs", target: /certs-src/uav-pubs, read_only: true}
    depends_on:
      superlink: {condition: service_healthy}
    restart: "no"

  # The base file's `uav` replicas over TLS, each with the private key of the id it claimed.
  uav:
    <<: *uav-tls
    command: [uavfl, node, --superlink, "superlink:8000", --uav-id, "{uav_id}",
              --num-uavs, "${UAVFL_UAVS:-3}", --scenario, "${UAVFL_SCENARIO:-paper-18}",
              --data-dir, "/fleet/${UAVFL_SCENARIO:-paper-18}-${UAVFL_UAVS:-3}uavs/uav-{uav_id}",
              --seed, "0",
              --root-certificates, /run/uavfl/certs/ca.crt,
              --auth-supernode-private-key, "/run/uavfl/certs/uav-{uav_id}.key"]
    volumes:
      - *ca
      - {type: bind, source: "${UAVFL_CERTS:-./certs}/uav-keys", target: /certs-src/uav-keys, read_only: true}

  submit:
    command: [uavfl, submit, --superlink, "superlink:8000", --uavs, "${UAVFL_UAVS:-3}",
              --min-uavs, "${UAVFL_UAVS:-3}", --scenario, "${UAVFL_SCENARIO:-paper-18}",
              --rounds, "${UAVFL_ROUNDS:-3}", --local-steps, "${UAVFL_LOCAL_STEPS:-10}",
              --out, "/runs/${UAVFL_RUN:-latest}", --root-certificates, /run/uavfl/certs/ca.crt]
    volumes:
      - *ca

  # A UAV with a valid TLS setup but a key the SuperLink never saw: it must be refused.
  uav-unregistered:
    <<: *tls-image
    profiles: [auth-check]
    command: [uavfl, node, --superlink, "superlink:8000", --uav-id, "0",
              --num-uavs, "${UAVFL_UAVS:-3}", --scenario, "${UAVFL_SCENARIO:-paper-18}",
              --data-dir, /data, --seed, "99",
              --root-certificates, /run/uavfl/certs/ca.crt,
              --auth-supernode-private-key, /run/uavfl/certs/unregistered.key]
    volumes:
      - *ca
      - {type: bind, source: "${UAVFL_CERTS:-./certs}/unregistered.key", target: /certs-src/unregistered.key, read_only: true}
    depends_on:
      superlink: {condition: service_healthy}
    restart: "no"

  # The planner over HTTPS (the SuperLink's certificate: valid for 127.0.0.1 and localhost) with
  # an API key: every route but /healthz needs `Authorization: Bearer $(cat certs/planner-api-key)`.
  # Make the key once: (umask 077; openssl rand -hex 32 >certs/planner-api-key)
  #   curl --cacert certs/ca.crt -H "Authorization: Bearer $(cat certs/planner-api-key)" \
  #        https://127.0.0.1:8080/model
  planner:
    command: [uavfl, serve, --model, "/runs/${UAVFL_RUN:-latest}", --scenario,
              "${UAVFL_SCENARIO:-paper-18}", --host, 0.0.0.0, --port, "8080",
              --ssl-certfile, /run/uavfl/certs/server.pem,
              --ssl-keyfile, /run/uavfl/certs/server.key,
              --api-key-file, /run/uavfl/certs/planner-api-key]
    volumes:
      - *ca
      - {type: bind, source: "${UAVFL_CERTS:-./certs}/server.pem", target: /certs-src/server.pem, read_only: true}
      - {type: bind, source: "${UAVFL_CERTS:-./certs}/server.key", target: /certs-src/server.key, read_only: true}
      - {type: bind, source: "${UAVFL_CERTS:-./certs}/planner-api-key", target: /certs-src/planner-api-key, read_only: true}
    healthcheck:
      # /healthz needs no key; the certificate is checked against the CA like any client would.
      test: ["CMD-SHELL", "python -c \"import ssl, urllib.request; urllib.request.urlopen('https://127.0.0.1:8080/healthz', timeout=3, context=ssl.create_default_context(cafile='/run/uavfl/certs/ca.crt'))\""]
