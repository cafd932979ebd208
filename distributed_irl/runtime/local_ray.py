"""Keeps a local-mode Ray off the network: set before `ray` is first imported (no ray import here).

Ray binds its gRPC servers to every interface unless `RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER` is 0, which
Ray reads when it is imported (in the driver and in every process it spawns); then it takes the node
to be 127.0.0.1 and binds there. Cluster mode must not set it: other nodes reach the driver's servers.
"""

from __future__ import annotations

import os
import sys

LOOPBACK_ONLY_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


def listen_on_loopback_only() -> bool:
    """Make the Ray this process starts listen on 127.0.0.1 only; False if Ray was already imported (too late)."""
    if "ray" in sys.modules:
        return False
    os.environ[LOOPBACK_ONLY_ENV] = "0"
    return True
