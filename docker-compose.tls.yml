# Overlay: TLS between the UAVs/CLI and the SuperLink, and SuperNode authentication (only UAVs
# whose public key was registered may join). Plain insecure mode stays the default without it.
#
#   scripts/make-certs certs 3      # CA, SuperLink certificate (name "superlink"), UAV key pairs
#   docker compose -f docker-compose.yml -f docker-compose.tls.yml up -d
#
# Order: superlink healthy -> `register` adds uav-K.pub for every UAV and exits -> UAVs connect
# with their private keys -> submit. UAVFL_CERTS points at another folder (default ./certs).
# Files are bind-mounted read-only into /certs-src, one by one, so each container sees only its
# own key; the entrypoint copies them to /run/uavfl/certs for the unprivileged user.
# Changing N: repeat the uav-K blocks here too and list uav-K.pub in `register`.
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
    command: [flower-superlink, --disable-runtime-dependency-installation,
              --database, /state/superlink.db, --host, 0.0.0.0, --port, "8000",
              --ssl-ca-certfile, /run/uavfl/certs/ca.crt,
              --ssl-certfile, /run/uavfl/certs/server.pem,
              --ssl-keyfile, /run/uavfl/certs/server.key,
              --enable-supernode-auth]
    volumes:
      - *ca
      - {type: bind, source: "${UAVFL_CERTS:-./certs}/server.pem", target: /certs-src/server.pem, read_only: true}
      - {type: bind, source: "${UAVFL_CERTS:-./certs}/server.key", target: /certs-src/server.key, read_only: true}

  # Registers every UAV's public key with the SuperLink, then exits (a key registered before,
  # e.g. after a restart with the persistent database, counts as done).
  register:
    <<: *tls-image
    command: [uavfl, submit, --superlink, "superlink:8000",
              --root-certificates, /run/uavfl/certs/ca.crt,
              --register-key, /run/uavfl/certs/uav-0.pub,
              --register-key, /run/uavfl/certs/uav-1.pub,
              --register-key, /run/uavfl/certs/uav-2.pub]
    volumes:
      - *ca
      - {type: bind, source: "${UAVFL_CERTS:-./certs}/uav-0.pub", target: /certs-src/uav-0.pub, read_only: true}
      - {type: bind, source: "${UAVFL_CERTS:-./certs}/uav-1.pub", target: /certs-src/uav-1.pub, read_only: true}
      - {type: bind, source: "${UAVFL_CERTS:-./certs}/uav-2.pub", target: /certs-src/uav-2.pub, read_only: true}
    depends_on:
      superlink: {condition: service_healthy}
    restart: "no"

  uav-0:
    <<: *uav-tls
    command: [uavfl, node, --superlink, "superlink:8000", --uav-id, "0", --num-uavs, "3",
              --data-dir, /data, --seed, "0",
              --root-certificates, /run/uavfl/certs/ca.crt,
              --auth-supernode-private-key, /run/uavfl/certs/uav-0.key]
    volumes:
      - *ca
      - {type: bind, source: "${UAVFL_CERTS:-./certs}/uav-0.key", target: /certs-src/uav-0.key, read_only: true}

  uav-1:
    <<: *uav-tls
    command: [uavfl, node, --superlink, "superlink:8000", --uav-id, "1", --num-uavs, "3",
              --data-dir, /data, --seed, "1",
              --root-certificates, /run/uavfl/certs/ca.crt,
              --auth-supernode-private-key, /run/uavfl/certs/uav-1.key]
    volumes:
      - *ca
      - {type: bind, source: "${UAVFL_CERTS:-./certs}/uav-1.key", target: /certs-src/uav-1.key, read_only: true}

  uav-2:
    <<: *uav-tls
    command: [uavfl, node, --superlink, "superlink:8000", --uav-id, "2", --num-uavs, "3",
              --data-dir, /data, --seed, "2",
              --root-certificates, /run/uavfl/certs/ca.crt,
              --auth-supernode-private-key, /run/uavfl/certs/uav-2.key]
    volumes:
      - *ca
      - {type: bind, source: "${UAVFL_CERTS:-./certs}/uav-2.key", target: /certs-src/uav-2.key, read_only: true}

  submit:
    command: [uavfl, submit, --superlink, "superlink:8000", --uavs, "3", --min-uavs, "3",
              --rounds, "${UAVFL_ROUNDS:-3}", --local-steps, "${UAVFL_LOCAL_STEPS:-10}",
              --out, "/runs/${UAVFL_RUN:-latest}", --root-certificates, /run/uavfl/certs/ca.crt]
    volumes:
      - *ca

  # A UAV with a valid TLS setup but a key the SuperLink never saw: it must be refused.
  uav-unregistered:
    <<: *tls-image
    profiles: [auth-check]
    command: [uavfl, node, --superlink, "superlink:8000", --uav-id, "0", --num-uavs, "3",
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
    command: [uavfl, serve, --model, "/runs/${UAVFL_RUN:-latest}", --host, 0.0.0.0, --port, "8080",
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
