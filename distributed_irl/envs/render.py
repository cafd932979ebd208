"""Top-down drawings of a crowd episode (OpenCV) and writing them as MP4 or GIF."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from distributed_irl.data.scenes import Scene
from distributed_irl.data.tracks import IMAGE_HEIGHT_PX, IMAGE_WIDTH_PX, pixels_to_metres
from distributed_irl.envs.rollouts import select
from distributed_irl.envs.simulator import CrowdCore, CrowdState

PIXELS_PER_METRE = 32.0
_MARGIN_M = 0.5
_COLOURS = {  # BGR-free: frames are RGB
    "pedestrian": (40, 110, 230),
    "agent": (230, 60, 40),
    "ghost": (250, 250, 250),
    "goal": (40, 200, 60),
    "trail": (230, 150, 40),
}


class SceneRenderer:
    """Draws frames of a scene in its metric world frame, over the reference image warped top-down."""

    def __init__(self, scene: Scene, with_image: bool = True) -> None:
        self.scene = scene
        lo = scene.positions.min(axis=0) - _MARGIN_M
        hi = scene.positions.max(axis=0) + _MARGIN_M
        self.origin = lo
        self.size = (int(np.ceil((hi[0] - lo[0]) * PIXELS_PER_METRE)), int(np.ceil((hi[1] - lo[1]) * PIXELS_PER_METRE)))
        self.background = self._warp_background(scene.image_path if with_image else None)
        self.trail: list[np.ndarray] = []

    def to_canvas(self, xy: np.ndarray) -> np.ndarray:
        """(K, 2) metres -> (K, 2) int canvas pixels (x right, y up on screen)."""
        u = (xy[:, 0] - self.origin[0]) * PIXELS_PER_METRE
        v = self.size[1] - (xy[:, 1] - self.origin[1]) * PIXELS_PER_METRE
        return np.stack([u, v], axis=1).round().astype(np.int32)

    def _warp_background(self, image_path: str | Path | None) -> np.ndarray:
        width, height = self.size
        plain = np.full((height, width, 3), 235, dtype=np.uint8)
        if not image_path or not Path(image_path).exists():
            return plain
        image = cv2.imread(str(image_path))
        if image is None:
            return plain
        image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
        # Four image corners (inset a little: the perspective map is wild at the far edge) give the
        # projective map from image (col, row) to canvas pixels.
        inset = 4.0
        corners_px = np.array(
            [
                [inset, inset],
                [IMAGE_WIDTH_PX - inset, inset],
                [IMAGE_WIDTH_PX - inset, IMAGE_HEIGHT_PX - inset],
                [inset, IMAGE_HEIGHT_PX - inset],
            ]
        )
        vsp = np.stack([corners_px[:, 0] - IMAGE_WIDTH_PX / 2, IMAGE_HEIGHT_PX / 2 - corners_px[:, 1]], axis=1)
        canvas = self.to_canvas(pixels_to_metres(vsp, self.scene.homography)).astype(np.float32)
        matrix = cv2.getPerspectiveTransform(corners_px.astype(np.float32), canvas)
        warped = cv2.warpPerspective(image, matrix, (width, height), borderValue=(235, 235, 235))
        return cv2.addWeighted(warped, 0.6, plain, 0.4, 0.0)

    def draw(self, core: CrowdCore, state: CrowdState, index: int = 0) -> np.ndarray:
        """An RGB frame (H, W, 3) uint8 of episode `index`: pedestrians, agent, goal and ghost."""
        frame = self.background.copy()
        radius = max(2, int(round(0.5 * core.env_cfg.pedestrian_diameter_m * PIXELS_PER_METRE)))
        ped_pos, _, mask = core.crowd_at(select(state, np.array([index])))
        for u, v in self.to_canvas(ped_pos[0][mask[0]]):
            cv2.circle(frame, (int(u), int(v)), radius, _COLOURS["pedestrian"], -1, cv2.LINE_AA)
        self.trail.append(state.pos[index].copy())
        if len(self.trail) > 1:
            cv2.polylines(frame, [self.to_canvas(np.array(self.trail))], False, _COLOURS["trail"], 1, cv2.LINE_AA)
        ghost = core.ground_truth_position(state)[index : index + 1]
        (gu, gv), (au, av), (ou, ov) = self.to_canvas(
            np.concatenate([ghost, state.pos[index : index + 1], state.goal[index : index + 1]])
        )
        cv2.circle(frame, (int(gu), int(gv)), radius, _COLOURS["ghost"], 1, cv2.LINE_AA)
        cv2.drawMarker(frame, (int(ou), int(ov)), _COLOURS["goal"], cv2.MARKER_CROSS, 3 * radius, 2)
        cv2.circle(frame, (int(au), int(av)), radius, _COLOURS["agent"], -1, cv2.LINE_AA)
        tip = state.pos[index] + 2.5 * 0.5 * core.env_cfg.pedestrian_diameter_m * np.array(
            [np.cos(state.heading[index]), np.sin(state.heading[index])]
        )
        (tu, tv) = self.to_canvas(tip[None])[0]
        cv2.line(frame, (int(au), int(av)), (int(tu), int(tv)), _COLOURS["agent"], 2, cv2.LINE_AA)
        label = (
            f"{self.scene.name}  pedestrian {int(state.pedestrian[index])}  t = {state.step[index] * core.dt:5.2f} s"
        )
        cv2.putText(frame, label, (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (20, 20, 20), 1, cv2.LINE_AA)
        return frame

    def reset_trail(self) -> None:
        self.trail = []


VIDEO_SUFFIXES = (".mp4", ".gif")


def check_video_path(path: str | Path) -> Path:
    """The output path of a video, refused up front unless it ends in .mp4 or .gif."""
    path = Path(path)
    if path.suffix.lower() not in VIDEO_SUFFIXES:
        raise ValueError(f"{path}: unsupported video format {path.suffix!r} (use .mp4 or .gif)")
    if path.is_dir():
        raise ValueError(f"{path}: is a folder; name the video file")
    return path


def write_video(frames: Sequence[np.ndarray], path: str | Path, fps: float) -> Path:
    """Write RGB frames as MP4 (OpenCV, mp4v) or GIF (Pillow), chosen by the file suffix."""
    path = check_video_path(path)
    if not frames:
        raise ValueError(f"{path}: no frames to write")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    if path.suffix.lower() == ".gif":
        from PIL import Image

        images = [Image.fromarray(f) for f in frames]
        images[0].save(tmp, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    else:
        height, width = frames[0].shape[:2]
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter.fourcc(*"mp4v"), fps, (width, height))
        if not writer.isOpened():
            raise ValueError(f"{path}: OpenCV cannot open an MP4 writer here")
        for f in frames:
            writer.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
        writer.release()
    tmp.replace(path)
    return path
