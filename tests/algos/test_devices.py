"""The learners' devices: `sac.device` / `irl.device` resolved or refused in one line, states saved on the CPU and
loaded on any device, the compiled update against the eager one, and (marked `gpu`, where CUDA is present) the
SAC update, the reward updates and the batch copies on a GPU against the CPU's."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import torch

from distributed_irl.algos.device import check_devices, cpu_copy, resolve_device, to_device
from distributed_irl.algos.reward_model import RewardModel
from distributed_irl.algos.sac import SAC, to_tensor_batch
from distributed_irl.config import ConfigError, ExperimentConfig, IRLConfig, SACConfig, load_config
from distributed_irl.nets.policy import TanhGaussianPolicy
from distributed_irl.objectives import make_objective
from distributed_irl.types import EpisodeBatch, TransitionBatch

TINY = SACConfig(hidden_sizes=(32, 32), batch_size=64)
CUDA = torch.cuda.is_available()
no_cuda = pytest.mark.skipif(CUDA, reason="checks the refusal where torch sees no GPU")


def gpu(test: Any) -> Any:
    """Marked `gpu` (`make test` leaves these out, scripts/gpu_check.sh runs them), and skipped without CUDA."""
    return pytest.mark.gpu(pytest.mark.skipif(not CUDA, reason="needs a CUDA device")(test))


@pytest.fixture(autouse=True)
def _single_thread() -> Iterator[None]:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _batch(rng: np.random.Generator, size: int = 64, obs_dim: int = 10) -> TransitionBatch:
    zeros = np.zeros(size, np.int64)
    return TransitionBatch(
        obs=rng.standard_normal((size, obs_dim), dtype=np.float32),
        action=rng.uniform(-1, 1, (size, 2)).astype(np.float32),
        reward=rng.standard_normal(size, dtype=np.float32),
        next_obs=rng.standard_normal((size, obs_dim), dtype=np.float32),
        terminated=rng.random(size) < 0.2,
        truncated=np.zeros(size, bool),
        step=zeros,
        episode_id=zeros,
        policy_version=zeros,
        behaviour_log_prob=np.zeros(size, np.float32),
        collided=np.zeros(size, bool),
    )


def _tensors(tree: Any) -> list[torch.Tensor]:
    if isinstance(tree, torch.Tensor):
        return [tree]
    if isinstance(tree, dict):
        return [t for value in tree.values() for t in _tensors(value)]
    if isinstance(tree, (list, tuple)):
        return [t for value in tree for t in _tensors(value)]
    return []


# --------------------------------------------------------------------------- resolving and refusing


def test_cpu_and_auto_resolve_to_what_this_process_has() -> None:
    assert resolve_device("cpu", "sac.device") == torch.device("cpu")
    assert resolve_device("auto", "sac.device") == (torch.device("cuda", 0) if CUDA else torch.device("cpu"))
    check_devices(load_config(None, ["sac.device=auto", "irl.device=auto"]))


@no_cuda
@pytest.mark.parametrize(("key", "value"), [("sac.device", "cuda"), ("irl.device", "cuda:0")])
def test_cuda_where_torch_sees_none_is_one_line_naming_the_key(key: str, value: str) -> None:
    cfg = load_config(None, [f"{key}={value}"])
    with pytest.raises(ConfigError) as caught:
        check_devices(cfg)
    message = str(caught.value)
    assert message.startswith(f"{key}: {value} asked for, but ") and "\n" not in message
    assert ("CPU build" in message) == (torch.version.cuda is None)
    with pytest.raises(ConfigError, match=f"^{key}: "):  # building the learner refuses it too
        if key == "sac.device":
            SAC(10, 2, dataclasses.replace(TINY, device=value), seed=0)
        else:
            RewardModel(10, IRLConfig(device=value), seed=0)


@pytest.mark.parametrize("value", ["gpu", "cuda:x", "mps", "CUDA", "cuda:-1"])
def test_a_device_torch_would_not_take_here_is_refused_by_the_config(value: str) -> None:
    with pytest.raises(ConfigError, match=rf"^override 'sac.device={value}': sac.device: must be auto, cpu, cuda"):
        load_config(None, [f"sac.device={value}"])


def test_a_tensor_on_its_device_stays_itself() -> None:
    tensor = torch.arange(4.0)
    assert to_device(tensor, torch.device("cpu")) is tensor
    batch = to_tensor_batch(_batch(np.random.default_rng(0)), "cpu")
    assert not batch.obs.is_pinned()  # pinned staging is for a copy onto a GPU only


# --------------------------------------------------------------------------- states on the CPU, loaded anywhere


def test_learner_states_are_cpu_copies(rng: np.random.Generator) -> None:
    sac = SAC(10, 2, dataclasses.replace(TINY, policy_average=0.9), seed=0)
    sac.update(_batch(rng))
    state = sac.state_dict()
    assert state["generator_device"] == "cpu" and all(t.device.type == "cpu" for t in _tensors(state))
    before = state["policy"]["net.0.weight"].clone()
    sac.update(_batch(rng))
    assert torch.equal(state["policy"]["net.0.weight"], before)  # a copy, not the live weights
    model = RewardModel(10, IRLConfig(hidden_sizes=(8,), grad_penalty=1.0), seed=0)
    assert all(t.device.type == "cpu" for t in _tensors(model.state_dict()))
    assert torch.equal(cpu_copy({"a": [torch.ones(2)]})["a"][0], torch.ones(2))


def test_a_state_from_another_kind_of_device_continues_from_a_generator_seeded_by_its_own(
    rng: np.random.Generator,
) -> None:
    """A CUDA generator saves 16 bytes (seed and offset), a CPU one its whole Mersenne state: a GPU run's state
    loads on a CPU learner, whose noise then comes from a generator seeded by the saved state, the same on every
    load of it."""
    source = SAC(10, 2, TINY, seed=0)
    source.update(_batch(rng))
    state = source.state_dict()
    gpu_state = {
        **state,
        "generator": torch.tensor([7, 0, 0, 0, 0, 0, 0, 0, 9, 0, 0, 0, 0, 0, 0, 0], dtype=torch.uint8),
        "generator_device": "cuda",
    }
    batch = _batch(rng)
    runs = []
    for _ in range(2):
        learner = SAC(10, 2, TINY, seed=1)
        learner.load_state_dict(gpu_state)
        assert learner.num_updates == 1
        assert torch.equal(learner.policy.net[0].weight, source.policy.net[0].weight)
        runs.append(learner.update(batch))
    assert runs[0] == runs[1]
    same_kind = SAC(10, 2, TINY, seed=1)
    same_kind.load_state_dict(state)  # the same kind of device: the generator's own state, bit for bit
    assert torch.equal(same_kind.generator.get_state(), source.generator.get_state())


@pytest.mark.slow
def test_the_compiled_update_computes_the_eager_one(rng: np.random.Generator) -> None:
    """`sac.compile=default` (Inductor on this CPU; one graph each for the critic's and the actor's losses, with no
    break) trains the same learner as eager PyTorch within float rounding, noise included."""
    eager, compiled = SAC(10, 2, TINY, seed=0), SAC(10, 2, dataclasses.replace(TINY, compile="default"), seed=0)
    for _ in range(5):
        batch = _batch(rng)
        a, b = eager.update(batch), compiled.update(batch)
        assert a.keys() == b.keys()
        assert all(b[key] == pytest.approx(a[key], rel=1e-5, abs=1e-6) for key in a)
    for name, weight in eager.policy.state_dict().items():
        torch.testing.assert_close(compiled.policy.state_dict()[name], weight, rtol=1e-5, atol=1e-6)


# --------------------------------------------------------------------------- on a GPU


def _reward_batches(rng: np.random.Generator, obs_dim: int = 6) -> tuple[EpisodeBatch, EpisodeBatch]:
    def episodes(lengths: list[int], terminated: list[bool]) -> EpisodeBatch:
        size = sum(lengths)
        return EpisodeBatch(
            obs=(rng.random((size, obs_dim)) < 0.3).astype(np.float32),
            action=rng.uniform(-0.9, 0.9, (size, 2)).astype(np.float32),
            step=np.concatenate([np.arange(n) for n in lengths]),
            episode=np.repeat(np.arange(len(lengths)), lengths),
            num_episodes=len(lengths),
            behaviour_log_prob=rng.standard_normal(size).astype(np.float32),
            terminated=np.array(terminated),
            collided=np.zeros(len(lengths), bool),
        )

    return episodes([30, 20, 25], [True, False, True]), episodes([15, 40], [True, False])


@gpu
def test_a_gpu_update_computes_the_cpu_one_and_its_state_loads_on_the_cpu(rng: np.random.Generator) -> None:
    """The same seed gives the same initial weights on both devices; the GPU's updates (batches copied from pinned
    memory without blocking) stay close to the CPU's; the GPU learner's state is on the CPU and continues there."""
    gpu_sac, cpu_sac = SAC(10, 2, dataclasses.replace(TINY, device="cuda"), seed=0), SAC(10, 2, TINY, seed=0)
    assert gpu_sac.device == torch.device("cuda", 0)
    torch.testing.assert_close(gpu_sac.policy.net[0].weight.cpu(), cpu_sac.policy.net[0].weight)
    batch = _batch(rng)
    copied = to_tensor_batch(batch, gpu_sac.device)
    assert copied.obs.device == gpu_sac.device and torch.equal(copied.obs.cpu(), torch.as_tensor(batch.obs))
    for _ in range(3):
        batch = _batch(rng)
        gpu_metrics, cpu_metrics = gpu_sac.update(batch), cpu_sac.update(batch)
    assert all(np.isfinite(value) for value in gpu_metrics.values())
    assert gpu_metrics["q_mean"] == pytest.approx(cpu_metrics["q_mean"], abs=0.1)  # different noise, same scale
    state = gpu_sac.state_dict()
    assert state["generator_device"] == "cuda" and all(t.device.type == "cpu" for t in _tensors(state))
    on_cpu = SAC(10, 2, TINY, seed=5)
    on_cpu.load_state_dict(state)
    torch.testing.assert_close(on_cpu.policy.net[0].weight, gpu_sac.policy.net[0].weight.cpu())
    on_cpu.update(_batch(rng))
    assert on_cpu.num_updates == 4


@gpu
@pytest.mark.slow
@pytest.mark.parametrize("precision", ["fp32", "bf16"])
@pytest.mark.parametrize("mode", ["default", "reduce-overhead"])
def test_the_compiled_gpu_update_computes_the_eager_one(rng: np.random.Generator, precision: str, mode: str) -> None:
    """Compiled, and replayed as CUDA graphs, the GPU update trains as the eager GPU update does."""
    cfg = dataclasses.replace(TINY, device="cuda", precision=precision)
    eager, compiled = SAC(10, 2, cfg, seed=0), SAC(10, 2, dataclasses.replace(cfg, compile=mode), seed=0)
    tolerance = 1e-4 if precision == "fp32" else 2e-2
    for _ in range(6):  # past CUDA graphs' warm-up and recording
        batch = _batch(rng)
        a, b = eager.update(batch), compiled.update(batch)
        assert all(b[key] == pytest.approx(a[key], rel=tolerance, abs=tolerance) for key in a)


@gpu
@pytest.mark.parametrize("algo", ["replay_irl", "replay_airl", "det_medirl"])
def test_a_gpu_reward_update_computes_the_cpu_one(algo: str, rng: np.random.Generator) -> None:
    """Each IRL objective's update on `irl.device=cuda` (its tensors, absorbing states and gradient penalty on the
    GPU, the penalty's draws from the CPU generator) equals the CPU's within float rounding."""
    expert, agent = _reward_batches(rng)
    results = {}
    for device in ("cpu", "cuda"):
        cfg: ExperimentConfig = load_config(
            None, [f"train.algo={algo}", f"irl.device={device}", "irl.hidden_sizes=[16]", "irl.grad_penalty=1.0"]
        )
        objective = make_objective(cfg)
        model = RewardModel(6, cfg.irl, seed=0, build_net=objective.reward_net)
        torch.manual_seed(0)
        policy = TanhGaussianPolicy(6, 2, (16,), -20.0, 2.0).to(model.device)
        results[device] = [objective.update(model, expert, agent, policy) for _ in range(3)]
    for cpu_metrics, gpu_metrics in zip(results["cpu"], results["cuda"], strict=True):
        assert all(gpu_metrics[k] == pytest.approx(v, rel=1e-4, abs=1e-5) for k, v in cpu_metrics.items())


@gpu
def test_a_gpu_index_beyond_the_gpus_is_one_line() -> None:
    count = torch.cuda.device_count()
    with pytest.raises(ConfigError, match=rf"^sac.device: cuda:{count} asked for, but torch sees {count} GPU"):
        resolve_device(f"cuda:{count}", "sac.device")
