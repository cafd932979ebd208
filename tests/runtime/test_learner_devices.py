"""Learners on GPUs in the runtimes: the placement's GPU requests (on a Ray whose GPUs are declared, so that it
runs without one), the refusals before anything starts (CUDA where there is none, in every mode; GPUs a cluster
lacks), a run resumed on other devices, and, marked `gpu` where CUDA is present, real trainings on a GPU."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import pytest
import torch

from distributed_irl.cli import main
from distributed_irl.config import ConfigError
from distributed_irl.runs import MetricsLogger, create_run_dir, latest_checkpoint, load_checkpoint, read_metrics
from distributed_irl.runtime.serial import SerialTrainer, train_serial

REPO = Path(__file__).resolve().parents[2]
CUDA = torch.cuda.is_available()
no_cuda = pytest.mark.skipif(CUDA, reason="checks the refusal where torch sees no GPU")
SCHEDULE = ("train.log_every=50", "train.checkpoint_every=100", "train.iterations=200")
NO_GPU = "this torch (" if torch.version.cuda is None else "torch sees no GPU"


def gpu(test: Any) -> Any:
    """Marked `gpu` (`make test` leaves these out, scripts/gpu_check.sh runs them), and skipped without CUDA."""
    return pytest.mark.gpu(pytest.mark.skipif(not CUDA, reason="needs a CUDA device")(test))


def _cli(args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "distributed_irl.cli", *args], cwd=cwd, capture_output=True, text=True, timeout=300
    )


# --------------------------------------------------------------------------- refused before anything starts


@no_cuda
@pytest.mark.parametrize("mode", ["serial", "local"])
@pytest.mark.parametrize("key", ["sac.device", "irl.device"])
def test_cuda_where_there_is_none_is_one_line_and_nothing_starts(
    tiny_cfg: Any, tmp_path: Path, mode: str, key: str
) -> None:
    """No run directory, no Ray (its start-up lines would show on stderr), one line naming the key."""
    overrides = tiny_cfg.overrides("train.name=gpu", f"{key}=cuda")
    result = _cli(["train", "--mode", mode, "--config", "configs/quickstart.yaml", *overrides], REPO)
    assert result.returncode == 2
    (line,) = result.stderr.splitlines()
    assert line.startswith(f"distributed-irl: error: {key}: cuda asked for, but ") and NO_GPU in line
    assert not (tmp_path / "gpu").exists()


@no_cuda
def test_bench_learner_on_a_gpu_where_there_is_none_is_one_line(tmp_path: Path) -> None:
    result = _cli(["bench", "learner", "--device", "cuda"], tmp_path)
    assert result.returncode == 2
    (line,) = result.stderr.splitlines()
    assert line.startswith("distributed-irl: error: --device: cuda asked for, but ") and NO_GPU in line


@pytest.mark.ray
def test_a_cluster_without_gpus_refuses_cuda_learners_before_any_actor_starts(ray_local: Any, tiny_cfg: Any) -> None:
    """Cluster mode on a Ray without GPUs (the session's): the learners' GPU requests are refused in one line
    naming the keys before any actor starts (the cluster's CPUs stay free, nothing is placed); cuda:N is refused,
    Ray picks a learner's GPU; auto stays on the CPU."""
    from distributed_irl.runtime.driver import train_ray
    from distributed_irl.runtime.placement import learner_gpus

    if ray_local.cluster_resources().get("GPU"):
        pytest.skip("this Ray has GPUs")
    free = ray_local.available_resources().get("CPU")
    cfg = tiny_cfg(*SCHEDULE, "train.name=cluster", "sac.device=cuda", "irl.device=cuda")
    with pytest.raises(ConfigError) as caught:
        train_ray(cfg, mode="cluster", progress=False)
    assert str(caught.value) == (
        "sac.device=cuda, irl.device=cuda: 1 GPU asked of Ray (runtime.sac_gpus=0.5, runtime.reward_gpus=0.5), "
        "and this Ray cluster has none"
    )
    assert ray_local.available_resources().get("CPU") == free
    assert not (Path(cfg.train.runs_dir) / "cluster" / "events.jsonl").exists()
    with pytest.raises(ConfigError, match=r"^irl.device: cuda:1: in a Ray run Ray picks the learner's GPU"):
        learner_gpus(tiny_cfg("irl.device=cuda:1"))
    assert learner_gpus(tiny_cfg("sac.device=auto", "irl.device=auto")) == {"sac": 0.0, "reward": 0.0}
    assert learner_gpus(tiny_cfg("train.algo=sac_handcrafted", "irl.device=cuda")) == {"sac": 0.0}


# A Ray that declares GPUs it does not have (Ray schedules logical resources): what the placement asks of it and
# what an actor given a share sees. In its own process, beside the session's Ray.
PLACEMENT = """
import json, os, sys
import ray
from ray.util.placement_group import placement_group
from ray.util.scheduling_strategies import PlacementGroupSchedulingStrategy
from distributed_irl.config import ConfigError, load_config
from distributed_irl.runtime.placement import _bundle_placements, actor_bundles, learner_gpus, start_actor
from distributed_irl.runtime.ray_actors import _on_given_device

ray.init(address="local", num_cpus=4, num_gpus=1, include_dashboard=False, _node_ip_address="127.0.0.1",
         log_to_driver=False)
cfg = lambda *o: load_config("configs/quickstart.yaml", list(o))
out = {"cuda": learner_gpus(cfg("sac.device=cuda", "irl.device=cuda")),
       "auto": learner_gpus(cfg("sac.device=auto", "irl.device=auto", "runtime.sac_gpus=1")),
       "options": [{k: v for k, v in o.items() if k == "num_gpus"} for o in _bundle_placements(cfg("sac.device=cuda"))],
       "bundles": actor_bundles(cfg("sac.device=cuda", "irl.device=cuda", "runtime.reward_gpus=0.25"))}
try:
    learner_gpus(cfg("sac.device=cuda", "irl.device=cuda", "runtime.sac_gpus=1", "runtime.reward_gpus=1"))
except ConfigError as exc:
    out["too_many"] = str(exc)

class Probe:
    def seen(self, device):
        c = _on_given_device(cfg(f"sac.device={device}"), "sac")
        ids = ray.get_runtime_context().get_accelerator_ids()["GPU"]
        return c.sac.device, os.environ.get("CUDA_VISIBLE_DEVICES"), ids

given = start_actor(Probe, {"num_cpus": 0, "num_gpus": 0.5})
none = start_actor(Probe, {"num_cpus": 0})
out["given"] = ray.get(given.seen.remote("auto"))
out["none"] = ray.get(none.seen.remote("auto"))[0::2]
out["explicit"] = ray.get(none.seen.remote("cuda"))[0]
for probe in (given, none):
    ray.kill(probe)  # their GPU share back, for the group's

# Inside a placement group (a Tune actors trial): the driver's bundle, then the actors' with the learners' GPUs.
trial_cfg = cfg("sac.device=cuda", "irl.device=cuda")
group = placement_group([{"CPU": 0.5}, *actor_bundles(trial_cfg)])
ray.get(group.ready())
in_group = PlacementGroupSchedulingStrategy(group, placement_group_bundle_index=0)
placed = ray.remote(lambda: [o.get("num_gpus", 0) for o in _bundle_placements(trial_cfg)])
out["in_group"] = ray.get(placed.options(num_cpus=0.5, scheduling_strategy=in_group).remote())
print(json.dumps(out))
ray.shutdown()
"""


@pytest.mark.ray
@pytest.mark.slow
def test_the_placement_asks_for_gpu_shares_and_an_actor_given_one_uses_it() -> None:
    scratch = tempfile.mkdtemp(prefix="gpus-")  # Ray's session: a short path, its sockets' limit is 108 bytes
    try:
        env = {**os.environ, "TMPDIR": scratch}
        result = subprocess.run(
            [sys.executable, "-c", PLACEMENT], cwd=REPO, env=env, capture_output=True, text=True, timeout=300
        )
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    assert result.returncode == 0, result.stderr[-3000:]
    out = json.loads(result.stdout.splitlines()[-1])
    assert out["cuda"] == {"sac": 0.5, "reward": 0.5}  # two halves: both learners on the one GPU
    assert out["auto"] == {"sac": 1.0, "reward": 0.0}  # auto: the SAC learner takes the GPU, none is left over
    assert out["options"] == [{}, {"num_gpus": 0.5}, {}]  # the worker, the SAC learner, the CPU reward learner
    assert out["bundles"] == [{"CPU": 0.5}, {"CPU": 1.0, "GPU": 0.5}, {"CPU": 0.5, "GPU": 0.25}]
    assert out["too_many"] == (
        "sac.device=cuda, irl.device=cuda: 2 GPU asked of Ray (runtime.sac_gpus=1, runtime.reward_gpus=1), "
        "and this Ray cluster has 1; lower the shares (fractions share a GPU)"
    )
    assert out["given"] == ["cuda", "0", ["0"]]  # Ray's share, as CUDA_VISIBLE_DEVICES sets it
    assert out["none"] == ["cpu", []]
    assert out["explicit"] == "cuda"  # never rewritten: the placement asked for its share
    assert out["in_group"] == [0, 0.5, 0.5]


# --------------------------------------------------------------------------- resumed on other devices


def _interrupted_run(tiny_cfg: Any, name: str, *devices: str) -> Path:
    """A run stopped at iteration 150 with its checkpoint at 100, its config.yaml naming `devices`, trained on the
    CPU (as a GPU run's checkpoint is: its learners save CPU copies)."""
    cfg = tiny_cfg(*SCHEDULE, f"train.name={name}")
    run_dir = create_run_dir(tiny_cfg(*SCHEDULE, f"train.name={name}", *devices))
    trainer, logger = SerialTrainer(cfg, run_dir, progress=False), MetricsLogger(run_dir)
    for _ in range(150):
        trainer.iterate()
        if trainer.iteration % cfg.train.log_every == 0:
            logger.log(trainer.summary())
        if trainer.iteration == 100:
            trainer.checkpoint()
    logger.close()
    return run_dir


@no_cuda
def test_a_gpu_run_resumes_on_a_cpu_only_host_with_the_devices_overridden(
    tiny_cfg: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A run configured for GPUs: resumed as it is, it is refused in one line and nothing is written; with
    `sac.device=cpu irl.device=cpu` it continues to its budget on the CPU, and its config.yaml keeps the GPUs; other
    overrides stay refused."""
    run_dir = _interrupted_run(tiny_cfg, "gpu-run", "sac.device=cuda", "irl.device=cuda")
    files = {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()}
    assert main(["train", "--mode", "serial", "--resume", str(run_dir)]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("distributed-irl: error: sac.device: cuda asked for, but ")
    assert main(["train", "--mode", "serial", "--resume", str(run_dir), "train.iterations=5"]) == 2
    assert capsys.readouterr().err.splitlines() == [
        "distributed-irl: error: --resume continues a run with its own config.yaml; drop --config and overrides "
        "(only sac.device, irl.device may change, to resume on other hardware)"
    ]
    assert main(["train", "--mode", "serial", "--resume", str(run_dir), "sac.device=gpu"]) == 2
    assert "sac.device: must be auto, cpu, cuda or cuda:N" in capsys.readouterr().err
    assert {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()} == files

    resume = ["train", "--mode", "serial", "--resume", str(run_dir), "sac.device=cpu", "irl.device=auto", "--json"]
    assert main(resume) == 0
    assert json.loads(capsys.readouterr().out)["iteration"] == 200
    assert [m["iteration"] for m in read_metrics(run_dir)] == [50, 100, 150, 200]
    saved = (run_dir / "config.yaml").read_text()
    assert "device: cuda" in saved and "device: cpu" not in saved


# --------------------------------------------------------------------------- on a GPU


@gpu
@pytest.mark.slow
def test_a_serial_gpu_run_resumes_on_the_cpu(tiny_cfg: Any, tmp_path: Path) -> None:
    """Both learners on the GPU, stopped at 150 iterations (checkpoint at 100), resumed on the CPU to its budget."""
    cfg = tiny_cfg(*SCHEDULE, "train.name=on-gpu", "sac.device=cuda", "irl.device=cuda")
    run_dir = create_run_dir(cfg)
    trainer, logger = SerialTrainer(cfg, run_dir, progress=False), MetricsLogger(run_dir)
    assert trainer.sac.sac.device.type == "cuda" and trainer.reward is not None
    assert trainer.reward.model.device.type == "cuda"
    for _ in range(150):
        trainer.iterate()
        if trainer.iteration % cfg.train.log_every == 0:
            logger.log(trainer.summary())
        if trainer.iteration == 100:
            trainer.checkpoint()
    logger.close()
    state, _ = load_checkpoint(latest_checkpoint(run_dir))  # type: ignore[arg-type]
    assert state["sac"]["generator_device"] == "cuda"
    on_cpu = tiny_cfg(*SCHEDULE, "train.name=on-gpu", "sac.device=cpu", "irl.device=cpu")
    _, last = train_serial(on_cpu, resume=run_dir, progress=False)
    assert last["iteration"] == 200 and last["sac_updates"] > 0


@gpu
@pytest.mark.ray
@pytest.mark.slow
def test_a_local_run_trains_its_learners_on_the_gpu(tiny_cfg: Any, tmp_path: Path) -> None:
    """Local mode with both learners on CUDA (each asks Ray for half the GPU) reaches its budget, and its
    checkpoint holds CPU tensors."""
    overrides = tiny_cfg.overrides(*SCHEDULE, "train.name=local-gpu", "sac.device=cuda", "irl.device=cuda")
    result = _cli(["train", "--mode", "local", "--json", "--config", "configs/quickstart.yaml", *overrides], REPO)
    assert result.returncode == 0, result.stderr[-3000:]
    assert json.loads(result.stdout)["iteration"] == 200
    state, _ = load_checkpoint(latest_checkpoint(tmp_path / "local-gpu"))  # type: ignore[arg-type]
    assert state["sac"]["generator_device"] == "cuda"
    assert all(t.device.type == "cpu" for t in state["sac"]["policy"].values())
