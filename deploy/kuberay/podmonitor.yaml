# Prometheus Operator (kube-prometheus-stack) scraping every pod of the tagrl RayCluster and
# RayJob clusters on their `metrics` port, with the same renaming as
# deploy/prometheus/prometheus.yml (ray_tagrl_* -> tagrl_*) so deploy/grafana/tagrl.json works.
# The `release` label must match your Prometheus's podMonitorSelector.
apiVersion: monitoring.coreos.com/v1
kind: PodMonitor
metadata:
  name: tagrl-ray
  labels:
    release: prometheus
spec:
  jobLabel: ray
  namespaceSelector:
    any: true
  selector:
    matchLabels:
      ray.io/is-ray-node: "yes"
      app.kubernetes.io/name: tagrl
  podMetricsEndpoints:
    - port: metrics
      interval: 15s
      metricRelabelings:
        - sourceLabels: [__name__]
          regex: "ray_(tagrl_.*)"
          targetLabel: __name__
          replacement: "$1"
