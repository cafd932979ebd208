"""The counters both runtimes report and checkpoint, and the rates of their metrics lines (no Ray)."""

from __future__ import annotations

from distributed_irl.config import ExperimentConfig, load_config
from distributed_irl.objectives import make_objective
from distributed_irl.runtime.progress import Counters, MetricsWindow, Progress, checkpoint_state
from distributed_irl.schedule import Schedule


def _schedule(*overrides: str) -> tuple[ExperimentConfig, Schedule]:
    cfg = load_config(None, ["train.iterations=100", "train.num_envs=2", "train.log_every=10", *overrides])
    return cfg, make_objective(cfg).schedule()


def test_a_checkpoint_holds_the_counters_it_is_read_back_with() -> None:
    cfg, schedule = _schedule()
    counters = Counters(inserted=60, rollout_steps=0, sac_updates=50, reward_updates=16, elapsed_s=2.5)
    state = checkpoint_state(counters, schedule, MetricsWindow(), {"num_updates": 50}, {"num_updates": 16}, {}, [])
    assert (state["iteration"], state["env_steps"]) == (30, 60)  # 60 transitions of 2 envs
    assert Counters.from_state(state, replay_inserted=0) == counters  # the checkpoint's own counts win


def test_a_checkpoint_that_counted_only_env_steps_takes_the_replays_count() -> None:
    """A det-MEDIRL checkpoint whose env steps include 400 of roll-outs: the replay holds the other 1,600."""
    state = {"env_steps": 2000, "elapsed_s": 1.0, "sac": {"num_updates": 1500}, "reward": {"num_updates": 4}}
    counters = Counters.from_state(state, replay_inserted=1600)
    assert (counters.inserted, counters.rollout_steps, counters.env_steps) == (1600, 400, 2000)


def test_rates_are_over_training_time_and_start_afresh_after_a_rebuild() -> None:
    cfg, schedule = _schedule()
    counters = Counters()
    progress = Progress(cfg.train, "test", counters, schedule, enabled=False)
    counters.inserted, counters.sac_updates, counters.elapsed_s = 40, 30, 2.0
    rates = progress.rates(counters)
    assert rates == {
        "iterations_per_s": 10.0,
        "env_steps_per_s": 20.0,
        "sac_updates_per_s": 15.0,
        "reward_updates_per_s": 0.0,
    }
    assert progress.next_log == 30  # iteration 20 reached: the next line at 30
    # A rebuild takes the counters back to a checkpoint's; the next rates are measured from there.
    counters.inserted, counters.sac_updates, counters.elapsed_s = 20, 10, 1.0
    progress.restart(counters)
    counters.inserted, counters.sac_updates, counters.elapsed_s = 60, 50, 3.0
    assert progress.rates(counters)["iterations_per_s"] == 10.0  # (30 - 10) iterations over 2 s
