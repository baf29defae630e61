# uavfl image: SuperLink, UAV nodes (SuperNodes), the run submitter and the planner, from wheels.
#
# Build from the repository root after `scripts/build-wheels` (wheels/ holds the project and every
# dependency, torch as the CPU build), so the build needs no network:
#   scripts/build-wheels && docker build -f docker/Dockerfile -t uavfl .
# BASE_IMAGE is any Debian-like image with Python 3.11 and venv (default python:3.11-slim;
# scripts/make-base-image makes one with debootstrap where no registry is reachable).
ARG BASE_IMAGE=python:3.11-slim

FROM ${BASE_IMAGE} AS build
# Dependencies first, in their own layer: rebuilt only when the requirements or wheels change.
COPY wheels/requirements.txt wheels/*.whl /wheels/
RUN set -eu; \
    python3 -m venv /opt/uavfl; \
    /opt/uavfl/bin/pip install --no-cache-dir --no-index --find-links /wheels \
        -r /wheels/requirements.txt; \
    /opt/uavfl/bin/python -c "import torch; assert '+cpu' in torch.__version__, torch.__version__"
COPY wheels/project/ /wheels/project/
RUN set -eu; \
    if ! ls /wheels/project/uavfl-*.whl >/dev/null 2>&1; then \
        echo "wheels/project has no uavfl wheel: run scripts/build-wheels first" >&2; exit 1; \
    fi; \
    /opt/uavfl/bin/pip install --no-cache-dir --no-index --no-deps /wheels/project/uavfl-*.whl; \
    /opt/uavfl/bin/pip check

FROM ${BASE_IMAGE}
# Processes run as an unprivileged user; the entrypoint starts as root only to hand mounted
# keys to that user (see docker/entrypoint.sh).
RUN set -eu; \
    groupadd --gid 10001 uavfl; \
    useradd --uid 10001 --gid uavfl --create-home --home-dir /home/uavfl uavfl; \
    mkdir -p /data /runs /state; \
    chown uavfl:uavfl /data /runs /state
COPY --from=build /opt/uavfl /opt/uavfl
COPY docker/entrypoint.sh /usr/local/bin/uavfl-entrypoint
ENV PATH=/opt/uavfl/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    UAVFL_CACHE=/home/uavfl/.cache/uavfl
WORKDIR /home/uavfl
ENTRYPOINT ["/usr/local/bin/uavfl-entrypoint"]
CMD ["uavfl", "--help"]
