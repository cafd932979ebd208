# The image a Ray cluster runs (cluster/rayjob.yaml, cluster/ray-cluster.yaml): the Ray project's own image of
# the Ray version constraints.txt pins, with this package installed from its wheel. From the repository's root:
#   make image IMAGE=ghcr.io/<you>/distributed-irl:0.1.0 && docker push ghcr.io/<you>/distributed-irl:0.1.0
# The build context is what .dockerignore lets through: the wheel's sources, constraints.txt, cluster/install.sh.
ARG RAY_IMAGE=rayproject/ray:2.61.0-py311
FROM ${RAY_IMAGE}

# torch first, from PyTorch's own index and not through constraints.txt (whose torch==2.13.0 either build then
# meets): the CPU build by default; for GPU nodes a CUDA build on Ray's GPU image, as docs/gpu.md installs it:
#   --build-arg RAY_IMAGE=rayproject/ray:2.61.0-py311-gpu --build-arg TORCH_INDEX=https://download.pytorch.org/whl/cu128
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
RUN python -m pip install --no-cache-dir --index-url "${TORCH_INDEX}" torch==2.13.0

# The package: the wheel test's install step (tests/test_wheel.py runs the same script).
COPY --chown=ray . /tmp/src
RUN sh /tmp/src/cluster/install.sh /tmp/src python && rm -rf /tmp/src

# Outside a clone the package reads its own configs and UCY files; caches go to ~/.cache/distributed-irl.
WORKDIR /home/ray
