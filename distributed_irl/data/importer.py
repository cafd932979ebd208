"""`distributed-irl data import`: any pedestrian recording in metres becomes a scene like the UCY ones.

Three formats: `csv` and `parquet` (one row per observation; columns for the frame or the time in
seconds, the pedestrian id, x and y in metres, names configurable) and `ethucy` (the whitespace-separated
`frame id x y` files that ETH/UCY forecasting code shares, frames numbered in video frames at 25 fps,
every tenth one). The observations are registered under `data.imported_dir/<name>/` (a `tracks.parquet`
in seconds and metres and a `scene.yaml`); from then on every command that takes a scene takes the name,
and the scene is densified and cleaned by the UCY pipeline (`data/scenes.py`).
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
import shutil
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import yaml

from distributed_irl.config import IMPORTED_SCENE_FILE, DataConfig, imported_scene, imported_scenes
from distributed_irl.data.scenes import TRACK_COLUMNS, build_scene_table, load_scene
from distributed_irl.data.tracks import load_homography

FORMATS = ("csv", "parquet", "ethucy")
DEFAULT_COLUMNS = ("frame", "id", "x", "y")
TIME_COLUMNS = ("time", "time_s")
"""A first column of one of these names holds seconds; any other name holds frame numbers at `--fps`."""
ROI_MARGIN_M = 0.5
"""The default region of interest: the observations' bounding box, this much larger on every side."""
MAX_WALKING_SPEED_MPS = 8.0
"""A recording whose median speed between observations exceeds this is in pixels (or millimetres), not metres."""


class Observations(NamedTuple):
    time_s: np.ndarray
    """(K,) float64 seconds."""
    ids: np.ndarray
    """(K,) int64 pedestrian ids."""
    xy: np.ndarray
    """(K, 2) float64 metres."""


def _format_of(path: Path, fmt: str | None) -> str:
    if fmt is not None:
        return fmt
    by_suffix = {".csv": "csv", ".parquet": "parquet", ".txt": "ethucy"}
    if path.suffix not in by_suffix:
        raise ValueError(f"{path}: cannot tell the format from {path.suffix!r}; give --format {'|'.join(FORMATS)}")
    return by_suffix[path.suffix]


def _number(path: Path, where: str, column: str, text: Any) -> float:
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise ValueError(f"{path}: {where}, column {column!r}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise ValueError(f"{path}: {where}, column {column!r}: {text!r} is not a finite number")
    return value


def _read_rows(path: Path, fmt: str, columns: Sequence[str]) -> tuple[np.ndarray, Callable[[int], str]]:
    """(K, 4) float64 values of the four columns, and the name of observation k's place in the file."""
    if fmt == "parquet":
        try:
            table = pq.read_table(path)
        except (OSError, pa.ArrowInvalid) as exc:
            raise ValueError(f"{path}: not a readable Parquet file ({str(exc).splitlines()[0][:120]})") from None
        missing = [c for c in columns if c not in table.column_names]
        if missing:
            raise ValueError(
                f"{path}: no column {missing[0]!r} (columns: {', '.join(table.column_names)}); give --columns"
            )
        cells = [table.column(c).to_pylist() for c in columns]
        values = np.array(
            [[_number(path, f"row {k + 1}", c, v) for c, v in zip(columns, row)] for k, row in enumerate(zip(*cells))]
        )
        return values.reshape(-1, 4), lambda k: f"row {k + 1}"
    rows, lines = [], []
    with path.open(newline="") as handle:
        if fmt == "csv":
            reader = csv.reader(handle)
            header = next(reader, [])
            missing = [c for c in columns if c not in header]
            if missing:
                raise ValueError(f"{path}: line 1 has no column {missing[0]!r} (header: {','.join(header)}); give --columns")
            index = [header.index(c) for c in columns]
            for number, record in enumerate(reader, start=2):
                if not record:
                    continue
                if len(record) < len(header):
                    raise ValueError(f"{path}: line {number}: {len(record)} fields, the header has {len(header)}")
                rows.append([_number(path, f"line {number}", c, record[i]) for c, i in zip(columns, index)])
                lines.append(number)
        else:  # ethucy: frame id x y, whitespace-separated, no header
            for number, text in enumerate(handle, start=1):
                fields = text.split()
                if not fields or fields[0].startswith("#"):
                    continue
                if len(fields) != 4:
                    raise ValueError(f"{path}: line {number}: {len(fields)} fields, expected 4 (frame id x y)")
                rows.append([_number(path, f"line {number}", c, v) for c, v in zip(DEFAULT_COLUMNS, fields)])
                lines.append(number)
    return np.array(rows, np.float64).reshape(-1, 4), lambda k: f"line {lines[k]}"


def read_observations(
    path: str | Path, fmt: str | None = None, columns: Sequence[str] = DEFAULT_COLUMNS, fps: float = 25.0
) -> Observations:
    """Every observation of a recording, checked: numbers, whole ids, one row per (time, pedestrian), each
    pedestrian's time increasing down the file, and metres rather than pixels.

    Args:
        fmt: csv, parquet or ethucy (None: from the suffix .csv, .parquet, .txt).
        columns: the time-or-frame, id, x and y column names (csv and parquet).
        fps: frames per second of a frame column (ethucy: 25, the video's rate).
    """
    path = Path(path)
    fmt = _format_of(path, fmt)
    if fmt not in FORMATS:
        raise ValueError(f"--format {fmt!r}: must be one of {', '.join(FORMATS)}")
    if len(columns) != 4 or len(set(columns)) != 4:
        raise ValueError(f"--columns {','.join(columns)}: needs 4 distinct names (frame or time, id, x, y)")
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    values, where = _read_rows(path, fmt, columns if fmt != "ethucy" else DEFAULT_COLUMNS)
    if len(values) == 0:
        raise ValueError(f"{path}: holds no observation")
    seconds = fmt != "ethucy" and columns[0] in TIME_COLUMNS
    time_s = values[:, 0] if seconds else values[:, 0] / fps
    id_name = columns[1] if fmt != "ethucy" else "id"
    fractional = np.flatnonzero(values[:, 1] != np.round(values[:, 1]))
    if len(fractional):
        k = fractional[0]
        raise ValueError(f"{path}: {where(k)}, column {id_name!r}: {values[k, 1]:g} is not a whole pedestrian id")
    ids = values[:, 1].astype(np.int64)
    # Each pedestrian's rows in file order: duplicates and time going back are errors of the file.
    order = np.lexsort((np.arange(len(ids)), ids))
    same = ids[order][1:] == ids[order][:-1]
    step = np.diff(time_s[order])
    for k in np.flatnonzero(same & (step <= 0))[:1]:
        first, second = order[k], order[k + 1]
        pedestrian, unit = ids[first], "s" if seconds else "frames"
        shown = (time_s[first], time_s[second]) if seconds else (values[first, 0], values[second, 0])
        if step[k] == 0:
            raise ValueError(
                f"{path}: {where(first)} and {where(second)}: pedestrian {pedestrian} twice at {shown[0]:g} {unit}"
            )
        raise ValueError(
            f"{path}: {where(second)}: pedestrian {pedestrian}'s time goes back from {shown[0]:g} to {shown[1]:g} {unit}"
        )
    xy = values[:, 2:4]
    moving = same & (step > 0)
    if np.any(moving):
        speeds = np.linalg.norm(np.diff(xy[order], axis=0)[moving], axis=1) / step[moving]
        median = float(np.median(speeds))
        if median > MAX_WALKING_SPEED_MPS:
            raise ValueError(
                f"{path}: columns {columns[2]!r}, {columns[3]!r}: people move at a median {median:.1f} units/s, "
                "which looks like pixels, not metres; convert the positions to metres first"
            )
    return Observations(time_s, ids, xy)


def _check_name(name: str, data_cfg: DataConfig) -> None:
    if not name or "/" in name or name.startswith(".") or name != name.strip():
        raise ValueError(f"--name {name!r}: needs a plain folder name")
    imported = imported_scenes(data_cfg.imported_dir)
    if name in data_cfg.scenes and name not in imported:
        raise ValueError(f"--name {name}: a configured scene has this name; choose another")


def import_scene(
    path: str | Path,
    name: str,
    data_cfg: DataConfig,
    fmt: str | None = None,
    fps: float = 25.0,
    columns: Sequence[str] = DEFAULT_COLUMNS,
    roi: Sequence[float] | None = None,
    image: str | Path | None = None,
    homography: str | Path | None = None,
) -> dict[str, Any]:
    """Read, check and register a recording as scene `name`, then build its cache; returns the scene's stats.

    A scene of that name imported before is replaced. Nothing is registered unless the scene builds
    (some pedestrian survives the cleaning rules).

    Args:
        roi: (x_min, y_min, x_max, y_max) metres; None: the observations' bounding box and `ROI_MARGIN_M`.
        image, homography: a reference image to draw under renders, and the 3x3 matrix taking its
            (row, col) to metres (both or neither), as for the UCY scenes: the image is taken as a
            720x576 video frame.
    """
    _check_name(name, data_cfg)
    if (image is None) != (homography is None):
        raise ValueError("--image and --homography go together: the matrix places the image in metres")
    if homography is not None:
        load_homography(homography)
    if image is not None and not Path(image).is_file():
        raise FileNotFoundError(f"{image}: no such image")
    obs = read_observations(path, fmt, columns, fps)
    if roi is None:  # the observations' bounding box, grown so a straight walk along an axis has an area
        roi = (*(obs.xy.min(axis=0) - ROI_MARGIN_M), *(obs.xy.max(axis=0) + ROI_MARGIN_M))
    roi = tuple(float(v) for v in roi)
    if len(roi) != 4 or not (roi[0] < roi[2] and roi[1] < roi[3]):
        raise ValueError(f"--roi {roi}: needs x_min < x_max and y_min < y_max")
    root = Path(data_cfg.imported_dir)
    root.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=root, prefix=".staging-"))
    try:
        table = pa.table(dict(zip(TRACK_COLUMNS, (obs.time_s, obs.ids, obs.xy[:, 0], obs.xy[:, 1]))))
        pq.write_table(table, staging / "tracks.parquet")
        entry: dict[str, Any] = {"tracks": "tracks.parquet", "roi": list(roi), "source": str(Path(path).resolve())}
        for key, given in (("image", image), ("homography", homography)):
            if given is not None:
                shutil.copyfile(given, staging / f"{key}{Path(given).suffix}")
                entry[key] = f"{key}{Path(given).suffix}"
        (staging / IMPORTED_SCENE_FILE).write_text(yaml.safe_dump(entry, sort_keys=False))
        # Build it from the staging folder first: a recording that keeps nobody is refused, not registered.
        build_scene_table(name, imported_scene(staging), data_cfg)
        final = root / name
        if final.exists():
            shutil.rmtree(final)
        os.replace(staging, final)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return load_scene(name, dataclasses.replace(data_cfg)).stats  # replace() registers the new folder
