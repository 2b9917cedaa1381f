# Prioritized replay (`sag replay`): one instance, checkpoints on its own volume (/data/runs/<run_id>/replay).
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: replay
  namespace: sag
  labels: {app.kubernetes.io/name: replay, app.kubernetes.io/part-of: sag}
spec:
  serviceName: replay
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: replay}
  template:
    metadata:
      labels: {app.kubernetes.io/name: replay, app.kubernetes.io/part-of: sag}
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 10001, runAsGroup: 10001, fsGroup: 10001}
      terminationGracePeriodSeconds: 120
      containers:
        - name: replay
          image: sag:latest
          args: ["replay"]
          envFrom:
            - configMapRef: {name: sag-env}
          env:
            - {name: SAG_METRICS_PORT, value: "9101"}
            - {name: SAG_BUS_USER, value: replay}
            - name: SAG_BUS_PASSWORD
              valueFrom: {secretKeyRef: {name: sag-secrets, key: zenoh-replay-password}}
            - name: SAG_REDIS_PASSWORD
              valueFrom: {secretKeyRef: {name: sag-secrets, key: redis-password}}
          ports:
            - {name: metrics, containerPort: 9101}
          readinessProbe:
            httpGet: {path: /metrics, port: metrics}
            periodSeconds: 10
          resources:
            requests: {cpu: "2", memory: 8Gi}
          volumeMounts:
            - {name: data, mountPath: /data}
  volumeClaimTemplates:
    - metadata: {name: data}
      spec:
        accessModes: [ReadWriteOnce]
        resources: {requests: {storage: 50Gi}}
---
apiVersion: v1
kind: Service
metadata:
  name: replay
  namespace: sag
  labels: {app.kubernetes.io/name: replay, app.kubernetes.io/part-of: sag}
spec:
  clusterIP: None
  selector: {app.kubernetes.io/name: replay}
  ports:
    - {name: metrics, port: 9101, targetPort: metrics}
