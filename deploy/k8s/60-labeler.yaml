# Labeler workers (`sag labeler`): read frame pairs from the Redis stream's consumer group; scalable.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: labeler
  namespace: sag
  labels: {app.kubernetes.io/name: labeler, app.kubernetes.io/part-of: sag}
spec:
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: labeler}
  template:
    metadata:
      labels: {app.kubernetes.io/name: labeler, app.kubernetes.io/part-of: sag}
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 10001, runAsGroup: 10001, fsGroup: 10001}
      containers:
        - name: labeler
          image: sag:latest
          args: ["labeler"]
          envFrom:
            - configMapRef: {name: sag-env}
          env:
            - {name: SAG_METRICS_PORT, value: "9103"}
            - {name: SAG_BUS_USER, value: labeler}
            - name: SAG_BUS_PASSWORD
              valueFrom: {secretKeyRef: {name: sag-secrets, key: zenoh-labeler-password}}
            - name: SAG_REDIS_PASSWORD
              valueFrom: {secretKeyRef: {name: sag-secrets, key: redis-password}}
          ports:
            - {name: metrics, containerPort: 9103}
          readinessProbe:
            httpGet: {path: /metrics, port: metrics}
            periodSeconds: 10
          resources:
            requests: {cpu: "2", memory: 4Gi}
          volumeMounts:
            - {name: labels, mountPath: /data}
      volumes:
        # COCO labels: use a ReadWriteMany claim instead to keep them (docs/deploy.md)
        - name: labels
          emptyDir: {}
---
apiVersion: v1
kind: Service
metadata:
  name: labeler
  namespace: sag
  labels: {app.kubernetes.io/name: labeler, app.kubernetes.io/part-of: sag}
spec:
  clusterIP: None
  selector: {app.kubernetes.io/name: labeler}
  ports:
    - {name: metrics, port: 9103, targetPort: metrics}
