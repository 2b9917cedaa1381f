# Scraping every role. With the Prometheus Operator: the ServiceMonitor. Without it: the ConfigMap
# holds a plain Prometheus configuration that discovers the pods of the sag namespace
# (tests/test_deploy.py runs `promtool check config` on it).
apiVersion: monitoring.coreos.com/v1
kind: ServiceMonitor
metadata:
  name: sag
  namespace: sag
  labels: {app.kubernetes.io/part-of: sag}
spec:
  selector:
    matchLabels: {app.kubernetes.io/part-of: sag}
  namespaceSelector:
    matchNames: [sag]
  endpoints:
    - port: metrics
      interval: 15s
      path: /metrics
---
apiVersion: v1
kind: ConfigMap
metadata:
  name: prometheus-config
  namespace: sag
  labels: {app.kubernetes.io/part-of: sag}
data:
  prometheus.yml: |
    global:
      scrape_interval: 15s
      evaluation_interval: 15s
    scrape_configs:
      - job_name: sag
        kubernetes_sd_configs:
          - role: pod
            namespaces:
              names: [sag]
        relabel_configs:
          # only the containers' ports named "metrics"
          - source_labels: [__meta_kubernetes_pod_container_port_name]
            regex: metrics
            action: keep
          - source_labels: [__meta_kubernetes_pod_label_app_kubernetes_io_name]
            target_label: job
          - source_labels: [__meta_kubernetes_pod_name]
            target_label: pod
