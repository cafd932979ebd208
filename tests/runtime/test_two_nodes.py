"""Cluster mode on a two-node Ray cluster on this machine: placement across nodes, and a node lost mid-run."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from distributed_irl.runs import read_metrics

pytestmark = [pytest.mark.ray, pytest.mark.slow]
REPO = Path(__file__).resolve().parents[2]

# Runs in its own process: it owns its Ray cluster (the session may have a local Ray of its own).
# The head holds the driver, the replay and the learners (1.5 + 1.25 CPUs fit only there); the second
# node's single CPU takes one of the two 0.5-CPU workers. Once both workers have written chunks the
# second node is removed: its worker dies, Ray restarts it on the head (0.5 CPUs left there), and the
# run goes on to its budget.
SCRIPT = """
import json, sys, threading, time
from pathlib import Path
import ray
from ray.cluster_utils import Cluster
from distributed_irl.config import load_config
from distributed_irl.runtime.driver import train_ray
from distributed_irl.runs import read_metrics

cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 4, "include_dashboard": False})
second = cluster.add_node(num_cpus=1)
cluster.wait_for_nodes()
ray.init(address=cluster.address, log_to_driver=False)
cfg = load_config(sys.argv[1], json.loads(sys.argv[2]))
run_dir = Path(cfg.train.runs_dir) / cfg.train.name
removed = {}

def remove_second_node_mid_run():
    while True:  # the test's own timeout bounds this
        try:
            lines = read_metrics(run_dir) if (run_dir / "metrics.jsonl").exists() else []
        except ValueError:  # a line being written
            lines = []
        if lines and lines[-1]["iteration"] >= 300:
            removed["iteration"] = lines[-1]["iteration"]
            cluster.remove_node(second)
            return
        time.sleep(0.2)

killer = threading.Thread(target=remove_second_node_mid_run, daemon=True)
killer.start()
_, last = train_ray(cfg, mode="cluster", progress=False)
killer.join(timeout=5)
print(json.dumps({"last": last, "removed": removed, "second": second.node_id[:8]}))
ray.shutdown()
cluster.shutdown()
"""


def test_cluster_mode_spreads_workers_and_survives_losing_a_node(tiny_cfg: Any, tmp_path: Path) -> None:
    overrides = tiny_cfg.overrides(
        "train.iterations=800",
        "train.warmup_steps=100",
        "train.log_every=50",
        "train.checkpoint_every=500",
        "env.max_steps=60",
        "train.name=two_nodes",
        "runtime.num_rollout_workers=2",
        "runtime.chunk_steps=16",
        "runtime.worker_cpus=0.5",
        "runtime.sac_cpus=1.5",
        "runtime.reward_cpus=1.25",
    )
    config = str(REPO / "configs" / "quickstart.yaml")
    done = subprocess.run(
        [sys.executable, "-c", SCRIPT, config, json.dumps(overrides)],
        capture_output=True,
        text=True,
        timeout=420,
        cwd=REPO,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert "iteration" in result["removed"], "the second node was not removed mid-run"
    run_dir = tmp_path / "two_nodes"
    events = [json.loads(line) for line in (run_dir / "events.jsonl").read_text().splitlines()]
    placed = next(e for e in events if e["event"] == "actors_placed")
    assert len(set(placed["workers"])) == 2 and result["second"] in placed["workers"]  # one worker per node
    assert placed["sac"] == placed["reward"] == placed["driver"] != result["second"]
    assert 300 <= result["removed"]["iteration"] < 800  # the node went mid-run
    assert any(e["event"] == "worker_restarted" for e in events)
    last = result["last"]
    assert last["iteration"] == 800 and last["env_steps"] == 800  # the exact budget
    assert last["sac_updates"] == 800 - 100 and last["reward_updates"] == (800 - 100) // 3
    assert read_metrics(run_dir)[-1]["iteration"] == 800
