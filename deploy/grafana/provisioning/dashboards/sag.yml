# Grafana dashboard provisioning: every JSON file under /etc/grafana/dashboards
# (docker-compose.yml mounts deploy/grafana/dashboards there).
apiVersion: 1
providers:
  - name: sag
    orgId: 1
    folder: SaG
    type: file
    disableDeletion: true
    allowUiUpdates: false
    updateIntervalSeconds: 30
    options:
      path: /etc/grafana/dashboards
      foldersFromFilesStructure: false
