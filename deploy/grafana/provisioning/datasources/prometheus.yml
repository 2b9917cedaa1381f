# Grafana datasource provisioning: the compose Prometheus (uid referenced by dashboards/sag.json).
apiVersion: 1
datasources:
  - name: Prometheus
    uid: sag-prometheus
    type: prometheus
    access: proxy
    url: http://prometheus:9090
    isDefault: true
    editable: false
    jsonData:
      timeInterval: 15s
