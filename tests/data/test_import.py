"""`data import`: a recording in metres becomes a scene that every command takes by name.

The round trip: students003, written out as ETH/UCY `frame id x y` text and imported again, keeps the
same pedestrians on the same tracks (within 1 cm)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from distributed_irl.cli import main
from distributed_irl.config import DataConfig, load_config
from distributed_irl.data.importer import import_scene, read_observations
from distributed_irl.data.scenes import load_scene
from distributed_irl.runtime.serial import train_serial

SCENE = "students003"
REPO = Path(__file__).resolve().parents[2]


def _write_ethucy(data_cfg: DataConfig, path: Path, step: int) -> None:
    """students003's kept tracks as `frame id x y` lines every `step` frames (and at each track's ends)."""
    scene = load_scene(SCENE, data_cfg)
    lines = []
    for p in range(scene.num_pedestrians):
        frames, xy, _ = scene.track(p)
        keep = (frames % step == 0) | (frames == frames[0]) | (frames == frames[-1])
        lines += [(int(f), int(scene.pedestrian_ids[p]), x, y) for f, (x, y) in zip(frames[keep], xy[keep])]
    path.write_text("".join(f"{f} {i} {x:.6f} {y:.6f}\n" for f, i, x, y in sorted(lines)))


@pytest.fixture
def imported(data_cfg: DataConfig, tmp_path: Path) -> DataConfig:
    """A data config whose imported_dir holds students003 imported back from ETH/UCY text as `s3copy`."""
    cfg = dataclasses.replace(data_cfg, imported_dir=str(tmp_path / "imported"))
    _write_ethucy(cfg, tmp_path / "students003.txt", step=2)
    import_scene(tmp_path / "students003.txt", "s3copy", cfg, roi=data_cfg.scenes[SCENE].roi)
    return dataclasses.replace(cfg)  # a fresh config sees the registered scene


def test_round_trip_keeps_the_pedestrians_and_their_tracks_within_1_cm(imported: DataConfig) -> None:
    original, copy = load_scene(SCENE, imported), load_scene("s3copy", imported)
    assert copy.num_pedestrians == original.num_pedestrians == copy.stats["raw_pedestrians"]
    assert copy.stats["removed"] == dict.fromkeys(copy.stats["removed"], 0)
    worst = 0.0
    for p in range(original.num_pedestrians):
        frames, xy, _ = original.track(p)
        copy_frames, copy_xy, copy_vel = copy.track(p)
        np.testing.assert_array_equal(copy_frames, frames)  # students003 starts at frame 0: no shift
        worst = max(worst, float(np.abs(copy_xy - xy).max()))
    assert 0.0 < worst < 0.01  # interpolated between every other frame, not copied
    assert copy.image_path == "" and copy.num_frames == original.num_frames


def test_an_imported_scene_trains_and_is_known_to_the_commands(
    imported: DataConfig, tiny_cfg: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    extra = [f"data.imported_dir={imported.imported_dir}", f"data.cache_dir={imported.cache_dir}"]
    assert main(["data", "info", "--scenes", "s3copy", "--json", *extra]) == 0
    assert '"kept_pedestrians": 358' in capsys.readouterr().out
    assert main(["data", "demos", "--scene", "s3copy", *extra]) == 0
    assert "s3copy: 358 expert episodes" in capsys.readouterr().out
    out = tmp_path / "s3copy.gif"
    render = ["render", "--scene", "s3copy", "--pedestrian", "3", "--out", str(out), "env.max_steps=10", *extra]
    assert main(render) == 0 and out.stat().st_size > 0  # a plain canvas: the recording has no image
    overrides = tiny_cfg.overrides("env.scene=s3copy", "train.iterations=60", "train.name=imported", extra[0])
    run_dir, last = train_serial(load_config(REPO / "configs" / "quickstart.yaml", overrides), progress=False)
    assert last["iteration"] == 60 and load_config(run_dir / "config.yaml").env.scene == "s3copy"


def test_csv_in_seconds_or_frames_and_parquet_read_alike(data_cfg: DataConfig, tmp_path: Path) -> None:
    rows = [(0.0, 1, 0.0, 0.0), (4.0, 1, 2.0, 0.0), (8.0, 1, 4.0, 0.4), (2.0, 2, 6.0, 1.0), (10.0, 2, 6.0, 5.0)]
    seconds, frames = tmp_path / "seconds.csv", tmp_path / "frames.csv"
    seconds.write_text("time,person,east,north\n" + "".join(f"{t},{i},{x},{y}\n" for t, i, x, y in rows))
    frames.write_text("frame,person,east,north\n" + "".join(f"{t * 10:g},{i},{x},{y}\n" for t, i, x, y in rows))
    parquet = tmp_path / "walk.parquet"
    pq.write_table(pa.table({k: [r[j] for r in rows] for j, k in enumerate(("time", "id", "x", "y"))}), parquet)
    names = ("person", "east", "north")
    readings = [
        read_observations(seconds, columns=("time", *names)),
        read_observations(frames, columns=("frame", *names), fps=10.0),
        read_observations(parquet, columns=("time", "id", "x", "y")),
    ]
    for obs in readings:
        np.testing.assert_allclose(obs.time_s, [r[0] for r in rows], atol=1e-12)
        np.testing.assert_array_equal(obs.ids, [1, 1, 1, 2, 2])
        np.testing.assert_array_equal(obs.xy, [r[2:] for r in rows])
    cfg = dataclasses.replace(data_cfg, imported_dir=str(tmp_path / "imported"))
    stats = import_scene(parquet, "walk", cfg, columns=("time", "id", "x", "y"))
    scene = load_scene("walk", dataclasses.replace(cfg))
    assert stats["kept_pedestrians"] == 2 and scene.num_frames == 251  # 10 s at 25 fps, frame 0 included
    track_frames, xy, _ = scene.track(0)
    assert track_frames[0] == 0 and track_frames[-1] == 200 and np.allclose(xy[100], [2.0, 0.0])  # 4 s: frame 100


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("frame,id,x\n0,1,0.0\n", "line 1 has no column 'y'"),
        ("frame,id,x,y\n0,1,0.0,0.0\n10,1,abc,0.0\n", "line 3, column 'x': 'abc' is not a number"),
        ("frame,id,x,y\n0,1,0.0,0.0\n0,1,0.1,0.0\n", "line 2 and line 3: pedestrian 1 twice at 0 frames"),
        ("frame,id,x,y\n10,1,0.0,0.0\n0,1,0.1,0.0\n", "line 3: pedestrian 1's time goes back from 10 to 0 frames"),
        ("frame,id,x,y\n0,1,100,50\n10,1,140,50\n20,1,180,52\n", "looks like pixels, not metres"),
        ("frame,id,x,y\n0,1.5,0,0\n", "line 2, column 'id': 1.5 is not a whole pedestrian id"),
    ],
)
def test_a_bad_recording_is_refused_with_its_line_and_nothing_registered(
    data_cfg: DataConfig, tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, fragment: str
) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    imported = tmp_path / "imported"
    code = main(["data", "import", str(path), f"data.imported_dir={imported}", "--name", "bad"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and fragment in err and str(path) in err and len(err.splitlines()) == 1, err
    assert not imported.exists() or not any(imported.iterdir())


def test_import_refuses_a_configured_name_and_a_recording_that_keeps_nobody(
    data_cfg: DataConfig, tmp_path: Path
) -> None:
    path = tmp_path / "short.csv"
    path.write_text("frame,id,x,y\n0,1,0.0,0.0\n5,1,0.1,0.0\n")  # 0.2 s: shorter than the cleaning minimum
    cfg = dataclasses.replace(data_cfg, imported_dir=str(tmp_path / "imported"))
    with pytest.raises(ValueError, match="a configured scene has this name"):
        import_scene(path, "students001", cfg)
    with pytest.raises(ValueError, match="no pedestrian is left after cleaning"):
        import_scene(path, "short", cfg)
    assert not any((tmp_path / "imported").iterdir())
