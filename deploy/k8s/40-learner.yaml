# The learner (`sag learner`): checkpoints on its own volume (/data/runs/<run_id>/checkpoints).
# For a GPU set SAG_LEARNER_DEVICE=cuda and add `resources.limits: {nvidia.com/gpu: 1}` (docs/deploy.md).
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: learner
  namespace: sag
  labels: {app.kubernetes.io/name: learner, app.kubernetes.io/part-of: sag}
spec:
  serviceName: learner
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: learner}
  template:
    metadata:
      labels: {app.kubernetes.io/name: learner, app.kubernetes.io/part-of: sag}
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 10001, runAsGroup: 10001, fsGroup: 10001}
      terminationGracePeriodSeconds: 60
      containers:
        - name: learner
          image: sag:latest
          args: ["learner"]
          envFrom:
            - configMapRef: {name: sag-env}
          env:
            - {name: SAG_METRICS_PORT, value: "9102"}
            - {name: SAG_LEARNER_DEVICE, value: cpu}
            - {name: SAG_BUS_USER, value: learner}
            - name: SAG_BUS_PASSWORD
              valueFrom: {secretKeyRef: {name: sag-secrets, key: zenoh-learner-password}}
            - name: SAG_REDIS_PASSWORD
              valueFrom: {secretKeyRef: {name: sag-secrets, key: redis-password}}
          ports:
            - {name: metrics, containerPort: 9102}
          readinessProbe:
            httpGet: {path: /metrics, port: metrics}
            periodSeconds: 10
          resources:
            requests: {cpu: "4", memory: 8Gi}
          volumeMounts:
            - {name: data, mountPath: /data}
  volumeClaimTemplates:
    - metadata: {name: data}
      spec:
        accessModes: [ReadWriteOnce]
        resources: {requests: {storage: 20Gi}}
---
apiVersion: v1
kind: Service
metadata:
  name: learner
  namespace: sag
  labels: {app.kubernetes.io/name: learner, app.kubernetes.io/part-of: sag}
spec:
  clusterIP: None
  selector: {app.kubernetes.io/name: learner}
  ports:
    - {name: metrics, port: 9102, targetPort: metrics}
