from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

from distributed_irl.cli import main
from distributed_irl.config import CleaningConfig, DataConfig
from distributed_irl.data.scenes import load_scene, scene_cache_path
from distributed_irl.data.tracks import (
    Track,
    clean_tracks,
    densify,
    load_homography,
    metres_to_pixels,
    pixels_to_metres,
)
from distributed_irl.data.vsp import Spline, parse_vsp

REPO = Path(__file__).resolve().parents[2]
PAPER_COUNTS = {"students001": 365, "students003": 341, "zara": 443}


def test_densify_passes_through_control_points_at_every_frame() -> None:
    spline = Spline(
        xy=np.array([[0.0, 0.0], [10.0, 5.0], [12.0, 30.0], [40.0, 31.0]]),
        frame=np.array([3, 20, 31, 90]),
        gaze_deg=np.zeros(4),
    )
    frames, xy = densify(spline)
    np.testing.assert_array_equal(frames, np.arange(3, 91))
    np.testing.assert_allclose(xy[spline.frame - 3], spline.xy, atol=1e-12)
    # Monotone interpolation: no overshoot beyond the control points' range on any axis.
    assert xy[:, 0].min() >= -1e-9 and xy[:, 0].max() <= 40 + 1e-9


def test_densify_two_points_is_a_line() -> None:
    spline = Spline(xy=np.array([[0.0, 0.0], [4.0, 8.0]]), frame=np.array([0, 4]), gaze_deg=np.zeros(2))
    _, xy = densify(spline)
    np.testing.assert_allclose(xy, [[0, 0], [1, 2], [2, 4], [3, 6], [4, 8]])


@pytest.mark.parametrize("name", ["students_H_yamaguchi_rowcol_to_m.txt", "zara_H_yamaguchi_rowcol_to_m.txt"])
def test_homography_round_trip_and_right_handed(name: str) -> None:
    homography = load_homography(REPO / "data" / "ucy" / "homography" / name)
    pixels = np.random.default_rng(1).uniform([-360, -288], [360, 288], size=(200, 2))
    metres = pixels_to_metres(pixels, homography)
    np.testing.assert_allclose(metres_to_pixels(metres, homography), pixels, atol=1e-6)
    # Right-handed world: a counter-clockwise turn in the image stays counter-clockwise.
    tri = pixels_to_metres(np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]]), homography)
    ex, ey = tri[1] - tri[0], tri[2] - tri[0]
    assert ex[0] * ey[1] - ex[1] * ey[0] > 0


def test_zara_matrix_reproduces_yamaguchi_obsmat_point() -> None:
    # zara01 obsmat: (row, col) = (288 - y, x + 360) through the matrix, axes swapped to be right-handed.
    homography = load_homography(REPO / "data" / "ucy" / "homography" / "zara_H_yamaguchi_rowcol_to_m.txt")
    (x_m, y_m) = pixels_to_metres(np.array([[0.0, 0.0]]), homography)[0]
    row, col = 288.0, 360.0
    expected_first = homography[0, 0] * row + homography[0, 1] * col + homography[0, 2]
    expected_second = homography[1, 0] * row + homography[1, 1] * col + homography[1, 2]
    assert (x_m, y_m) == pytest.approx((expected_second, expected_first))


def _track(frames: np.ndarray, xy: np.ndarray) -> Track:
    return Track("test", 1, frames, xy)


def test_cleaning_rules_count_what_they_remove() -> None:
    t = np.arange(0, 251)
    walk = np.column_stack([t * 0.04, np.zeros_like(t, dtype=float)])  # 1 m/s for 10 s
    tracks = [
        _track(t, walk),  # kept
        _track(t, walk + [0.0, 5.0]),  # kept, far from the others
        _track(t, walk + [100.0, 0.0]),  # outside the ROI
        _track(t, np.column_stack([0.2 * (t % 2), np.full(len(t), 2.0)])),  # jitters at 5 m/s: anomaly
        _track(t[:50], walk[:50] + [0.0, 10.0]),  # 2 s: too short
        _track(t[:200], walk[:200] + [0.0, 0.1]),  # 0.1 m from track 0, shorter: collision
    ]
    kept, removed = clean_tracks(tracks, (-1.0, -1.0, 20.0, 20.0), CleaningConfig(min_duration_s=6.0), fps=25.0)
    assert kept == [0, 1]
    assert removed == {"roi": 1, "anomaly": 1, "too_short": 1, "collision": 1}


def test_real_scenes_counts_speeds_and_info(data_cfg: DataConfig, capsys: pytest.CaptureFixture[str]) -> None:
    assert (
        main(
            [
                "data",
                "info",
                "--json",
                "--config",
                str(REPO / "configs" / "base.yaml"),
                f"data.cache_dir={data_cfg.cache_dir}",
            ]
        )
        == 0
    )
    info = {s["scene"]: s for s in json.loads(capsys.readouterr().out)}
    for name, paper in PAPER_COUNTS.items():
        scene = load_scene(name, data_cfg)
        stats = info[name]
        assert stats["kept_pedestrians"] == scene.num_pedestrians
        assert stats["raw_pedestrians"] - sum(stats["removed"].values()) == scene.num_pedestrians
        assert abs(scene.num_pedestrians - paper) <= 0.1 * paper, (name, scene.num_pedestrians, paper)
        # Homography sanity: walking people move at a human pace.
        assert 0.7 <= stats["mean_walking_speed_mps"] <= 1.6
        speeds = np.linalg.norm(scene.velocities, axis=1)
        assert np.percentile(speeds, 99) < 2.5
    assert info["students001"]["raw_pedestrians"] == 415 and info["zara"]["raw_pedestrians"] == 489
    assert info["zara"]["num_frames"] > info["students003"]["num_frames"]  # zara01-03 concatenated


def test_scene_arrays_are_consistent(data_cfg: DataConfig) -> None:
    scene = load_scene("zara", data_cfg)
    assert len(set(scene.sources)) == 3 and len(set(scene.pedestrian_ids.tolist())) == scene.num_pedestrians
    frames, positions, _ = scene.track(5)
    # The frame-major view holds the same samples as the pedestrian-major one.
    f = frames[len(frames) // 2]
    rows = scene.frame_order[scene.frame_offsets[f] : scene.frame_offsets[f + 1]]
    mine = rows[scene.sample_pedestrian[rows] == 5]
    np.testing.assert_array_equal(scene.positions[mine[0]], positions[len(frames) // 2])
    # Tracks come from the raw control points: the first one is where the spline starts.
    homography = scene.homography
    spline = parse_vsp(REPO / "data" / "ucy" / "raw_vsp" / "crowds_zara01.vsp").splines[scene.pedestrian_ids[0] - 1]
    np.testing.assert_allclose(scene.track(0)[1][0], pixels_to_metres(spline.xy[:1], homography)[0], atol=1e-9)


def test_cache_is_reused_and_keyed_by_config(data_cfg: DataConfig) -> None:
    load_scene("students003", data_cfg)
    start = time.perf_counter()
    load_scene("students003", data_cfg)
    assert time.perf_counter() - start < 1.0
    other = DataConfig(
        ucy_dir=data_cfg.ucy_dir, cache_dir=data_cfg.cache_dir, cleaning=CleaningConfig(min_duration_s=3.0)
    )
    assert scene_cache_path("students003", other) != scene_cache_path("students003", data_cfg)


@pytest.mark.parametrize(
    ("matrix", "fragment"),
    [
        ("1 0 0\n0 1 0\n0 0 0\n", "singular homography (rank 2,"),
        ("1 2 3\n2 4 6\n0 0 1\n", "singular homography (rank 2,"),
        ("0.02 0 0\n0 0.02 0\n0.01 0 -1\n", "sends part of the 720x576 image to infinity"),
        ("1 0 0\n0 1 0\n", "expected a finite 3x3 matrix"),
    ],
)
def test_a_homography_that_cannot_be_right_is_refused(tmp_path: Path, matrix: str, fragment: str) -> None:
    path = tmp_path / "H.txt"
    path.write_text(matrix)
    with pytest.raises(ValueError) as info:
        load_homography(path)
    assert str(info.value).startswith(f"{path}: ") and fragment in str(info.value)


def _scene_files(tmp_path: Path, vsp: str, homography: str = "0.02 0 0\n0 0.02 0\n0 0 1\n") -> list[str]:
    """A scene `mine` of its own: its vsp, a homography and the config overrides that register it."""
    (tmp_path / "mine.vsp").write_text(vsp)
    (tmp_path / "H.txt").write_text(homography)
    return [
        f"data.ucy_dir={tmp_path}",
        f"data.cache_dir={tmp_path / 'cache'}",
        "data.scenes.mine={vsp_files: [mine.vsp], homography: H.txt, image: none.png, roi: [0, 0, 20, 20]}",
    ]


def test_a_scene_left_without_pedestrians_fails_and_caches_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # One pedestrian, 4 s long: the 6 s minimum duration removes it.
    overrides = _scene_files(tmp_path, "1\n2\n0 0 0 0\n100 0 100 0\n")
    assert main(["data", "info", "--scenes", "mine", *overrides]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "scene 'mine': no pedestrian is left after cleaning" in err, err
    assert "too_short 1" in err
    assert not (tmp_path / "cache").exists() or not list((tmp_path / "cache").rglob("*.parquet"))



def test_overrides_after_scene_names_are_overrides(data_cfg: DataConfig, capsys: pytest.CaptureFixture[str]) -> None:
    paths = [f"data.ucy_dir={data_cfg.ucy_dir}", f"data.cache_dir={data_cfg.cache_dir}"]
    assert main(["data", "info", "--json", "--scenes", "students003", "data.cleaning.min_duration_s=30", *paths]) == 0
    (stats,) = json.loads(capsys.readouterr().out)
    assert stats["scene"] == "students003" and stats["removed"]["too_short"] > 25  # 30 s, not the default 6 s
