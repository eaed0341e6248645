# cp-hybrid: one image, every entry point (cp-router, cp-sim, cp-agent, cp-fusion, cp-record, ...).
#
# Normal machine (a registry is reachable), from the repository root:
#     docker build -f deploy/Dockerfile -t cp-hybrid .          # or: cd deploy && docker compose build
# No registry: a base image made by deploy/build-base, and the dependency wheels from the host,
# either served over HTTP (what deploy/harness does; nothing of the wheelhouse lands in a layer):
#     docker build --network host -f deploy/Dockerfile --build-arg BASE_IMAGE=cp-hybrid-base:<hash> \
#         --build-arg WHEELHOUSE_URL=http://127.0.0.1:PORT/wheelhouse/ --build-arg WHEELHOUSE_ID=<hash> \
#         --build-arg PROJECT_WHEEL=<dir with cp_hybrid-*.whl> CONTEXT
# or as a directory inside the build context (simplest; the wheels stay in one image layer):
#         --build-arg WHEELHOUSE=deploy/.cache/wheelhouse --build-arg PROJECT_WHEEL=deploy/.cache/project-wheel
# With none of them, the dependencies and the project come from PyPI. Works with the classic
# builder and with BuildKit (no RUN --mount, no syntax directive to fetch).
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

LABEL org.opencontainers.image.title="cp-hybrid" \
      org.opencontainers.image.description="V2X Collective Perception hybrid-testing middleware (Zenoh)" \
      org.opencontainers.image.licenses="Apache-2.0"
ENV PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1 \
    PYTHONUNBUFFERED=1 PYTHONDONTWRITEBYTECODE=1 MPLBACKEND=Agg LANG=C.UTF-8
SHELL ["/bin/sh", "-eu", "-c"]

# libsumo and the sumo binary need libX11/libXext/libXrender/libGL/libatomic even headless;
# iproute2 gives `tc` for netem (cap_add NET_ADMIN). The debootstrapped base already has them,
# so apt-get only runs where something is missing (python:3.11-slim).
RUN missing=""; \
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

# A venv in both bases: Debian's python3 is "externally managed" (PEP 668); python:3.11-slim's
# is not, but one layout keeps PATH the same everywhere.
RUN python3 -c 'import sys; assert sys.version_info[:2] == (3, 11), sys.version'; \
    python3 -m venv /opt/cp
ENV PATH=/opt/cp/bin:$PATH VIRTUAL_ENV=/opt/cp

# Runtime metadata early: every step after the dependency layer is redone on a source change.
WORKDIR /opt/cp-hybrid
RUN mkdir -p /data
VOLUME ["/data"]
EXPOSE 7447
CMD ["cp-router", "--listen", "tcp/0.0.0.0:7447"]

# Dependencies first (their own layer: a source change does not reinstall them), read from
# pyproject.toml's [project].dependencies.
# Build args are declared where they are used: a RUN's cache key holds every ARG declared above it.
# WHEELHOUSE: a directory of wheels in the context; or WHEELHOUSE_URL: a find-links URL, plus
# WHEELHOUSE_ID, which changes with its contents, so the layer cache is not fooled by a URL
# that stays the same.
ARG WHEELHOUSE=deploy/no-wheelhouse
ARG WHEELHOUSE_URL=
ARG WHEELHOUSE_ID=
COPY pyproject.toml /tmp/deps/pyproject.toml
COPY ${WHEELHOUSE}/ /tmp/wheels/
RUN python -c 'import tomllib; d = tomllib.load(open("/tmp/deps/pyproject.toml", "rb")); \
print("\n".join(d["project"]["dependencies"]))' > /tmp/deps/requirements.txt; \
    if [ -n "$WHEELHOUSE_URL" ]; then \
        echo "dependencies from $WHEELHOUSE_URL (${WHEELHOUSE_ID:-no id})"; \
        pip install --no-index --find-links "$WHEELHOUSE_URL" -r /tmp/deps/requirements.txt; \
    elif ls /tmp/wheels/*.whl >/dev/null 2>&1; then \
        echo "dependencies from the wheelhouse in the build context"; \
        pip install --no-index --find-links /tmp/wheels -r /tmp/deps/requirements.txt; \
        mkdir -p /tmp/cp-wheel; mv /tmp/wheels/cp_hybrid-*.whl /tmp/cp-wheel/ 2>/dev/null || true; \
    else \
        echo "dependencies from PyPI"; \
        pip install -r /tmp/deps/requirements.txt; \
    fi; \
    rm -rf /tmp/wheels /tmp/deps; \
    # libsumo and eclipse-sumo each vendor the same 111 shared libraries (230 MB): hard-link
    # the identical ones, so the layer holds them once.
    sp="$(python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"; \
    if [ -d "$sp/libsumo.libs" ] && [ -d "$sp/eclipse_sumo.libs" ]; then \
        for f in "$sp"/libsumo.libs/*; do \
            g="$sp/eclipse_sumo.libs/${f##*/}"; \
            if [ -f "$g" ] && cmp -s "$f" "$g"; then ln -f "$g" "$f"; fi; \
        done; \
    fi

# Scenario files (SUMO network, routes, buildings) are not Python package data: ship them beside
# the venv; relative paths such as scenarios/roundabout resolve from the working directory.
ENV CP_SCENARIOS_DIR=/opt/cp-hybrid/scenarios
COPY scenarios /opt/cp-hybrid/scenarios

# The project itself: from PROJECT_WHEEL (or a cp_hybrid wheel in the context's wheelhouse),
# else built from these sources (deploy/harness passes empty source folders and the wheel).
COPY pyproject.toml README.md /tmp/src/
COPY cp_schemas /tmp/src/cp_schemas
COPY cp_agent /tmp/src/cp_agent
COPY cp_fusion_server /tmp/src/cp_fusion_server
COPY sim_bridge /tmp/src/sim_bridge
ARG PROJECT_WHEEL=deploy/no-wheelhouse
COPY ${PROJECT_WHEEL}/ /tmp/project-wheel/
RUN whl="$(ls /tmp/project-wheel/cp_hybrid-*.whl /tmp/cp-wheel/cp_hybrid-*.whl 2>/dev/null | head -n1 || true)"; \
    if [ -n "$whl" ]; then \
        pip install --no-index --no-deps "$whl"; \
    else \
        pip install --no-deps /tmp/src; \
    fi; \
    pip check; \
    rm -rf /tmp/project-wheel /tmp/cp-wheel /tmp/src; \
    python -c "import cp_schemas, cp_agent, cp_fusion_server, sim_bridge"
