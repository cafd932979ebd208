"""A toy objective registered from this file alone trains in serial and local Ray mode (in local mode
beside a crowd model registered here too); the built-ins are the four registrations; an unknown name is
one line naming `train.algo`."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from typing import Any

import pytest

from distributed_irl.algos.reward_model import RewardModel
from distributed_irl.config import ConfigError, load_config
from distributed_irl.envs.crowds import ReplayCrowd
from distributed_irl.nets.policy import TanhGaussianPolicy
from distributed_irl.objectives import Objective, make_objective
from distributed_irl.objectives.bc import BC
from distributed_irl.objectives.det_medirl import DetMEDIRL
from distributed_irl.objectives.replay_airl import ReplayAIRL
from distributed_irl.objectives.replay_irl import ReplayIRL
from distributed_irl.objectives.sac_handcrafted import SACHandcrafted
from distributed_irl.registry import CROWDS, OBJECTIVES, plugins
from distributed_irl.runs import read_metrics
from distributed_irl.types import EpisodeBatch

TOY = "toy_feature_matching"
CROWD = "recorded_again"


class FeatureMatching(Objective):
    """Apprenticeship-style feature matching on replay episodes: raise R on expert states, lower it on the
    agent's, one gradient step per update (no importance weights, no discriminator)."""

    reward_data = "replay"

    def update(
        self, model: RewardModel, expert: EpisodeBatch, agent: EpisodeBatch, policy: TanhGaussianPolicy
    ) -> dict[str, float]:
        expert_reward, agent_reward = model.rewards(expert, agent)
        gap = expert_reward.mean() - agent_reward.mean()
        lr = model.step(-gap)
        return {"toy_reward_gap": float(gap.detach()), "reward_lr": lr}


class RecordedCrowd(ReplayCrowd):
    """The recorded crowd under a name of this file's: a crowd model the rollout workers know only from here."""


@pytest.fixture
def toy() -> Iterator[str]:
    OBJECTIVES.register(TOY, FeatureMatching)
    yield TOY
    OBJECTIVES.unregister(TOY)


@pytest.fixture
def toy_crowd() -> Iterator[str]:
    CROWDS.register(CROWD, RecordedCrowd)
    yield CROWD
    CROWDS.unregister(CROWD)


OVERRIDES = (
    "train.iterations=400",
    "train.log_every=100",
    "train.checkpoint_every=400",
    "irl.lr=0.01",
    "env.max_steps=40",
)


def _check_run(cfg: Any, run_dir: Any, last: dict[str, Any]) -> None:
    schedule = make_objective(cfg).schedule()
    assert last["iteration"] == 400 and last["env_steps"] == schedule.env_step_budget == 400
    assert last["reward_updates"] == schedule.reward_updates == (400 - 100) // 3
    gaps = [m["toy_reward_gap"] for m in read_metrics(run_dir) if "toy_reward_gap" in m]
    assert len(gaps) >= 2 and gaps[-1] > gaps[0] + 0.1, gaps  # the reward learnt to tell expert from agent


def test_the_built_in_objectives_are_four_registrations() -> None:
    names = ("replay_irl", "replay_airl", "det_medirl", "sac_handcrafted", "bc")
    assert set(names) <= set(OBJECTIVES.names())
    kinds = {name: type(make_objective(load_config(None, [f"train.algo={name}"]))) for name in OBJECTIVES.names()}
    assert kinds == {
        "replay_irl": ReplayIRL,
        "replay_airl": ReplayAIRL,
        "det_medirl": DetMEDIRL,
        "sac_handcrafted": SACHandcrafted,
        "bc": BC,
    }
    assert [kinds[n].reward_data for n in names] == ["replay", "replay", "rollouts", "none", "none"]
    assert [kinds[n].policy_data for n in names] == ["replay", "replay", "replay", "replay", "demos"]


def test_an_unknown_objective_is_one_line_naming_the_key() -> None:
    with pytest.raises(ConfigError) as error:
        load_config(None, ["train.algo=airl"])
    message = str(error.value)
    assert message.startswith("override 'train.algo=airl': train.algo: must be one of [") and "\n" not in message
    assert "'replay_irl'" in message and "'airl'" in message


def test_every_name_registered_outside_the_registry_module_travels_to_the_actors(toy: str) -> None:
    assert plugins("replay_irl", "replay") == {}  # built-ins: every process knows them
    assert plugins(toy, "replay") == {"train.algo": {toy: FeatureMatching}}
    # A package class under a new name, and an entry point string, travel too (as themselves).
    CROWDS.register("recorded_twice", ReplayCrowd)
    OBJECTIVES.register("by_path", "tests.objectives.test_objective_registry:FeatureMatching")
    try:
        assert plugins("by_path", "recorded_twice") == {
            "train.algo": {"by_path": "tests.objectives.test_objective_registry:FeatureMatching"},
            "env.crowd": {"recorded_twice": ReplayCrowd},
        }
    finally:
        CROWDS.unregister("recorded_twice")
        OBJECTIVES.unregister("by_path")


def test_a_registered_name_is_taken_once(toy: str) -> None:
    with pytest.raises(ValueError, match="already a registered objective"):
        OBJECTIVES.register(toy, FeatureMatching)


@pytest.mark.slow
def test_a_toy_objective_from_this_file_trains_in_serial_mode(toy: str, tiny_cfg: Any) -> None:
    from distributed_irl.runtime.serial import train_serial

    cfg = tiny_cfg(*OVERRIDES, f"train.algo={toy}", "train.name=toy-serial")
    run_dir, last = train_serial(cfg, progress=False)
    _check_run(cfg, run_dir, last)


@pytest.mark.ray
@pytest.mark.slow
def test_a_toy_objective_and_crowd_from_this_file_train_in_local_mode(
    toy: str, toy_crowd: str, ray_local: Any, tiny_cfg: Any
) -> None:
    from distributed_irl.runtime.driver import train_ray

    # The actors' processes get the toys with the config (`registry.plugins`): the reward learner the
    # objective, the rollout worker the crowd. This file is pickled by value, as a script would be.
    ray_local.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    try:
        cfg = tiny_cfg(
            *OVERRIDES,
            f"train.algo={toy}",
            f"env.crowd={toy_crowd}",
            "train.name=toy-local",
            "runtime.chunk_steps=16",
            "runtime.error_buffer=32",
            "runtime.worker_cpus=0.25",
            "runtime.reward_cpus=0.25",
        )
        run_dir, last = train_ray(cfg, mode="local", progress=False)
    finally:
        ray_local.cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    _check_run(cfg, run_dir, last)
    assert load_config(run_dir / "config.yaml").env.crowd == toy_crowd
