"""Fixtures of the learning tests: a synthetic empty scene."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from distributed_irl.config import CleaningConfig, DataConfig, SceneConfig


def write_empty_scene(root: Path, num_pedestrians: int = 12) -> DataConfig:
    """Pedestrians walking 1.2 m straight, one at a time, so every episode's scene is empty."""
    rng = np.random.default_rng(3)
    lines = [f"{num_pedestrians} - the number of splines"]
    for i in range(num_pedestrians):
        start = rng.uniform(-100, 100, size=2)
        angle = rng.uniform(-np.pi, np.pi)
        end = start + 60.0 * np.array([np.cos(angle), np.sin(angle)])  # 60 px = 1.2 m at 0.02 m/px
        first = 100 * i
        lines += ["2 - Num of control points"]
        lines += [f"{x:.6f} {y:.6f} {f} 0.0 - (2D point, m_id)" for (x, y), f in ((start, first), (end, first + 40))]
    (root / "empty.vsp").write_text("\r\n".join(lines) + "\r\n")
    # (row, col) -> metres with 0.02 m/px, the origin at the image centre, y up.
    (root / "H.txt").write_text("0 0.02 -7.2\n-0.02 0 5.76\n0 0 1\n")
    scene = SceneConfig(("empty.vsp",), "H.txt", "none.png", (-50.0, -50.0, 50.0, 50.0))
    return DataConfig(
        ucy_dir=str(root),
        cache_dir=str(root / "cache"),
        cleaning=CleaningConfig(min_duration_s=0.0),
        scenes={"empty": scene},
    )


@pytest.fixture
def empty_scene(tmp_path: Path) -> DataConfig:
    """The data config of an empty scene (see `write_empty_scene`) under tmp_path, as scene "empty"."""
    return write_empty_scene(tmp_path)
