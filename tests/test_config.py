from __future__ import annotations

from pathlib import Path

import pytest

from distributed_irl.cli import main
from distributed_irl.config import ConfigError, load_config, save_config

REPO = Path(__file__).resolve().parents[1]


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "cfg.yaml"
    path.write_text(text)
    return path


def test_base_config_and_overrides() -> None:
    cfg = load_config(REPO / "configs" / "base.yaml", ["data.cleaning.min_duration_s=4", "seed=3"])
    assert cfg.data.cleaning.min_duration_s == 4.0 and cfg.seed == 3
    assert cfg.features.inner_radius_m == 0.65


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("data:\n  cleening: {}\n", "data.cleening: unknown key"),
        ("data:\n  cleaning:\n    min_duration_s: six\n", "data.cleaning.min_duration_s: expected a number"),
        ("data:\n  cleaning:\n    min_roi_fraction: 1.5\n", "data.cleaning.min_roi_fraction: must be in [0, 1]"),
        ("seed: 1.5\n", "seed: expected an integer"),
        ("features:\n  miss_distance: cos\n", "features.miss_distance: must be one of"),
        ("data:\n  scenes:\n    zara:\n      roi: [0, 0, -1, 1]\n", "data.scenes.zara.roi"),
        ("data: [1\n", "invalid YAML"),
    ],
)
def test_bad_values_name_the_key_and_file(tmp_path: Path, text: str, fragment: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(path) in str(info.value) and fragment in str(info.value)


def test_bad_override_names_the_key() -> None:
    with pytest.raises(ConfigError, match="features.outer_radius_m"):
        load_config(None, ["features.outer_radius_m=0.1"])


def test_resolved_config_round_trips(tmp_path: Path) -> None:
    cfg = load_config(REPO / "configs" / "base.yaml", ["features.miss_distance=sin"])
    save_config(cfg, tmp_path / "resolved.yaml")
    assert load_config(tmp_path / "resolved.yaml") == cfg


def test_cli_reports_config_errors_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write(tmp_path, "data:\n  cleaning:\n    max_speed_mps: -1\n")
    assert main(["data", "info", "--config", str(path)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.count("\n") == 1 and "data.cleaning.max_speed_mps" in captured.err and str(path) in captured.err
