#!/bin/sh
# Container entrypoint: hand mounted TLS/auth files and fresh volumes to user uavfl, then drop root.
#
# Keys are bind-mounted read-only under /certs-src, owned by whoever made them on the host (often
# mode 0600 and unreadable to uid 10001); they are copied to /run/uavfl/certs (0700, owned by
# uavfl) so the services read them as an unprivileged user: pass /run/uavfl/certs/NAME to them.
set -eu

if [ "$(id -u)" = 0 ] && id uavfl >/dev/null 2>&1; then
    if [ -d /certs-src ]; then
        install -d -m 0700 -o uavfl -g uavfl /run/uavfl /run/uavfl/certs
        for f in /certs-src/*; do
            [ -f "$f" ] || continue
            install -m 0600 -o uavfl -g uavfl "$f" "/run/uavfl/certs/$(basename "$f")"
        done
    fi
    # A host directory bind-mounted over a data folder arrives root-owned: give the top level to
    # uavfl unless it is read-only (the planner's view of /runs).
    for d in /data /runs /state; do
        if [ -d "$d" ] && [ -w "$d" ] && [ "$(stat -c %u "$d")" != "$(id -u uavfl)" ]; then
            chown uavfl:uavfl "$d"
        fi
    done
    # setpriv keeps the environment: HOME must follow the user (Flower keeps apps in ~/.flwr).
    HOME=/home/uavfl USER=uavfl LOGNAME=uavfl
    export HOME USER LOGNAME
    exec setpriv --reuid=uavfl --regid=uavfl --init-groups -- "$@"
fi
exec "$@"
