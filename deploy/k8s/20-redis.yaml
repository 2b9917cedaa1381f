# Redis 7.2: the stream of frame pairs (actors -> labelers). Password from the sag-secrets Secret.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: redis
  namespace: sag
  labels: {app.kubernetes.io/name: redis, app.kubernetes.io/part-of: sag}
spec:
  serviceName: redis
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: redis}
  template:
    metadata:
      labels: {app.kubernetes.io/name: redis, app.kubernetes.io/part-of: sag}
    spec:
      containers:
        - name: redis
          image: redis:7.2.5
          args: ["redis-server", "--requirepass", "$(REDIS_PASSWORD)", "--appendonly", "yes", "--save", ""]
          env:
            - name: REDIS_PASSWORD
              valueFrom: {secretKeyRef: {name: sag-secrets, key: redis-password}}
            - name: REDISCLI_AUTH
              valueFrom: {secretKeyRef: {name: sag-secrets, key: redis-password}}
          ports:
            - {name: redis, containerPort: 6379}
          readinessProbe:
            exec: {command: ["sh", "-c", "redis-cli ping | grep -q PONG"]}
            periodSeconds: 5
          volumeMounts:
            - {name: data, mountPath: /data}
  volumeClaimTemplates:
    - metadata: {name: data}
      spec:
        accessModes: [ReadWriteOnce]
        resources: {requests: {storage: 5Gi}}
---
apiVersion: v1
kind: Service
metadata:
  name: redis
  namespace: sag
  labels: {app.kubernetes.io/name: redis, app.kubernetes.io/part-of: sag}
spec:
  selector: {app.kubernetes.io/name: redis}
  ports:
    - {name: redis, port: 6379, targetPort: redis}
