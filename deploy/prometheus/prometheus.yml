# Prometheus for the compose cluster (docker-compose.yml mounts it at /etc/prometheus/prometheus.yml).
# Ports are sag/metrics.py's defaults: router 9100, replay 9101, learner 9102, labeler 9103,
# actor 9110 + index. Scaled services (actor, labeler) are found through Docker's DNS: the name of
# a service resolves to one A record per container, and every actor container serves on 9110
# (SAG_ACTOR_INDEX stays 0 in compose). Metric labels `role`/`instance` of sag_role_up are kept as
# they are; the target's address becomes `instance` (the scraped one is renamed exported_instance).
global:
  scrape_interval: 15s
  scrape_timeout: 10s
  evaluation_interval: 15s
  external_labels:
    cluster: sag-compose

scrape_configs:
  - job_name: router
    static_configs:
      - targets: ["router:9100"]

  - job_name: replay
    static_configs:
      - targets: ["replay:9101"]

  - job_name: learner
    static_configs:
      - targets: ["learner:9102"]

  - job_name: actor
    dns_sd_configs:
      - names: ["actor"]
        type: A
        port: 9110
        refresh_interval: 15s

  - job_name: labeler
    dns_sd_configs:
      - names: ["labeler"]
        type: A
        port: 9103
        refresh_interval: 15s

  - job_name: prometheus
    static_configs:
      - targets: ["localhost:9090"]
