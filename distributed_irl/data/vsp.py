"""Parser for UCY "Crowds by Example" `.vsp` spline annotations (format: data/ucy/README.md).

Pure parsing: no densification, no units. Any malformed input raises `VspFormatError` with
one line naming the file and the 1-based line number.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


class VspFormatError(ValueError):
    """A .vsp file does not follow the format; the message is `file:line: what is wrong`."""


MAX_FRAME = 25 * 3600 * 6
"""Largest frame number accepted: 6 hours of 25 fps video (UCY's longest file has 9,000 frames). A typo
beyond it would make a scene of days, and gigabytes of dense tracks."""
MAX_PIXEL = 1e5
"""Largest |x| or |y| accepted, in pixels (the frames are 720x576): anything beyond is a typo."""


@dataclass(frozen=True)
class Spline:
    """One annotated pedestrian: control points in vsp pixels (origin at the image centre, y up).

    Attributes:
        xy: (K, 2) float64 pixel positions (x right, y up).
        frame: (K,) int64 video frames (25 fps), strictly increasing.
        gaze_deg: (K,) float64 gaze in degrees (0 = image up, counter-clockwise positive).
    """

    xy: np.ndarray
    frame: np.ndarray
    gaze_deg: np.ndarray


@dataclass(frozen=True)
class CylinderObstacle:
    """A timed static obstacle of students003 (people standing in groups), in vsp pixels."""

    centre_xy: tuple[float, float]
    radius_px: float
    kind: int
    obstacle_id: int
    start_frame: int
    end_frame: int


@dataclass(frozen=True)
class VspFile:
    """Everything a .vsp file holds: splines plus the optional static-obstacle section."""

    splines: tuple[Spline, ...]
    line_obstacles: np.ndarray
    """(L, 5) float64 rows x1 y1 x2 y2 type (empty when the file has no obstacle section)."""
    cylinders: tuple[CylinderObstacle, ...]


class _Lines:
    """Cursor over the file's lines that strips comments and reports positions."""

    def __init__(self, path: Path, text: str) -> None:
        self.path = path
        self.lines = text.splitlines()
        self.index = 0

    def error(self, message: str, line: int | None = None) -> VspFormatError:
        return VspFormatError(f"{self.path}:{line if line is not None else self.index}: {message}")

    def lines_left(self) -> int:
        return len(self.lines) - self.index

    def count(self, what: str, lines_each: int) -> int:
        """A non-negative count of items that take `lines_each` lines each, bounded by the lines left."""
        (value,) = self.ints(what, 1)
        if value < 0:
            raise self.error(f"negative {what}: {value}")
        if value * lines_each > self.lines_left():
            raise self.error(f"{what} is {value}, but only {self.lines_left()} line(s) follow")
        return value

    def at_end(self) -> bool:
        return all(not line.strip() for line in self.lines[self.index :])

    def next_fields(self, what: str, parens: bool = False) -> list[str]:
        if self.index >= len(self.lines):
            raise self.error(f"file ends early after this line: expected {what}", len(self.lines))
        raw = self.lines[self.index]
        self.index += 1
        body = raw.split(" - ", 1)[0]
        if parens:  # the cylinder lines of students003 put their comments in parentheses
            body = body.split("(", 1)[0]
        fields = body.split()
        if not fields:
            raise self.error(f"empty line, expected {what}")
        return fields

    def ints(self, what: str, count: int, parens: bool = False) -> list[int]:
        fields = self.next_fields(what, parens)
        if len(fields) != count:
            raise self.error(f"expected {count} value(s) for {what}, got {len(fields)}")
        try:
            return [int(f) for f in fields]
        except ValueError:
            raise self.error(f"non-integer value in {what}: {' '.join(fields)!r}") from None

    def floats(self, what: str, count: int, parens: bool = False) -> list[float]:
        fields = self.next_fields(what, parens)
        if len(fields) != count:
            raise self.error(f"expected {count} value(s) for {what}, got {len(fields)}")
        try:
            values = [float(f) for f in fields]
        except ValueError:
            raise self.error(f"non-numeric value in {what}: {' '.join(fields)!r}") from None
        if not np.all(np.isfinite(values)):
            raise self.error(f"non-finite value in {what}")
        return values


def _parse_spline(cursor: _Lines, number: int) -> Spline:
    num_points = cursor.count(f"the control-point count of spline {number}", 1)
    if num_points < 2:
        raise cursor.error(f"spline {number} has {num_points} control point(s); at least 2 are needed")
    rows = np.empty((num_points, 4), dtype=np.float64)
    for k in range(num_points):
        fields = cursor.next_fields(f"control point {k + 1} of {num_points} of spline {number}")
        if len(fields) != 4:
            raise cursor.error(
                f"control point {k + 1} of spline {number}: expected 4 values (x y frame gaze), got {len(fields)}"
            )
        try:
            x, y, gaze = float(fields[0]), float(fields[1]), float(fields[3])
            frame = int(fields[2])
        except ValueError:
            raise cursor.error(f"non-numeric value in control point of spline {number}: {' '.join(fields)!r}") from None
        if not np.all(np.isfinite((x, y, gaze))):
            raise cursor.error(f"non-finite value in control point of spline {number}")
        if max(abs(x), abs(y)) > MAX_PIXEL:
            raise cursor.error(f"spline {number}: position ({x:g}, {y:g}) px lies beyond +-{MAX_PIXEL:g} px")
        if not 0 <= frame <= MAX_FRAME:
            raise cursor.error(f"spline {number}: frame {frame} outside [0, {MAX_FRAME}] (6 h at 25 fps)")
        if k > 0 and frame <= rows[k - 1, 2]:
            raise cursor.error(f"spline {number}: frame {frame} does not increase (previous {int(rows[k - 1, 2])})")
        rows[k] = (x, y, frame, gaze)
    return Spline(xy=rows[:, :2].copy(), frame=rows[:, 2].astype(np.int64), gaze_deg=rows[:, 3].copy())


def _parse_obstacles(cursor: _Lines) -> tuple[np.ndarray, tuple[CylinderObstacle, ...]]:
    num_lines = cursor.count("the number of line obstacles", 1)
    segments = np.array([cursor.floats("a line obstacle (x1 y1 x2 y2 type)", 5) for _ in range(num_lines)])
    num_cylinders = cursor.count("the number of cylinder obstacles", 3)
    cylinders = []
    for _ in range(num_cylinders):
        cx, cy = cursor.floats("a cylinder centre (cx cy)", 2, parens=True)
        radius, kind, obstacle_id = cursor.floats("a cylinder (radius type id)", 3, parens=True)
        start, end = cursor.ints("a cylinder's start and end frames", 2, parens=True)
        cylinders.append(CylinderObstacle((cx, cy), radius, int(kind), int(obstacle_id), start, end))
    return segments.reshape(num_lines, 5), tuple(cylinders)


def parse_vsp(path: str | Path) -> VspFile:
    """Parse a .vsp file (CRLF or LF, comments after " - ").

    Raises:
        VspFormatError: truncated file, non-numeric value, wrong point count or decreasing frames,
            with the file and line in the message.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="ascii")
    except UnicodeDecodeError as exc:
        raise VspFormatError(f"{path}:1: not an ASCII text file ({exc.reason})") from None
    except OSError as exc:
        raise VspFormatError(f"{path}: cannot read ({exc.strerror})") from None
    cursor = _Lines(path, text)
    num_splines = cursor.count("the number of splines", 3)  # a count line and at least 2 points each
    splines = tuple(_parse_spline(cursor, i + 1) for i in range(num_splines))
    segments: np.ndarray = np.zeros((0, 5))
    cylinders: tuple[CylinderObstacle, ...] = ()
    if not cursor.at_end():
        segments, cylinders = _parse_obstacles(cursor)
    if not cursor.at_end():
        raise cursor.error("unexpected content after the last section", cursor.index + 1)
    return VspFile(splines=splines, line_obstacles=segments, cylinders=cylinders)
