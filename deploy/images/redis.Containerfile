# Redis for hosts without a registry (`make image` on podman): Debian bookworm's redis-server
# (7.0) on the same Debian base as the SaG image. docker-compose.yml uses it when
# REDIS_IMAGE=localhost/sag-redis:bookworm (make test-compose sets it); with a registry the
# upstream redis:7.2.5 stays the default. The compose command and healthcheck are the same for
# both: `redis-server --requirepass ... --appendonly yes` and `redis-cli ping` (REDISCLI_AUTH).
ARG BASE=localhost/sag-base:bookworm
FROM ${BASE}
ENV DEBIAN_FRONTEND=noninteractive
RUN apt-get update \
 && apt-get install -y --no-install-recommends redis-server \
 && rm -rf /var/lib/apt/lists/* \
 && mkdir -p /data && chown redis:redis /data
USER redis
# Debian links the system libjemalloc, which reads MALLOC_CONF: freed pages back to the OS at
# once, as `sag up` runs its redis-server (sag.launcher.REDIS_MALLOC_CONF, BENCHMARKS.md "soak")
ENV MALLOC_CONF=dirty_decay_ms:0,muzzy_decay_ms:0
WORKDIR /data
VOLUME ["/data"]
EXPOSE 6379
HEALTHCHECK --interval=10s --timeout=5s --retries=6 CMD ["sh", "-c", "redis-cli ping | grep -q PONG"]
CMD ["redis-server", "--protected-mode", "no"]
