"""A training job submitted to a Ray head started inside the test (what `ray job submit` does)."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from distributed_irl.config import ExperimentConfig
from distributed_irl.runs import latest_checkpoint, read_metrics
from distributed_irl.runtime.bench.faults import process_session

pytestmark = [pytest.mark.ray, pytest.mark.slow]
REPO = Path(__file__).resolve().parents[2]
RAY = str(Path(sys.executable).parent / "ray")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _kill_session(session: int) -> None:
    """SIGKILL every process of one session: the head this test started and its job, no other Ray."""
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit() and process_session(int(proc.name)) == session:
            with contextlib.suppress(ProcessLookupError):
                os.kill(int(proc.name), signal.SIGKILL)


def test_job_submission_trains_on_a_cluster(experiment_cfg: ExperimentConfig, tmp_path: Path) -> None:
    from ray.job_submission import JobStatus, JobSubmissionClient

    port, dashboard = free_port(), free_port()
    head = [RAY, "start", "--head", "--node-ip-address=127.0.0.1", f"--port={port}", "--num-cpus=2"]
    head += [
        "--include-dashboard=true",
        "--dashboard-host=127.0.0.1",
        f"--dashboard-port={dashboard}",
        "--disable-usage-stats",
    ]
    # The agent that takes the job listens on a fixed default port, which another test's Ray may hold.
    head += [f"--{name}={free_port()}" for name in ("dashboard-agent-listen-port", "dashboard-agent-grpc-port")]
    # In a session of its own: the head's processes (and the job's) share it, and are stopped by it alone.
    starter = subprocess.Popen(
        head, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    _, err = starter.communicate(timeout=120)
    assert starter.returncode == 0, err[-2000:]
    try:
        client = JobSubmissionClient(f"http://127.0.0.1:{dashboard}")
        overrides = [
            "sac.hidden_sizes=[32,32]",
            "sac.batch_size=32",
            "irl.hidden_sizes=[16,16]",
            "irl.num_expert_episodes=2",
            "irl.num_agent_episodes=2",
            "env.max_steps=60",
            "train.warmup_steps=100",
            "train.iterations=400",
            "train.log_every=100",
            "runtime.worker_cpus=0.25",
            "runtime.reward_cpus=0.25",
            f"train.runs_dir={tmp_path}",
            "train.name=job",
            f"data.cache_dir={experiment_cfg.data.cache_dir}",
        ]
        entrypoint = (
            f"{sys.executable} -m distributed_irl.cli train --mode cluster --json --config configs/quickstart.yaml "
            + " ".join(f"'{o}'" for o in overrides)
        )
        runtime_env = {
            "working_dir": str(REPO),
            "excludes": [".venv", "data/cache", "runs", "reports", "reproduce", "sweeps", ".git"],
        }
        deadline = time.time() + 120
        while True:  # the head's dashboard agent takes a moment after `ray start` returns, more on a busy host
            try:
                job = client.submit_job(entrypoint=entrypoint, runtime_env=runtime_env)
                break
            except RuntimeError as exc:
                if "No available agent" not in str(exc) or time.time() > deadline:
                    raise
                time.sleep(1.0)
        deadline = time.time() + 300
        status = client.get_job_status(job)
        while status not in {JobStatus.SUCCEEDED, JobStatus.FAILED, JobStatus.STOPPED} and time.time() < deadline:
            time.sleep(2)
            status = client.get_job_status(job)
        logs = client.get_job_logs(job)
        assert status == JobStatus.SUCCEEDED, logs[-3000:]
        run_dir = tmp_path / "job"
        assert read_metrics(run_dir)[-1]["iteration"] == 400
        assert latest_checkpoint(run_dir) is not None
    finally:
        _kill_session(starter.pid)  # the session's id is its first process's
