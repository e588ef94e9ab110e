global:
  scrape_interval: 5s
scrape_configs:
  # Every replica, found through the compose network's DNS (one A record each).
  - job_name: hybridpf
    dns_sd_configs:
      - names: [hybridpf]
        type: A
        port: 8080
        refresh_interval: 10s
    metrics_path: /metrics
