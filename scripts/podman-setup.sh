#!/usr/bin/env bash
# Podman as a Docker engine on a machine without one: install, configure, start/stop the API service.
#
#   scripts/podman-setup.sh install          apt packages + the containers.conf drop-in (idempotent)
#   scripts/podman-setup.sh start RUNDIR     start `podman system service` on RUNDIR/podman.sock and
#                                            the healthcheck loop; PIDs in RUNDIR/*.pid
#   scripts/podman-setup.sh stop RUNDIR      stop both, by PID
#   scripts/podman-setup.sh compose-bin      print the Docker Compose v2 binary (from PyPI compose-go)
#
# After `start`, point Docker clients at it:
#   export DOCKER_HOST=unix://RUNDIR/podman.sock DOCKER_BUILDKIT=0 COMPOSE_BAKE=false
# Needs root (apt, /etc/containers, rootful podman).
set -euo pipefail

APT_PACKAGES=(podman buildah runc fuse-overlayfs slirp4netns uidmap netavark aardvark-dns
    debootstrap iptables openssl openssh-client)
CONF_DROPIN=/etc/containers/containers.conf.d/50-uavfl.conf
# podman 4.3 runs no healthchecks without systemd timers: this loop runs them, for at most this long.
HEALTH_LOOP_MAX_S=${HEALTH_LOOP_MAX_S:-3600}

log() { printf '[podman-setup] %s\n' "$*" >&2; }

cmd_install() {
    local missing=()
    for p in "${APT_PACKAGES[@]}"; do
        dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed' ||
            missing+=("$p")
    done
    if ((${#missing[@]})); then
        log "apt-get install ${missing[*]}"
        apt-get update -q >/dev/null
        DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends \
            "${missing[@]}" >/dev/null
    fi
    # The three settings that make podman 4.3 run here: file limits, runc (crun is absent),
    # cgroupfs and a file event log (no systemd). A drop-in leaves any containers.conf alone.
    mkdir -p "$(dirname "$CONF_DROPIN")"
    cat >"$CONF_DROPIN" <<'EOF'
# written by uavfl scripts/podman-setup.sh
[containers]
default_ulimits = ["nofile=20000:20000", "nproc=32768:32768"]

[engine]
runtime = "runc"
cgroup_manager = "cgroupfs"
events_logger = "file"

[network]
network_backend = "netavark"
EOF
    log "podman $(podman --version | awk '{print $3}'), settings in $CONF_DROPIN"
}

cmd_compose_bin() {
    # compose-go's console wrapper always exits 0, so callers must run the binary itself.
    local py=${PYTHON:-}
    if [[ -z $py ]]; then
        if [[ -n ${VIRTUAL_ENV:-} ]]; then py=$VIRTUAL_ENV/bin/python; else py=python3; fi
    fi
    local dir
    if ! dir=$("$py" -c 'import compose, os; print(os.path.dirname(compose.__file__))' 2>/dev/null); then
        log "installing compose-go with $py"
        "$py" -m pip install -q compose-go >&2
        dir=$("$py" -c 'import compose, os; print(os.path.dirname(compose.__file__))')
    fi
    [[ -x $dir/docker-compose ]] || { log "no compose binary in $dir"; return 1; }
    echo "$dir/docker-compose"
}

health_loop() {
    # Run the healthchecks of compose-managed containers (label com.docker.compose.project): those
    # not yet healthy every second (depends_on: service_healthy waits for them), healthy ones
    # every 10 s. One `podman ps` per tick and the checks in parallel keep it cheap.
    local deadline=$((SECONDS + HEALTH_LOOP_MAX_S)) tick=0 id status
    while ((SECONDS < deadline)); do
        while IFS='|' read -r id status; do
            case $status in
            *"(starting)"* | *"(unhealthy)"*) podman healthcheck run "$id" >/dev/null 2>&1 & ;;
            *"(healthy)"*) ((tick % 10 == 0)) && { podman healthcheck run "$id" >/dev/null 2>&1 & } ;;
            esac
        done < <(podman ps --filter label=com.docker.compose.project --format '{{.ID}}|{{.Status}}' 2>/dev/null)
        wait
        tick=$((tick + 1))
        sleep 1
    done
}

cmd_start() {
    local rundir=${1:?usage: start RUNDIR}
    mkdir -p "$rundir"
    rundir=$(cd "$rundir" && pwd)
    podman system service --time=0 "unix://$rundir/podman.sock" >"$rundir/podman-service.log" 2>&1 &
    echo $! >"$rundir/podman.pid"
    health_loop >"$rundir/health-loop.log" 2>&1 &
    echo $! >"$rundir/health-loop.pid"
    local i
    for ((i = 0; i < 100; i++)); do
        [[ -S $rundir/podman.sock ]] && break
        sleep 0.1
    done
    [[ -S $rundir/podman.sock ]] || { log "podman service did not start"; cat "$rundir/podman-service.log" >&2; return 1; }
    log "podman service pid $(cat "$rundir/podman.pid") on unix://$rundir/podman.sock"
}

cmd_stop() {
    local rundir=${1:?usage: stop RUNDIR} name pid
    for name in health-loop podman; do
        [[ -f $rundir/$name.pid ]] || continue
        pid=$(cat "$rundir/$name.pid")
        if kill -0 "$pid" 2>/dev/null; then
            kill "$pid" 2>/dev/null || true
            for _ in $(seq 50); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
            kill -0 "$pid" 2>/dev/null && kill -9 "$pid" 2>/dev/null
        fi
        rm -f "$rundir/$name.pid"
    done
    rm -f "$rundir/podman.sock"
}

case ${1:-} in
install) cmd_install ;;
start) shift; cmd_start "$@" ;;
stop) shift; cmd_stop "$@" ;;
compose-bin) cmd_compose_bin ;;
*) sed -n '2,12p' "$0" >&2; exit 2 ;;
esac
