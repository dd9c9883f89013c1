# Prometheus for tagrl (docs/deploy.md). Two ways in:
# - the Ray backend: every node's metrics agent, found through the service-discovery file that
#   Ray writes on the head node (`ray start --head`: /tmp/ray/prom_metrics_service_discovery.json,
#   a link to the current session's copy; another --temp-dir moves it);
# - the inline backend: `tagrl train --set run.metrics_port=8090` serves /metrics itself.
# Ray exports application metrics with the prefix ray_; the relabelling below takes it off
# tagrl's, so the Grafana dashboard (deploy/grafana/tagrl.json) queries tagrl_* either way.
global:
  scrape_interval: 15s
  evaluation_interval: 15s

scrape_configs:
  - job_name: ray
    file_sd_configs:
      - files:
          - /tmp/ray/prom_metrics_service_discovery.json
    metric_relabel_configs:
      - source_labels: [__name__]
        regex: "ray_(tagrl_.*)"
        target_label: __name__
        replacement: "$1"

  - job_name: tagrl-inline
    static_configs:
      - targets: ["127.0.0.1:8090"]
