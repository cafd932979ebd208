# KubeRay RayJob: a Ray cluster on Kubernetes that runs one ReplayIRL training and goes away.
# `kubectl apply -f cluster/rayjob.yaml` (KubeRay operator >= 1.1). The image is cluster/Dockerfile's (Ray's
# image of the pinned Ray version with the package's wheel installed): build and push it first, with your
# registry in its name here and in the Makefile's IMAGE, `make image IMAGE=... && docker push ...`
# (cluster/README.md). The configs and the UCY data come with the package; runs land in the volume at
# /home/ray/runs. For GPU learners: build the GPU image (cluster/README.md), add a worker group that asks for
# `nvidia.com/gpu: 1` on it, and append `sac.device=cuda irl.device=cuda` to the entrypoint.
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: distributed-irl-replayirl
spec:
  entrypoint: distributed-irl train --mode cluster --config replayirl train.runs_dir=/home/ray/runs
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 600
  rayClusterSpec:
    rayVersion: "2.61.0"
    headGroupSpec:
      rayStartParams:
        dashboard-host: "0.0.0.0"
      template:
        spec:
          securityContext: {fsGroup: 100}  # the image's user `ray` (gid 100) writes the runs volume
          containers:
            - name: ray-head
              image: ghcr.io/your-org/distributed-irl:0.1.0
              resources:
                requests: {cpu: "4", memory: 8Gi}
                limits: {cpu: "4", memory: 8Gi}
              volumeMounts:
                - {name: runs, mountPath: /home/ray/runs}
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
                image: ghcr.io/your-org/distributed-irl:0.1.0
                resources:
                  requests: {cpu: "4", memory: 4Gi}
                  limits: {cpu: "4", memory: 4Gi}
