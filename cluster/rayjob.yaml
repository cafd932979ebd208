# KubeRay RayJob: a Ray cluster on Kubernetes that runs one ReplayIRL training and goes away.
# `kubectl apply -f cluster/rayjob.yaml` (KubeRay operator >= 1.1). The image must hold this
# project (for example built FROM rayproject/ray:2.61.0-py311 with
# `pip install -c constraints.txt -e .` in /app); runs land in the volume mounted at /app/runs.
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: distributed-irl-replayirl
spec:
  entrypoint: distributed-irl train --mode cluster --config configs/replayirl.yaml train.runs_dir=/app/runs
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 600
  runtimeEnvYAML: |
    working_dir: /app
    excludes: [".venv", "data/cache", "runs", "reports", "reproduce", "sweeps", ".git"]
  rayClusterSpec:
    rayVersion: "2.61.0"
    headGroupSpec:
      rayStartParams:
        dashboard-host: "0.0.0.0"
      template:
        spec:
          containers:
            - name: ray-head
              image: ghcr.io/your-org/distributed-irl:latest
              resources:
                requests: {cpu: "4", memory: 8Gi}
                limits: {cpu: "4", memory: 8Gi}
              volumeMounts:
                - {name: runs, mountPath: /app/runs}
          volumes:
            - name: runs
              persistentVolumeClaim: {claimName: distributed-irl-runs}
    workerGroupSpecs:
      - groupName: rollout
        replicas: 2
        minReplicas: 1
        maxReplicas: 4
        rayStartParams: {}
        template:
          spec:
            containers:
              - name: ray-worker
                image: ghcr.io/your-org/distributed-irl:latest
                resources:
                  requests: {cpu: "4", memory: 4Gi}
                  limits: {cpu: "4", memory: 4Gi}
