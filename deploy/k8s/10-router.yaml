# The Zenoh router (`sag router`) with user/password authentication and the ACL of deploy/zenoh/acl.json5.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: router
  namespace: sag
  labels: {app.kubernetes.io/name: router, app.kubernetes.io/part-of: sag}
spec:
  replicas: 1
  strategy: {type: Recreate}
  selector:
    matchLabels: {app.kubernetes.io/name: router}
  template:
    metadata:
      labels: {app.kubernetes.io/name: router, app.kubernetes.io/part-of: sag}
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 10001, runAsGroup: 10001, fsGroup: 10001}
      containers:
        - name: router
          image: sag:latest
          args: ["router", "--auth-file", "/etc/sag/zenoh-users/users.txt", "--acl-file", "/etc/sag/zenoh/acl.json5"]
          env:
            - {name: SAG_RUN_RUN_ID, value: demo}
            - {name: SAG_BUS_LISTEN, value: "[tcp/0.0.0.0:7447]"}
            - {name: SAG_METRICS_HOST, value: 0.0.0.0}
            - {name: SAG_METRICS_PORT, value: "9100"}
          ports:
            - {name: zenoh, containerPort: 7447}
            - {name: metrics, containerPort: 9100}
          readinessProbe:
            tcpSocket: {port: zenoh}
            periodSeconds: 5
          livenessProbe:
            httpGet: {path: /metrics, port: metrics}
            periodSeconds: 15
          resources:
            requests: {cpu: "1", memory: 512Mi}
          volumeMounts:
            - {name: acl, mountPath: /etc/sag/zenoh, readOnly: true}
            - {name: users, mountPath: /etc/sag/zenoh-users, readOnly: true}
      volumes:
        - name: acl
          configMap: {name: sag-zenoh-acl}
        - name: users
          secret:
            secretName: sag-secrets
            items: [{key: zenoh-users, path: users.txt}]
---
apiVersion: v1
kind: Service
metadata:
  name: router
  namespace: sag
  labels: {app.kubernetes.io/name: router, app.kubernetes.io/part-of: sag}
spec:
  selector: {app.kubernetes.io/name: router}
  ports:
    - {name: zenoh, port: 7447, targetPort: zenoh}
    - {name: metrics, port: 9100, targetPort: metrics}
