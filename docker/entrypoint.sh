#!/bin/sh
# Container entrypoint: claim a UAV id (replicas of `uav`), hand mounted TLS/auth files and fresh
# volumes to user uavfl, then drop root.
#
# UAVFL_CLAIM_DIR set (the scaled `uav` service): first claim an id in 0..UAVFL_UAVS-1 in that
# folder on the shared volume (uavfl.client.claim: unique among running replicas, the same one
# after a restart), then run this script again with UAVFL_UAV_ID set and every "{uav_id}" in the
# command replaced by the id; the command holds the claim for as long as it runs.
#
# Keys are bind-mounted read-only under /certs-src, owned by whoever made them on the host (often
# mode 0600 and unreadable to uid 10001); they are copied to /run/uavfl/certs (0700, owned by
# uavfl) so the services read them as an unprivileged user: pass /run/uavfl/certs/NAME to them.
# From the folder of UAV private keys (/certs-src/uav-keys, mounted into every replica) only this
# replica's own uav-ID.key is copied: each UAV process can read its own key and no other.
set -eu

if [ -n "${UAVFL_CLAIM_DIR:-}" ] && [ -z "${UAVFL_UAV_ID:-}" ]; then
    if [ -z "${UAVFL_UAVS:-}" ]; then
        echo "uavfl-entrypoint: UAVFL_CLAIM_DIR is set but UAVFL_UAVS (the number of UAVs) is not" >&2
        exit 2
    fi
    exec python -m uavfl.client.claim --dir "$UAVFL_CLAIM_DIR" --num-uavs "$UAVFL_UAVS" \
        --wait "${UAVFL_CLAIM_WAIT:-15}" -- "$0" "$@"
fi

if [ "$(id -u)" = 0 ] && id uavfl >/dev/null 2>&1; then
    if [ -d /certs-src ]; then
        install -d -m 0700 -o uavfl -g uavfl /run/uavfl /run/uavfl/certs
        for f in /certs-src/*; do
            [ -f "$f" ] || continue
            install -m 0600 -o uavfl -g uavfl "$f" "/run/uavfl/certs/$(basename "$f")"
        done
        if [ -d /certs-src/uav-keys ]; then
            key=/certs-src/uav-keys/uav-${UAVFL_UAV_ID:-unclaimed}.key
            if [ -z "${UAVFL_UAV_ID:-}" ] || [ ! -f "$key" ]; then
                echo "uavfl-entrypoint: no key $key for this UAV: make one per UAV with" \
                    "scripts/make-certs DIR N (N >= UAVFL_UAVS)" >&2
                exit 2
            fi
            install -m 0600 -o uavfl -g uavfl "$key" "/run/uavfl/certs/$(basename "$key")"
        fi
        if [ -d /certs-src/uav-pubs ]; then   # public keys (the `register` step): all of them
            install -d -m 0700 -o uavfl -g uavfl /run/uavfl/certs/uav-pubs
            for f in /certs-src/uav-pubs/*.pub; do
                [ -f "$f" ] || continue
                install -m 0644 -o uavfl -g uavfl "$f" "/run/uavfl/certs/uav-pubs/$(basename "$f")"
            done
        fi
    fi
    # A host directory bind-mounted over a data folder arrives root-owned, and so does the `fleet`
    # volume (no /fleet in the image): give the top level to uavfl unless it is read-only (the
    # planner's view of /runs). The claim folder in /fleet stays root's (claims run as root).
    for d in /data /runs /state /fleet; do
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
