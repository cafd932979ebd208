from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest
import torch

from distributed_irl.cli import main
from distributed_irl.config import load_config
from distributed_irl.replay import load_replay
from distributed_irl.runs import MetricsLogger, latest_checkpoint, load_checkpoint, load_policy, read_metrics
from distributed_irl.runtime.serial import SerialTrainer, train_serial

REPO = Path(__file__).resolve().parents[2]
SCHEDULE = ("train.log_every=50", "train.checkpoint_every=100", "train.iterations=300")


def test_serial_run_leaves_a_complete_run_directory(tiny_cfg: Any, tmp_path: Path) -> None:
    cfg = tiny_cfg(*SCHEDULE, "train.name=full")
    run_dir, last = train_serial(cfg, progress=False)
    assert {p.name for p in run_dir.iterdir()} >= {"config.yaml", "run.json", "metrics.jsonl", "tb", "checkpoints"}
    assert load_config(run_dir / "config.yaml") == cfg
    metrics = read_metrics(run_dir)
    assert [m["iteration"] for m in metrics] == [50, 100, 150, 200, 250, 300]
    assert last["env_steps"] == 300 and last["sac_updates"] == 200  # one update per step after 100 warm-up steps
    assert last["reward_updates"] == pytest.approx(200 / 3, abs=1)  # i_IRL = 3
    for key in (
        "critic_loss",
        "alpha",
        "reward_expert_mean",
        "reward_agent_mean",
        "feature_rmse",
        "success_rate",
        "collided_rate",
    ):
        assert key in last
    assert list((run_dir / "tb").glob("events.out.tfevents.*"))
    checkpoint = latest_checkpoint(run_dir)
    assert checkpoint is not None and checkpoint.name == "iter-000000300"
    state, replay_path = load_checkpoint(checkpoint)
    assert replay_path is not None and len(load_replay(replay_path)) == 300 and state["iteration"] == 300


def test_a_run_with_policy_averaging_hands_out_the_average(tiny_cfg: Any) -> None:
    run_dir, _ = train_serial(tiny_cfg(*SCHEDULE, "sac.policy_average=0.9", "train.name=averaged"), progress=False)
    state, _ = load_checkpoint(latest_checkpoint(run_dir))
    _, policy = load_policy(run_dir)
    for name, value in policy.state_dict().items():
        assert torch.equal(value, state["sac"]["policy_average"][name])
    assert any(not torch.equal(value, state["sac"]["policy"][name]) for name, value in policy.state_dict().items())


def test_preset_schedule_steps_eight_envs_per_sac_update(tiny_cfg: Any) -> None:
    # configs/replayirl.yaml: each iteration steps 8 envs, then one SAC update; a reward update every 3.
    preset = load_config(REPO / "configs" / "replayirl.yaml").train
    schedule = [f"train.{key}={getattr(preset, key)}" for key in ("num_envs", "sac_every", "reward_every")]
    _, last = train_serial(tiny_cfg(*SCHEDULE, *schedule, "train.name=eight"), progress=False)
    assert (preset.num_envs, preset.sac_every, preset.reward_every) == (8, 8, 24)
    assert last["iteration"] == 300 and last["env_steps"] == 2400
    assert last["sac_updates"] == (2400 - 100) // 8  # one per iteration after the 100 warm-up env steps
    assert last["reward_updates"] == pytest.approx((2400 - 100) / 24, abs=1)


@pytest.mark.parametrize(
    ("crowd", "regularisers"),
    [
        ("replay", ()),
        ("social_force", ()),
        # The gradient penalty's draws come from a generator of its own, checkpointed with the reward model
        # (16 reward updates before the checkpoint at 100 after 50 warm-up steps).
        ("replay", ("irl.grad_penalty=10", "irl.spectral_norm=true", "train.warmup_steps=50")),
        # The policy and critics encode the neighbours; the reward reads the risk features in front of them.
        ("replay", ("env.observation=neighbours", "env.num_neighbours=3")),
    ],
)
def test_resume_continues_exactly_where_it_stopped(
    tiny_cfg: Any, tmp_path: Path, crowd: str, regularisers: tuple[str, ...]
) -> None:
    straight_dir, straight = train_serial(
        tiny_cfg(*SCHEDULE, "train.name=straight", f"env.crowd={crowd}", *regularisers), progress=False
    )

    cfg = tiny_cfg(*SCHEDULE, "train.name=killed", f"env.crowd={crowd}", *regularisers)
    from distributed_irl.runs import create_run_dir

    run_dir = create_run_dir(cfg)
    trainer = SerialTrainer(cfg, run_dir, progress=False)
    logger = MetricsLogger(run_dir)
    for _ in range(170):  # the driver dies after 170 iterations; the last checkpoint is at 100
        trainer.iterate()
        if trainer.iteration % cfg.train.log_every == 0:
            logger.log(trainer.summary())
        if trainer.iteration == 100:
            trainer.checkpoint()
    logger.close()
    assert [m["iteration"] for m in read_metrics(run_dir)] == [50, 100, 150]
    resumed_dir, resumed = train_serial(cfg, resume=run_dir, progress=False)
    assert resumed_dir == run_dir
    assert resumed["iteration"] == 300 and resumed["env_steps"] == 300
    assert resumed["sac_updates"] == straight["sac_updates"] and resumed["reward_updates"] == straight["reward_updates"]
    a, _ = load_checkpoint(latest_checkpoint(straight_dir))  # type: ignore[arg-type]
    b, _ = load_checkpoint(latest_checkpoint(run_dir))  # type: ignore[arg-type]
    for name, tensor in a["sac"]["policy"].items():
        torch.testing.assert_close(b["sac"]["policy"][name], tensor, rtol=0, atol=0)
    for name, tensor in a["reward"]["net"].items():
        torch.testing.assert_close(b["reward"]["net"][name], tensor, rtol=0, atol=0)
    assert [m["iteration"] for m in read_metrics(run_dir)] == [50, 100, 150, 200, 250, 300]  # nothing logged twice
    if (
        "irl.grad_penalty=10" in regularisers
    ):  # the penalty was logged, and the resumed run drew what the straight one did
        assert resumed["reward_grad_penalty"] == straight["reward_grad_penalty"] > 0
        assert torch.equal(b["reward"]["penalty_rng"], a["reward"]["penalty_rng"])


@pytest.fixture(scope="module")
def undamaged_run(module_tiny_cfg: Any) -> Path:
    """One short run; each damage case below damages a copy of it."""
    run_dir, _ = train_serial(module_tiny_cfg(*SCHEDULE, "train.iterations=100", "train.name=damaged"), progress=False)
    return run_dir


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        ("missing_folder", "holds no state.pt"),
        ("outside", "not a checkpoint folder inside"),
        ("no_checkpoints", "no checkpoints/latest"),
        ("empty_state", "not a readable checkpoint (not a torch archive: empty, truncated or foreign)"),
        ("truncated_state", "not a torch archive"),
        ("foreign_state", "not a checkpoint of this project (no SAC policy in it)"),
        ("pickled_object", "refused: not a plain weights file"),
    ],
)
def test_a_damaged_checkpoint_is_one_line_and_keeps_the_history(
    undamaged_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], damage: str, message: str
) -> None:
    run_dir = tmp_path / "damaged"
    shutil.copytree(undamaged_run, run_dir)
    pointer = run_dir / "checkpoints" / "latest"
    state = run_dir / "checkpoints" / pointer.read_text().strip() / "state.pt"
    damages = {
        "missing_folder": lambda: pointer.write_text("iter-000000999\n"),
        "outside": lambda: ((run_dir / "elsewhere").mkdir(), pointer.write_text("../elsewhere\n")),
        "no_checkpoints": lambda: shutil.rmtree(run_dir / "checkpoints"),
        "empty_state": lambda: state.write_bytes(b""),
        "truncated_state": lambda: state.write_bytes(b"PK\x03\x04 truncated"),
        "foreign_state": lambda: torch.save({"weights": torch.zeros(3)}, state),
        "pickled_object": lambda: torch.save({"sac": {"policy": Path("not a tensor")}}, state),
    }
    damages[damage]()
    before = {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()}
    commands = [["train", "--mode", "serial", "--resume", str(run_dir)]]
    if damage.endswith(("_state", "_object")):
        commands.append(["evaluate", "--run", str(run_dir), "--scenes", "students003"])
    for args in commands:
        assert main(args) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1, err
        if damage.endswith(("_state", "_object")):
            assert err.startswith(f"distributed-irl: error: {state}: ")
    # Nothing retrained, nothing rewritten.
    assert {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()} == before


@pytest.mark.parametrize(
    ("damage", "file", "message"),
    [
        (
            "sac_sizes",
            "state.pt",
            "sac.hidden_sizes: the checkpoint's policy net.0.weight is 32x80, the run's config builds 64x80",
        ),
        (
            "reward_sizes",
            "state.pt",
            "irl.hidden_sizes: the checkpoint's reward net net.0.weight is 16x80, the run's config builds 8x80",
        ),
        ("truncated_replay", "replay.arrow", "not a readable replay snapshot"),
        ("garbage_metrics", "metrics.jsonl", ":3: not a JSON metrics line"),
    ],
)
def test_a_run_that_no_longer_fits_is_one_line_naming_the_file(
    undamaged_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], damage: str, file: str, message: str
) -> None:
    run_dir = tmp_path / "edited"
    shutil.copytree(undamaged_run, run_dir)
    folder = run_dir / "checkpoints" / (run_dir / "checkpoints" / "latest").read_text().strip()
    config = run_dir / "config.yaml"
    if damage == "sac_sizes":  # the sizes edited after training
        config.write_text(config.read_text().replace("hidden_sizes:\n  - 32\n  - 32", "hidden_sizes:\n  - 64\n  - 64"))
    elif damage == "reward_sizes":
        config.write_text(config.read_text().replace("hidden_sizes:\n  - 16\n  - 16", "hidden_sizes:\n  - 8\n  - 8"))
    elif damage == "truncated_replay":
        replay = folder / "replay.arrow"
        replay.write_bytes(replay.read_bytes()[:1000])  # a disk that filled up
    else:
        metrics = run_dir / "metrics.jsonl"
        metrics.write_text(metrics.read_text() + '{"iteration": 1\n')
    path = folder / file if file != "metrics.jsonl" else run_dir / file
    before = {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()}
    commands = [
        ["train", "--mode", "serial", "--resume", str(run_dir)],
        ["train", "--mode", "local", "--resume", str(run_dir)],
    ]
    if damage == "sac_sizes":
        commands.append(["evaluate", "--run", str(run_dir), "--scenes", "students003"])
    for args in commands:
        assert main(args) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"distributed-irl: error: {path}") and message in err, err
        assert len(err.splitlines()) == 1, err
    assert {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()} == before  # nothing written


def test_a_runs_dir_that_is_a_file_fails_before_any_work(
    tiny_cfg: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "afile").write_text("not a folder")
    args = [
        "train",
        "--mode",
        "serial",
        *tiny_cfg.overrides("train.name=x"),
        f"train.runs_dir={tmp_path / 'afile' / 'runs'}",
    ]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"distributed-irl: error: train.runs_dir: {tmp_path / 'afile'} is a file, not a folder"


@pytest.mark.parametrize(
    ("override", "message"), [("seed=-1", "seed: must be in"), ("data.ucy_dir=no/such/dir", "no/such/dir")]
)
def test_bad_input_fails_before_a_run_directory_exists(
    tiny_cfg: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str], override: str, message: str
) -> None:
    overrides = [o for o in tiny_cfg.overrides("train.name=bad") if not o.startswith("data.cache_dir")]
    args = ["train", "--mode", "serial", "--config", str(REPO / "configs" / "quickstart.yaml"), *overrides, override]
    if override.startswith("data."):
        args.append(f"data.cache_dir={tmp_path / 'fresh_cache'}")  # nothing cached: the files must be read
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "bad").exists()


def test_cli_train_and_resume(tiny_cfg: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["train", "--mode", "serial", "--json", "--config", str(REPO / "configs" / "quickstart.yaml")]
    overrides = tiny_cfg.overrides(*SCHEDULE, "train.iterations=120", "train.name=cli")
    assert main([*args, *overrides]) == 0
    capsys.readouterr()
    files = {p: p.read_bytes() for p in (tmp_path / "cli").rglob("*") if p.is_file()}
    # At its budget: nothing is trained or written, and the run's last line is the answer.
    for mode in ("serial", "local"):
        assert main(["train", "--mode", mode, "--resume", str(tmp_path / "cli"), "--json"]) == 0
        answer = json.loads(capsys.readouterr().out)
        assert answer == {"run_dir": str(tmp_path / "cli"), **read_metrics(tmp_path / "cli")[-1]}
        assert answer["iteration"] == 120
    assert {p: p.read_bytes() for p in (tmp_path / "cli").rglob("*") if p.is_file()} == files
    assert main([*args, *overrides]) == 2  # the directory holds a run
    assert "already holds a run" in capsys.readouterr().err


@pytest.mark.parametrize("algo", ["det_medirl", "sac_handcrafted"])
def test_baselines_run(tiny_cfg: Any, tmp_path: Path, algo: str) -> None:
    extra = [
        f"train.algo={algo}",
        f"train.name={algo}",
        "train.iterations=4",
        "train.log_every=2",
        "train.det_medirl_env_steps=50",
    ]
    if algo == "sac_handcrafted":
        extra = [f"train.algo={algo}", f"train.name={algo}", "train.iterations=200"]
    _, last = train_serial(tiny_cfg(*SCHEDULE, *extra), progress=False)
    if algo == "det_medirl":
        assert last["reward_updates"] == 4
        # Every env step is counted: 4 x 50 SAC steps plus the roll-outs (2 episodes of at most 60 steps each).
        assert 200 < last["env_steps"] <= 200 + 4 * 2 * 60
        assert last["env_steps_per_reward_update"] == last["env_steps"] / 4
    else:
        assert last["reward_updates"] == 0 and last["sac_updates"] == 100
