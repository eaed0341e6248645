# cp-hybrid: one image, every entry point (cp-router, cp-sim, cp-agent, cp-fusion, cp-record, ...).
#
# Normal machine (a registry is reachable), from the repository root:
#     docker build -f deploy/Dockerfile -t cp-hybrid .          # or: cd deploy && docker compose build
# No registry (what deploy/harness does): a base image made by deploy/build-base and a wheelhouse:
#     docker build -f deploy/Dockerfile --build-arg BASE_IMAGE=cp-hybrid-base:<hash> \
#         --build-arg WHEELHOUSE=<dir of dependency wheels> --build-arg PROJECT_WHEEL=<dir with cp_hybrid-*.whl> CONTEXT
# WHEELHOUSE and PROJECT_WHEEL are directories inside the build context. With neither given the
# project and its dependencies come from PyPI. The classic builder and BuildKit both work
# (no RUN --mount, no syntax directive to fetch).
ARG BASE_IMAGE=python:3.11-slim

# ---- stage 1: a venv with every dependency (cached as long as the wheelhouse is unchanged) ----
FROM ${BASE_IMAGE} AS deps
ARG WHEELHOUSE=deploy/no-wheelhouse
ENV PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1
COPY ${WHEELHOUSE}/ /wheels/
# A venv in both bases: Debian's python3 is "externally managed" (PEP 668); python:3.11-slim's is not,
# but one layout for both keeps PATH and the COPY below the same.
RUN set -eu; \
    python3 -c 'import sys; assert sys.version_info[:2] == (3, 11), sys.version'; \
    python3 -m venv /opt/cp; \
    if ls /wheels/*.whl >/dev/null 2>&1; then \
        ls /wheels/*.whl | grep -v '/cp_hybrid-' > /tmp/wheels.txt || true; \
        if [ -s /tmp/wheels.txt ]; then \
            /opt/cp/bin/pip install --no-index --find-links /wheels $(cat /tmp/wheels.txt); \
        fi; \
        if ls /wheels/cp_hybrid-*.whl >/dev/null 2>&1; then \
            /opt/cp/bin/pip install --no-index --find-links /wheels /wheels/cp_hybrid-*.whl; \
        fi; \
    fi; \
    rm -rf /wheels /tmp/wheels.txt; \
    find /opt/cp -name '__pycache__' -prune -exec rm -rf {} +

# ---- stage 2: the runtime image ----
FROM ${BASE_IMAGE}
ARG PROJECT_WHEEL=deploy/no-wheelhouse
LABEL org.opencontainers.image.title="cp-hybrid" \
      org.opencontainers.image.description="V2X Collective Perception hybrid-testing middleware (Zenoh)" \
      org.opencontainers.image.licenses="Apache-2.0"
ENV PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1 \
    PYTHONUNBUFFERED=1 MPLBACKEND=Agg LANG=C.UTF-8
# libsumo and the sumo binary need libX11/libXext/libXrender/libGL/libatomic even headless;
# iproute2 gives `tc` for netem (cap_add NET_ADMIN). The debootstrapped base already has them,
# so apt-get only runs where something is missing (python:3.11-slim).
RUN set -eu; missing=""; \
    for lib in libX11.so.6 libXext.so.6 libXrender.so.1 libGL.so.1 libatomic.so.1; do \
        ldconfig -p | grep -q "$lib" || missing="$missing $lib"; \
    done; \
    command -v tc >/dev/null 2>&1 || missing="$missing tc"; \
    if [ -n "$missing" ]; then \
        echo "installing system libraries (missing:$missing)"; \
        apt-get update; \
        DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
            libx11-6 libxext6 libxrender1 libgl1 libatomic1 iproute2 ca-certificates; \
        rm -rf /var/lib/apt/lists/*; \
    fi
COPY --from=deps /opt/cp /opt/cp
ENV PATH=/opt/cp/bin:$PATH VIRTUAL_ENV=/opt/cp
# The project itself: from PROJECT_WHEEL when given, already in the venv when the wheelhouse
# held it, else built from these sources with dependencies from PyPI.
COPY ${PROJECT_WHEEL}/ /tmp/project-wheel/
COPY pyproject.toml README.md /tmp/src/
COPY cp_schemas /tmp/src/cp_schemas
COPY cp_agent /tmp/src/cp_agent
COPY cp_fusion_server /tmp/src/cp_fusion_server
COPY sim_bridge /tmp/src/sim_bridge
RUN set -eu; \
    if ls /tmp/project-wheel/cp_hybrid-*.whl >/dev/null 2>&1; then \
        pip install --no-index --no-deps --force-reinstall /tmp/project-wheel/cp_hybrid-*.whl; \
    elif pip show -q cp-hybrid >/dev/null 2>&1; then \
        echo "cp-hybrid already installed from the wheelhouse"; \
    else \
        pip install /tmp/src; \
    fi; \
    rm -rf /tmp/project-wheel /tmp/src; \
    mkdir -p /data; \
    python -c "import cp_schemas, cp_agent, cp_fusion_server, sim_bridge"
# Scenario files (SUMO network, routes, buildings) are not Python package data: ship them beside
# the venv; relative paths such as scenarios/roundabout resolve from the working directory.
COPY scenarios /opt/cp-hybrid/scenarios
ENV CP_SCENARIOS_DIR=/opt/cp-hybrid/scenarios
WORKDIR /opt/cp-hybrid
VOLUME ["/data"]
EXPOSE 7447
CMD ["cp-router", "--listen", "tcp/0.0.0.0:7447"]
