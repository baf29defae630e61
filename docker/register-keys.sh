#!/bin/sh
# `register` (docker-compose.tls.yml): register the SuperNode public keys of UAVs 0..UAVFL_UAVS-1
# (DIR/uav-K.pub) with the SuperLink, then exit (`uavfl submit --register-key ...`).
#
#   UAVFL_UAVS=N uavfl-register-keys DIR --superlink HOST:PORT --root-certificates CA
set -eu

if [ $# -lt 1 ]; then
    echo "usage: UAVFL_UAVS=N uavfl-register-keys DIR [uavfl submit flags]" >&2
    exit 2
fi
dir=$1
shift
n=${UAVFL_UAVS:-}
case $n in
    '' | *[!0-9]*) n=0 ;;
esac
if [ "$n" -lt 1 ]; then
    echo "uavfl-register-keys: UAVFL_UAVS must be a whole number >= 1, got '${UAVFL_UAVS:-}'" >&2
    exit 2
fi
# Last key first, each put in front: registered in the order 0..N-1.
k=$((n - 1))
while [ "$k" -ge 0 ]; do
    key=$dir/uav-$k.pub
    if [ ! -f "$key" ]; then
        echo "uavfl-register-keys: no public key $key for UAV $k of $n: make the keys with" \
            "scripts/make-certs DIR $n" >&2
        exit 2
    fi
    set -- --register-key "$key" "$@"
    k=$((k - 1))
done
exec uavfl submit "$@"
