from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from distributed_irl.data.vsp import VspFormatError, parse_vsp

GOOD = (
    "2 - the number of splines\r\n"
    "3 - Num of control points\r\n"
    "10.000000 -20.000000 0 91.5 - (2D point, m_id)\r\n"
    "12.000000 -18.000000 25 90.0 - (2D point, m_id)\r\n"
    "-14.500000 -16.000000 50 -79.695152 - (2D point, m_id)\r\n"
    "2 - Num of control points\r\n"
    "0.000000 0.000000 100 0\r\n"
    "1.000000 1.000000 110 0\r\n"
)


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "scene.vsp"
    path.write_bytes(text.encode("ascii"))
    return path


def test_parses_known_values_crlf_and_comments(tmp_path: Path) -> None:
    vsp = parse_vsp(write(tmp_path, GOOD))
    assert len(vsp.splines) == 2
    first = vsp.splines[0]
    np.testing.assert_array_equal(first.xy, [[10, -20], [12, -18], [-14.5, -16]])
    np.testing.assert_array_equal(first.frame, [0, 25, 50])
    np.testing.assert_allclose(first.gaze_deg, [91.5, 90.0, -79.695152])
    np.testing.assert_array_equal(vsp.splines[1].frame, [100, 110])  # no comment: 4 bare tokens
    assert vsp.line_obstacles.shape == (0, 5) and vsp.cylinders == ()


def test_obstacle_section_with_parenthesised_comments(tmp_path: Path) -> None:
    text = GOOD + (
        "1 - number of line obstacles\r\n"
        "1.0 2.0 3.0 4.0 0 - left(x,y) right(x,y), type\r\n"
        "1 - number of cylinder obstacles\r\n"
        "136.000000 -270.000000 (center)\r\n"
        "20.000000 2 0 (radius, type, id)\r\n"
        "0 0 (start and end time)\r\n"
    )
    vsp = parse_vsp(write(tmp_path, text))
    np.testing.assert_array_equal(vsp.line_obstacles, [[1, 2, 3, 4, 0]])
    (cylinder,) = vsp.cylinders
    assert cylinder.centre_xy == (136.0, -270.0) and cylinder.radius_px == 20.0 and cylinder.end_frame == 0


def test_real_files_match_documented_counts() -> None:
    root = Path(__file__).resolve().parents[2] / "data" / "ucy" / "raw_vsp"
    expected = {"students001": (415, 6173), "students003": (434, 5779), "crowds_zara01": (148, 1520)}
    for name, (splines, points) in expected.items():
        vsp = parse_vsp(root / f"{name}.vsp")
        assert len(vsp.splines) == splines
        assert sum(len(s.frame) for s in vsp.splines) == points
    assert len(parse_vsp(root / "students003.vsp").cylinders) == 33


@pytest.mark.parametrize(
    ("text", "line", "fragment"),
    [
        (GOOD.rsplit("\r\n", 2)[0] + "\r\n", 6, "is 2, but only 1 line(s) follow"),  # truncated: a point missing
        (GOOD.replace("3 - Num", "1000000000000 - Num"), 2, "only 6 line(s) follow"),  # no allocation of TiBs
        ("-1 - the number of splines\r\n", 1, "negative the number of splines"),
        (GOOD.replace("10.000000 -20.000000 0 ", "10.000000 -20.000000 -5 "), 3, "frame -5 outside [0, 540000]"),
        (GOOD.replace("1.000000 1.000000 110 0", "1.000000 1.000000 20000000 0"), 8, "frame 20000000 outside"),
        (GOOD.replace("10.000000 -20.000000 0", "1e9 -20.000000 0"), 3, "beyond +-100000 px"),
        (GOOD + "-1 - line obstacles\r\n", 9, "negative the number of line obstacles"),
        (GOOD + "0 - line obstacles\r\n5 - cylinders\r\n", 10, "is 5, but only 0 line(s) follow"),
        (GOOD.replace("12.000000 -18.000000", "12.0O0000 -18.000000"), 4, "non-numeric"),
        (GOOD.replace("3 - Num", "4 - Num"), 6, "expected 4 values"),  # count says 4, the next block follows
        (GOOD.replace("12.000000 -18.000000 25", "12.000000 -18.000000 0"), 4, "does not increase"),
        (GOOD.replace("0.000000 0.000000 100 0", "0.000000 0.000000 100"), 7, "expected 4 values"),
        ("two - the number of splines\r\n", 1, "non-integer"),
        (GOOD + "garbage\r\n", 9, "non-integer"),
    ],
)
def test_malformed_files_name_file_and_line(tmp_path: Path, text: str, line: int, fragment: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(VspFormatError) as info:
        parse_vsp(path)
    message = str(info.value)
    assert message.startswith(f"{path}:{line}: "), message
    assert fragment in message
    assert "\n" not in message
