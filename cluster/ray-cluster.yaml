# Ray cluster launcher config for machines you already have (on-premise "local" provider).
# Start it with `ray up cluster/ray-cluster.yaml`, then submit training as in cluster/README.md.
# For a cloud provider, replace `provider` and `available_node_types` with the provider's section;
# the setup and start commands stay the same.
cluster_name: distributed-irl

provider:
  type: local
  head_ip: 10.0.0.10          # replace with your head machine
  worker_ips: [10.0.0.11]     # replace with your worker machines

auth:
  ssh_user: ubuntu

min_workers: 1
max_workers: 1

# Every node gets the package from the synced project folder, with the pinned versions.
file_mounts:
  /home/ubuntu/distributed_irl: .
rsync_exclude: [".venv", "data/cache", "runs", "reports", ".git"]
setup_commands:
  - cd /home/ubuntu/distributed_irl && python3 -m pip install -c constraints.txt -e .

head_start_ray_commands:
  - ray stop
  - ray start --head --port=6379 --dashboard-host=127.0.0.1 --autoscaling-config=~/ray_bootstrap_config.yaml
worker_start_ray_commands:
  - ray stop
  - ray start --address=$RAY_HEAD_IP:6379
