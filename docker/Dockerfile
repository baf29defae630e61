# uavfl image: SuperLink, UAV nodes (SuperNodes), the run submitter and the planner, from wheels.
#
# Build from the repository root after `scripts/build-wheels` (wheels/ holds the project and every
# dependency, torch as the CPU build), so the build needs no network. The dependencies are the
# versions of requirements/lock.txt, the lock that scripts/setup and CI install from:
# wheels/requirements.txt pins each one (name==version) and wheels/ holds no other version.
#   scripts/build-wheels && docker build -f docker/Dockerfile -t uavfl .
# BASE_IMAGE is any Debian-like image with Python 3.11 and venv (default python:3.11-slim;
# scripts/make-base-image makes one with debootstrap where no registry is reachable).
ARG BASE_IMAGE=python:3.11-slim

FROM ${BASE_IMAGE} AS build
# The dependencies only, every one pinned at its lock version: rebuilt when the requirements or
# dependency wheels change.
COPY wheels/requirements.txt wheels/*.whl /wheels/
RUN set -eu; \
    python3 -m venv /opt/uavfl; \
    /opt/uavfl/bin/pip install --no-cache-dir --no-index --find-links /wheels \
        -r /wheels/requirements.txt; \
    /opt/uavfl/bin/python -c "import torch; assert '+cpu' in torch.__version__, torch.__version__"

FROM ${BASE_IMAGE}
# Processes run as an unprivileged user; the entrypoint starts as root only to hand mounted
# keys to that user (see docker/entrypoint.sh).
RUN set -eu; \
    groupadd --gid 10001 uavfl; \
    useradd --uid 10001 --gid uavfl --create-home --home-dir /home/uavfl uavfl; \
    mkdir -p /data /runs /state; \
    chown uavfl:uavfl /data /runs /state
# The dependencies (1.6 GB) as one layer that stays cached while only the project changes.
COPY --from=build /opt/uavfl /opt/uavfl
COPY wheels/project/ /tmp/uavfl-project/
RUN set -eu; \
    if ! ls /tmp/uavfl-project/uavfl-*.whl >/dev/null 2>&1; then \
        echo "wheels/project has no uavfl wheel: run scripts/build-wheels first" >&2; exit 1; \
    fi; \
    /opt/uavfl/bin/pip install --no-cache-dir --no-index --no-deps /tmp/uavfl-project/uavfl-*.whl; \
    /opt/uavfl/bin/pip check; \
    rm -rf /tmp/uavfl-project
COPY docker/entrypoint.sh /usr/local/bin/uavfl-entrypoint
COPY docker/register-keys.sh /usr/local/bin/uavfl-register-keys
# NUMBA_CACHE_DIR: numba's on-disk cache needs a writable folder; site-packages is root's.
ENV PATH=/opt/uavfl/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    UAVFL_CACHE=/home/uavfl/.cache/uavfl \
    NUMBA_CACHE_DIR=/home/uavfl/.cache/numba
WORKDIR /home/uavfl
ENTRYPOINT ["/usr/local/bin/uavfl-entrypoint"]
CMD ["uavfl", "--help"]
