"""Processed scenes: cleaned metric pedestrian tracks, cached as Parquet keyed by input hashes.

A `Scene` holds every kept pedestrian's dense track twice over: pedestrian-major (a whole track
is one slice, for ground truth and demonstrations) and frame-major (everyone present at a frame
is one slice, for the crowd simulator).
"""

from __future__ import annotations

import functools

import hashlib
import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from distributed_irl.config import DataConfig, SceneConfig, config_to_dict
from distributed_irl.data.tracks import (
    CLEANING_RULES,
    Track,
    clean_tracks,
    densify,
    densify_points,
    load_homography,
    pixels_to_metres,
    speeds_mps,
)
from distributed_irl.data.vsp import parse_vsp

PIPELINE_VERSION = 2
"""Bump when the processing changes, so stale caches are rebuilt."""


@dataclass(frozen=True)
class Scene:
    """Cleaned pedestrian tracks of one scene, in metres, one sample per video frame.

    Pedestrians are indexed 0..P-1 in this scene (`pedestrian_ids` keeps the 1-based index of
    the spline in the concatenated .vsp files, distinct across zara01-03).
    """

    name: str
    fps: float
    num_frames: int
    pedestrian_ids: np.ndarray
    """(P,) int64."""
    sources: tuple[str, ...]
    """(P,) the .vsp subset of each pedestrian."""
    track_offsets: np.ndarray
    """(P+1,) int64: pedestrian p's samples are rows track_offsets[p]:track_offsets[p+1]."""
    start_frames: np.ndarray
    """(P,) int64 first frame of each pedestrian."""
    positions: np.ndarray
    """(S, 2) float64 metres, pedestrian-major."""
    velocities: np.ndarray
    """(S, 2) float64 m/s, pedestrian-major (central differences)."""
    frame_offsets: np.ndarray
    """(num_frames+1,) int64: the samples present at frame f are frame_order[frame_offsets[f]:frame_offsets[f+1]]."""
    frame_order: np.ndarray
    """(S,) int64 sample rows sorted by frame."""
    sample_pedestrian: np.ndarray
    """(S,) int64 the pedestrian index of each sample row."""
    data_end_frames: np.ndarray
    """(P,) int64 last frame of the .vsp file each pedestrian comes from (the scene's data ends there for it)."""
    homography: np.ndarray
    """(3, 3) image (row, col) -> metres matrix used."""
    image_path: str
    """The scene's reference frame (720x576), for rendering."""
    stats: dict[str, object]
    """What `data info` prints: raw and kept counts, removals per rule, frames, duration, speeds."""

    @property
    def num_pedestrians(self) -> int:
        return len(self.pedestrian_ids)

    @property
    def dt(self) -> float:
        return 1.0 / self.fps

    @functools.cached_property
    def step_velocities(self) -> np.ndarray:
        """(S, 2) float64 m/s, pedestrian-major: each sample's displacement from the track's previous sample over one
        frame (backward differences), 0 at a track's first sample. How each one moved over the step that brought it
        to the frame, where `velocities` (central differences) is what the features read."""
        step = np.zeros_like(self.positions)
        step[1:] = (self.positions[1:] - self.positions[:-1]) * self.fps
        step[self.track_offsets[:-1]] = 0.0  # a track's first sample came from nowhere
        return step

    def track(self, pedestrian: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(frames (T,), positions (T, 2), velocities (T, 2)) of one pedestrian."""
        lo, hi = self.track_offsets[pedestrian], self.track_offsets[pedestrian + 1]
        frames = self.start_frames[pedestrian] + np.arange(hi - lo)
        return frames, self.positions[lo:hi], self.velocities[lo:hi]

    def track_length(self, pedestrian: int) -> int:
        return int(self.track_offsets[pedestrian + 1] - self.track_offsets[pedestrian])


def _read_tracks(
    scene_cfg: SceneConfig, data_cfg: DataConfig, homography: np.ndarray
) -> tuple[list[Track], dict[str, list[int]]]:
    """Parse, densify and convert every spline; files after the first are shifted in time.

    Returns the tracks and, per .vsp file, its [first, last] frame in the concatenated scene.
    """
    tracks: list[Track] = []
    segments: dict[str, list[int]] = {}
    offset = 0
    for rel in scene_cfg.vsp_files:
        path = Path(data_cfg.ucy_dir) / rel
        vsp = parse_vsp(path)
        last = 0
        for index, spline in enumerate(vsp.splines, start=1):
            frames, xy = densify(spline)
            tracks.append(Track(Path(rel).stem, index, frames + offset, pixels_to_metres(xy, homography)))
            last = max(last, int(frames[-1]))
        segments[Path(rel).stem] = [offset, offset + last]
        offset += last + 1
    return tracks, segments


TRACK_COLUMNS = ("time_s", "id", "x", "y")
"""The observation table of an imported scene (`SceneConfig.tracks`): seconds, pedestrian id, metres."""


def _read_metric_tracks(name: str, scene_cfg: SceneConfig, fps: float) -> tuple[list[Track], dict[str, list[int]]]:
    """An imported scene's observations, densified to every frame at `fps` (frame 0 = the first observation)."""
    table = pq.read_table(scene_cfg.tracks, columns=list(TRACK_COLUMNS))
    time_s, ids = table.column("time_s").to_numpy(), table.column("id").to_numpy()
    xy = np.column_stack([table.column("x").to_numpy(), table.column("y").to_numpy()])
    frame = (time_s - time_s.min()) * fps if len(time_s) else time_s
    tracks = []
    order = np.lexsort((frame, ids))
    starts = np.flatnonzero(np.r_[True, ids[order][1:] != ids[order][:-1]]) if len(order) else np.zeros(0, int)
    for rows in np.split(order, starts[1:]) if len(order) else []:
        frames, points = densify_points(frame[rows], xy[rows])
        tracks.append(Track(name, int(ids[rows[0]]), frames, points))
    last = max((int(t.frames[-1]) for t in tracks), default=0)
    return tracks, {name: [0, last]}


def _scene_key(name: str, scene_cfg: SceneConfig, data_cfg: DataConfig) -> str:
    digest = hashlib.sha256()
    digest.update(
        json.dumps(
            [PIPELINE_VERSION, name, config_to_dict(scene_cfg), config_to_dict(data_cfg.cleaning), data_cfg.fps]
        ).encode()
    )
    for rel in (*scene_cfg.vsp_files, scene_cfg.tracks, scene_cfg.homography):
        if not rel:  # an imported scene without a homography
            continue
        path = Path(data_cfg.ucy_dir) / rel
        try:
            digest.update(path.read_bytes())
        except OSError as exc:
            raise FileNotFoundError(f"{path}: cannot read input of scene {name!r} ({exc.strerror})") from None
    return digest.hexdigest()[:16]


def build_scene_table(name: str, scene_cfg: SceneConfig, data_cfg: DataConfig) -> pa.Table:
    """The processed scene as an Arrow table (what the cache holds); raises if cleaning keeps nobody."""
    if scene_cfg.tracks:  # imported in metres; a homography, if any, only places the image
        homography = (
            load_homography(Path(data_cfg.ucy_dir) / scene_cfg.homography) if scene_cfg.homography else np.eye(3)
        )
        tracks, segments = _read_metric_tracks(name, scene_cfg, data_cfg.fps)
    else:
        homography = load_homography(Path(data_cfg.ucy_dir) / scene_cfg.homography)
        tracks, segments = _read_tracks(scene_cfg, data_cfg, homography)
    kept, removed = clean_tracks(tracks, scene_cfg.roi, data_cfg.cleaning, data_cfg.fps)
    if not kept:
        why = ", ".join(f"{rule} {count}" for rule, count in removed.items() if count) or "the files hold none"
        raise ValueError(
            f"scene {name!r}: no pedestrian is left after cleaning ({len(tracks)} read; removed: {why});"
            f" check data.scenes.{name}.roi, its homography and data.cleaning"
        )
    columns: dict[str, list[np.ndarray]] = {
        k: [] for k in ("pedestrian_index", "pedestrian_id", "frame", "x", "y", "vx", "vy")
    }
    sources = []
    all_speeds = []
    for p, i in enumerate(kept):
        track = tracks[i]
        velocity = np.gradient(track.xy, axis=0) * data_cfg.fps
        n = len(track.frames)
        columns["pedestrian_index"].append(np.full(n, p))
        columns["pedestrian_id"].append(np.full(n, i + 1))
        columns["frame"].append(track.frames)
        columns["x"].append(track.xy[:, 0])
        columns["y"].append(track.xy[:, 1])
        columns["vx"].append(velocity[:, 0])
        columns["vy"].append(velocity[:, 1])
        sources.extend([track.source] * n)
        all_speeds.append(speeds_mps(track, data_cfg.fps))
    speeds = np.concatenate(all_speeds) if all_speeds else np.zeros(0)
    num_frames = max((int(t.frames[-1]) for t in tracks), default=-1) + 1
    stats = {
        "scene": name,
        "raw_pedestrians": len(tracks),
        "removed": removed,
        "kept_pedestrians": len(kept),
        "num_frames": num_frames,
        "duration_s": round(num_frames / data_cfg.fps, 2),
        "mean_speed_mps": round(float(speeds.mean()), 3) if len(speeds) else 0.0,
        "mean_walking_speed_mps": round(float(speeds[speeds > 0.5].mean()), 3) if np.any(speeds > 0.5) else 0.0,
        "homography": scene_cfg.homography,
        "segments": segments,
    }
    arrays = {k: np.concatenate(v) if v else np.zeros(0) for k, v in columns.items()}
    table = pa.table(
        {
            "pedestrian_index": pa.array(arrays["pedestrian_index"], pa.int32()),
            "pedestrian_id": pa.array(arrays["pedestrian_id"], pa.int32()),
            "source": pa.array(sources, pa.string()).dictionary_encode(),
            "frame": pa.array(arrays["frame"], pa.int32()),
            **{k: pa.array(arrays[k], pa.float64()) for k in ("x", "y", "vx", "vy")},
        }
    )
    metadata = {b"stats": json.dumps(stats).encode(), b"homography": json.dumps(homography.tolist()).encode()}
    return table.replace_schema_metadata(metadata)


def _table_to_scene(name: str, table: pa.Table, fps: float, image_path: str) -> Scene:
    meta = table.schema.metadata
    stats = json.loads(meta[b"stats"])
    homography = np.array(json.loads(meta[b"homography"]))
    ped = table.column("pedestrian_index").to_numpy().astype(np.int64)
    frame = table.column("frame").to_numpy().astype(np.int64)
    positions = np.column_stack([table.column("x").to_numpy(), table.column("y").to_numpy()])
    velocities = np.column_stack([table.column("vx").to_numpy(), table.column("vy").to_numpy()])
    num_peds = int(stats["kept_pedestrians"])
    counts = np.bincount(ped, minlength=num_peds)
    track_offsets = np.concatenate([[0], np.cumsum(counts)])
    starts = frame[track_offsets[:-1]] if num_peds else np.zeros(0, np.int64)
    num_frames = int(stats["num_frames"])
    order = np.argsort(frame, kind="stable")
    frame_offsets = np.concatenate([[0], np.cumsum(np.bincount(frame, minlength=num_frames))])
    ids = table.column("pedestrian_id").to_numpy()[track_offsets[:-1]] if num_peds else np.zeros(0)
    sources = tuple(str(v) for v in table.column("source").take(pa.array(track_offsets[:-1])).to_pylist())
    segments = stats["segments"]
    data_end = np.array([segments[src][1] for src in sources], dtype=np.int64)
    return Scene(
        name=name,
        fps=fps,
        num_frames=num_frames,
        pedestrian_ids=ids.astype(np.int64),
        sources=sources,
        track_offsets=track_offsets,
        start_frames=starts,
        positions=positions,
        velocities=velocities,
        frame_offsets=frame_offsets,
        frame_order=order,
        sample_pedestrian=ped,
        data_end_frames=data_end,
        homography=homography,
        image_path=image_path,
        stats=stats,
    )


def write_parquet_atomic(table: pa.Table, path: Path) -> None:
    """Write a Parquet file through a temporary file and a rename, so readers never see half of it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        pq.write_table(table, tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def scene_cache_path(name: str, data_cfg: DataConfig) -> Path:
    """Where the processed scene lives; the name carries the hash of its inputs and config."""
    if name not in data_cfg.scenes:
        raise KeyError(f"unknown scene {name!r}; configured scenes: {', '.join(sorted(data_cfg.scenes))}")
    key = _scene_key(name, data_cfg.scenes[name], data_cfg)
    return Path(data_cfg.cache_dir) / "scenes" / f"{name}-{key}.parquet"


def load_scene(name: str, data_cfg: DataConfig) -> Scene:
    """Load a processed scene from the cache, building (and caching) it first if needed."""
    path = scene_cache_path(name, data_cfg)
    if not path.exists():
        write_parquet_atomic(build_scene_table(name, data_cfg.scenes[name], data_cfg), path)
    image_rel = data_cfg.scenes[name].image
    image = str(Path(data_cfg.ucy_dir) / image_rel) if image_rel else ""  # "": a plain top-down canvas
    return _table_to_scene(name, pq.read_table(path), data_cfg.fps, image)
