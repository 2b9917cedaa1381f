# syntax=docker/dockerfile:1.7
# One image for every SaG role: `docker run IMAGE router|replay|learner|actor|labeler ...`
# (ENTRYPOINT is the `sag` command line; the compose services only pass the role's command).
#
#   docker build -f deploy/Dockerfile -t sag:latest .
#
# Dependencies are the exact pins of pyproject.toml ([project].dependencies). torch==2.14.1
# from PyPI is a CUDA build, so the same image runs the learner/labeler on a GPU
# (docker-compose.gpu.yml) and on CPU.

# ------------------------------------------------------------------ build stage
FROM python:3.11-slim AS build

ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PYTHONDONTWRITEBYTECODE=1
# compilers for any pinned dependency without a wheel for this platform (pybullet, pycocotools)
RUN apt-get update \
 && apt-get install -y --no-install-recommends build-essential \
 && rm -rf /var/lib/apt/lists/*

RUN python -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH

WORKDIR /src
# 1) the pinned dependencies alone, so that editing the code does not reinstall torch
COPY pyproject.toml ./
RUN python - <<'PY' > /tmp/requirements.txt
import tomllib
deps = tomllib.load(open("pyproject.toml", "rb"))["project"]["dependencies"]
bad = [d for d in deps if "==" not in d]
assert not bad, f"unpinned dependencies in pyproject.toml: {bad}"
print("\n".join(deps))
PY
RUN pip install --upgrade pip setuptools wheel \
 && pip install -r /tmp/requirements.txt

# 2) the project itself (no dependency resolution: everything is pinned above)
COPY . .
RUN pip install --no-deps . \
 && python -c "import sag.cli, sag.router; print('sag installed')"

# ------------------------------------------------------------------ runtime stage
FROM python:3.11-slim

LABEL org.opencontainers.image.title="sag" \
      org.opencontainers.image.description="Singulation-and-Grasping actor-learner roles (router, replay, learner, actor, labeler)" \
      org.opencontainers.image.licenses="Apache-2.0"

# libgomp1: OpenMP for opencv/scikit-image; tini-like signal handling comes from `init: true`
# in compose or the kubelet, so the roles get SIGTERM and write their final checkpoints.
RUN apt-get update \
 && apt-get install -y --no-install-recommends libgomp1 \
 && rm -rf /var/lib/apt/lists/*

COPY --from=build /opt/venv /opt/venv

# non-root user; /data holds runs/ (checkpoints, replay checkpoints, COCO labels, logs)
RUN groupadd --system --gid 10001 sag \
 && useradd --system --uid 10001 --gid sag --home-dir /home/sag --create-home --shell /usr/sbin/nologin sag \
 && mkdir -p /data/runs \
 && chown -R sag:sag /data

ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    SAG_RUN_RUNS_DIR=/data/runs \
    SAG_METRICS_HOST=0.0.0.0

USER sag:sag
WORKDIR /data
VOLUME ["/data"]
# Zenoh router, then the metrics ports (router 9100, replay 9101, learner 9102, labeler 9103, actor 9110+i)
EXPOSE 7447 9100 9101 9102 9103 9110

ENTRYPOINT ["sag"]
CMD ["--help"]
