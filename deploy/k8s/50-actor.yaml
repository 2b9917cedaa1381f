# PyBullet actors (`sag actor`): a Deployment; scale with `kubectl -n sag scale deploy/actor --replicas=N`.
# actor_id stays empty, so each pod names itself <pod name>-<pid>; every pod serves metrics on 9110.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: actor
  namespace: sag
  labels: {app.kubernetes.io/name: actor, app.kubernetes.io/part-of: sag}
spec:
  replicas: 8
  selector:
    matchLabels: {app.kubernetes.io/name: actor}
  template:
    metadata:
      labels: {app.kubernetes.io/name: actor, app.kubernetes.io/part-of: sag}
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 10001, runAsGroup: 10001, fsGroup: 10001}
      containers:
        - name: actor
          image: sag:latest
          args: ["actor"]
          envFrom:
            - configMapRef: {name: sag-env}
          env:
            - {name: SAG_METRICS_PORT, value: "9110"}
            - {name: SAG_ACTOR_ACTOR_ID, value: ""}
            - {name: SAG_BUS_USER, value: actor}
            - name: SAG_BUS_PASSWORD
              valueFrom: {secretKeyRef: {name: sag-secrets, key: zenoh-actor-password}}
            - name: SAG_REDIS_PASSWORD
              valueFrom: {secretKeyRef: {name: sag-secrets, key: redis-password}}
          ports:
            - {name: metrics, containerPort: 9110}
          readinessProbe:
            httpGet: {path: /metrics, port: metrics}
            periodSeconds: 10
          resources:
            requests: {cpu: "1", memory: 2Gi}
---
# Headless: one endpoint per actor pod, for the ServiceMonitor.
apiVersion: v1
kind: Service
metadata:
  name: actor
  namespace: sag
  labels: {app.kubernetes.io/name: actor, app.kubernetes.io/part-of: sag}
spec:
  clusterIP: None
  selector: {app.kubernetes.io/name: actor}
  ports:
    - {name: metrics, port: 9110, targetPort: metrics}
