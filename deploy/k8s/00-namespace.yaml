# The SaG cluster on Kubernetes. Apply in order: kubectl apply -f deploy/k8s/
# Secrets and the ACL are created from files first (docs/deploy.md, "Kubernetes"):
#   kubectl -n sag create secret generic sag-secrets --from-literal=redis-password=... \
#     --from-literal=zenoh-actor-password=... --from-literal=zenoh-learner-password=... \
#     --from-literal=zenoh-replay-password=... --from-literal=zenoh-labeler-password=... \
#     --from-file=zenoh-users=deploy/zenoh/users.txt
#   kubectl -n sag create configmap sag-zenoh-acl --from-file=acl.json5=deploy/zenoh/acl.json5
apiVersion: v1
kind: Namespace
metadata:
  name: sag
  labels:
    app.kubernetes.io/part-of: sag
---
# Settings every SaG role shares (SAG_<SECTION>_<FIELD>, sag/config.py).
apiVersion: v1
kind: ConfigMap
metadata:
  name: sag-env
  namespace: sag
  labels:
    app.kubernetes.io/part-of: sag
data:
  SAG_RUN_RUN_ID: demo
  SAG_RUN_RUNS_DIR: /data/runs
  SAG_RUN_LOG_LEVEL: INFO
  SAG_BUS_MODE: client
  SAG_BUS_CONNECT: "[tcp/router.sag.svc:7447]"
  SAG_REDIS_HOST: redis.sag.svc
  SAG_REDIS_PORT: "6379"
  SAG_METRICS_HOST: 0.0.0.0
  PYTHONUNBUFFERED: "1"
