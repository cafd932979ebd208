# Ray cluster launcher config for machines you already have (on-premise "local" provider), each with Docker.
# Every node runs cluster/Dockerfile's image (the package installed from its wheel, with the pinned Ray):
# build and push it first (`make image IMAGE=... && docker push ...`, cluster/README.md), with your registry
# in its name here. Start the cluster with `ray up cluster/ray-cluster.yaml`, then submit training as in
# cluster/README.md. For a cloud provider, replace `provider` and `available_node_types` with the provider's
# section; the docker and start commands stay the same.
cluster_name: distributed-irl

provider:
  type: local
  head_ip: 10.0.0.10          # replace with your head machine
  worker_ips: [10.0.0.11]     # replace with your worker machines

auth:
  ssh_user: ubuntu

min_workers: 1
max_workers: 1

docker:
  image: ghcr.io/your-org/distributed-irl:0.1.0
  container_name: distributed-irl
  pull_before_run: true
  # GPU nodes: the GPU image (cluster/README.md) as worker_image, and worker_run_options: ["--gpus all"].
  run_options: ["--ulimit nofile=65536:65536"]

head_start_ray_commands:
  - ray stop
  - ray start --head --port=6379 --dashboard-host=127.0.0.1 --autoscaling-config=~/ray_bootstrap_config.yaml
worker_start_ray_commands:
  - ray stop
  - ray start --address=$RAY_HEAD_IP:6379
