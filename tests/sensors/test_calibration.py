"""Calibration on images rendered with KNOWN intrinsics, distortion and pose (tests/sensors/synthetic.py).

The intrinsics found from the rendered chessboard feed the top-view calibration, as on a real site, so the pose
and pixel -> floor figures below carry the intrinsics' error too.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from sensors.calibration import (
    BoardSpec,
    CalibrationError,
    IntrinsicCalibration,
    MarkerSurvey,
    SurveyedMarker,
    calibrate_intrinsics,
    calibrate_top_view,
    list_images,
    load_intrinsics,
    load_markers,
    load_top_view,
)
from server.cli import main as cli
from tests.sensors.synthetic import board_views, charuco_texture, chessboard_texture, floor_texture, render_plane, rot

SIZE = (640, 640)
K_TRUE = np.array([[560.0, 0, 322.3], [0, 562.5, 317.8], [0, 0, 1]])
DIST_TRUE = np.array([-0.12, 0.05, 0.0008, -0.0005, 0.0])
SQUARES, SQUARE_M = (9, 7), 0.03
# the top camera: 3 m over the floor, turned 7 deg and tilted a few degrees off straight down
R_TOP = rot("z", 7) @ np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]]) @ rot("x", 4) @ rot("y", -3)
T_TOP = np.array([0.05, -0.08, 3.0])
ARENA = (-1.5, 1.5, -1.5, 1.5)
MARKER_M, DICT = 0.2, "DICT_4X4_50"
MARKER_XY = [(-1.2, -1.2), (0.0, -1.2), (1.2, -1.2), (-1.2, 0.0), (0.3, 0.2), (1.2, 0.0), (-1.2, 1.2), (0.0, 1.2),
             (1.2, 1.2)]


def _write(folder: Path, images: list[np.ndarray]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for i, img in enumerate(images):
        cv2.imwrite(str(folder / f"view_{i:02d}.png"), img)
    return folder


@pytest.fixture(scope="module")
def chessboard_dir(tmp_path_factory) -> Path:
    tex, A = chessboard_texture(SQUARES, SQUARE_M)
    center = np.array([(SQUARES[0] - 2) * SQUARE_M / 2, (SQUARES[1] - 2) * SQUARE_M / 2, 0.0])
    views = board_views(center, 10, 0.42, seed=1)
    return _write(tmp_path_factory.mktemp("chess"), [render_plane(tex, A, K_TRUE, DIST_TRUE, R, t, SIZE, seed=i)
                                                       for i, (R, t) in enumerate(views)])


@pytest.fixture(scope="module")
def intrinsics_file(chessboard_dir: Path, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("cal") / "intrinsics.yaml"
    rc = cli(["calibrate", "intrinsics", "--images", str(chessboard_dir), "--board", "chessboard", "--squares",
              f"{SQUARES[0]}x{SQUARES[1]}", "--square-mm", str(SQUARE_M * 1000), "--out", str(out)])
    assert rc == 0
    return out


@pytest.fixture(scope="module")
def floor(tmp_path_factory):
    marks = [(i, x, y, (math.pi / 2) * (i % 4)) for i, (x, y) in enumerate(MARKER_XY)]
    tex, A, placed = floor_texture(marks, MARKER_M, DICT, (-2.2, 2.2, -2.2, 2.2))
    folder = tmp_path_factory.mktemp("floor")
    image = folder / "floor.png"
    cv2.imwrite(str(image), render_plane(tex, A, K_TRUE, DIST_TRUE, R_TOP, T_TOP, SIZE, seed=7))
    survey = {"dictionary": DICT, "marker_size_m": MARKER_M,
              "markers": [{"id": i, "x": x, "y": y, "yaw": yaw} for i, x, y, yaw in placed]}
    markers = folder / "markers.yaml"
    markers.write_text(yaml.safe_dump(survey))
    return image, markers, survey


def _survey_file(tmp_path: Path, survey: dict, **changes) -> Path:
    path = tmp_path / "markers_changed.yaml"
    path.write_text(yaml.safe_dump({**survey, **changes}))
    return path


# ---- intrinsics ------------------------------------------------------------------------------------------------
def test_chessboard_intrinsics_within_one_percent(intrinsics_file: Path):
    intr = load_intrinsics(intrinsics_file)
    assert (intr.width, intr.height) == SIZE
    rel = np.abs(intr.K - K_TRUE)[[0, 1, 0, 1], [0, 1, 2, 2]] / K_TRUE[[0, 1], [0, 1]].mean()
    assert rel.max() < 0.01, (intr.K, rel)
    assert intr.rms_px < 0.3
    # the distortion model as a whole: pixels over the image undistort to where the true model puts them
    grid = np.stack(np.meshgrid(np.linspace(20, 620, 13), np.linspace(20, 620, 13)), -1).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    ours = cv2.undistortPoints(grid, intr.K, intr.dist, P=K_TRUE, criteria=crit).reshape(-1, 2)
    truth = cv2.undistortPoints(grid, K_TRUE, DIST_TRUE, P=K_TRUE, criteria=crit).reshape(-1, 2)
    assert np.abs(ours - truth).max() < 1.0


def test_charuco_intrinsics_within_one_percent(tmp_path: Path):
    board = BoardSpec("charuco", (7, 5), 0.04, 0.03, "DICT_5X5_100")
    tex, A = charuco_texture(board.charuco_board())
    center = np.array([7 * 0.04 / 2, 5 * 0.04 / 2, 0.0])
    views = board_views(center, 7, 0.5, seed=2)
    folder = _write(tmp_path / "charuco", [render_plane(tex, A, K_TRUE, DIST_TRUE, R, t, SIZE, seed=i)
                                           for i, (R, t) in enumerate(views)])
    intr, used = calibrate_intrinsics(list_images(folder), board)
    assert used == 7
    assert np.abs(intr.K - K_TRUE).max() / K_TRUE[0, 0] < 0.01, intr.K


# ---- the top camera ------------------------------------------------------------------------------------------
def test_top_view_pose_and_floor_mapping(floor, intrinsics_file: Path, tmp_path: Path, capsys):
    image, markers, _ = floor
    out = tmp_path / "top_view.yaml"
    assert cli(["calibrate", "top-view", "--image", str(image), "--markers", str(markers), "--intrinsics",
                str(intrinsics_file), "--out", str(out)]) == 0
    assert "9 markers" in capsys.readouterr().out
    cal = load_top_view(out)
    assert np.linalg.norm(cal.t_wc - T_TOP) < 0.01, cal.t_wc
    angle = math.degrees(math.acos(np.clip((np.trace(cal.R_wc.T @ R_TOP) - 1) / 2, -1, 1)))
    assert angle < 0.5, angle

    # pixel -> floor over the whole arena: where the TRUE camera sees each floor point (raw, distorted pixel),
    # undistorted with the calibrated intrinsics, then projected with the calibrated camera / the homography
    xs = np.linspace(ARENA[0], ARENA[1], 16)
    floor_xy = np.stack(np.meshgrid(xs, xs), -1).reshape(-1, 2)
    rvec, _ = cv2.Rodrigues(R_TOP.T)
    raw, _ = cv2.projectPoints(np.c_[floor_xy, np.zeros(len(floor_xy))], rvec, -R_TOP.T @ T_TOP, K_TRUE, DIST_TRUE)
    raw = raw.reshape(-1, 2)
    seen = ((raw[:, 0] >= 0) & (raw[:, 0] <= SIZE[0] - 1) & (raw[:, 1] >= 0) & (raw[:, 1] <= SIZE[1] - 1))
    assert seen.mean() > 0.9, seen.mean()  # the camera sees (nearly) all of the arena: the check covers it
    raw, floor_xy = raw[seen], floor_xy[seen]
    i = cal.intrinsics
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    und = cv2.undistortPoints(raw.reshape(-1, 1, 2), i.K, i.dist, P=i.K, criteria=crit).reshape(-1, 2)
    rowcol = und[:, ::-1]
    via_camera = cal.camera().pixel_to_plane(rowcol, 0.0)[:, :2]
    via_homography = cal.pixel_to_floor(rowcol)
    assert np.abs(via_camera - floor_xy).max() <= 0.01
    assert np.linalg.norm(via_homography - floor_xy, axis=1).max() <= 0.01
    assert np.abs(cal.floor_to_pixel(floor_xy) - rowcol).max() < 2.0


# ---- bad input is refused, with what to do -------------------------------------------------------------------
def test_too_few_views(chessboard_dir: Path):
    with pytest.raises(CalibrationError, match=r"found in only 3 of 3 images, 5 are needed; take more views"):
        calibrate_intrinsics(list_images(chessboard_dir)[:3], BoardSpec("chessboard", SQUARES, SQUARE_M))


def test_board_not_found(chessboard_dir: Path):
    with pytest.raises(CalibrationError, match=r"8x6 chessboard was found in none of 2 images; check --board and "
                                               r"--squares \(squares, not inner corners\)"):
        calibrate_intrinsics(list_images(chessboard_dir)[:2], BoardSpec("chessboard", (8, 6), SQUARE_M))


def test_rms_too_high(chessboard_dir: Path):
    with pytest.raises(CalibrationError, match=r"RMS reprojection error 0\.\d+ px is above 0\.001 px; remove blurred"):
        calibrate_intrinsics(list_images(chessboard_dir)[:6], BoardSpec("chessboard", SQUARES, SQUARE_M),
                             max_rms_px=0.001)


def test_images_of_two_sizes(chessboard_dir: Path, tmp_path: Path):
    folder = tmp_path / "mixed"
    folder.mkdir()
    for p in list_images(chessboard_dir)[:2]:
        (folder / p.name).write_bytes(p.read_bytes())
    cv2.imwrite(str(folder / "zz_small.png"), np.zeros((100, 120), np.uint8))
    with pytest.raises(CalibrationError, match=r"zz_small.png is 120x100 px, the others 640x640"):
        calibrate_intrinsics(list_images(folder), BoardSpec("chessboard", SQUARES, SQUARE_M))


def test_cli_reports_bad_board_size(chessboard_dir: Path, tmp_path: Path, capsys):
    rc = cli(["calibrate", "intrinsics", "--images", str(tmp_path), "--board", "chessboard", "--squares", "9x7",
              "--square-mm", "30"])
    assert rc == 2
    assert "holds no images" in capsys.readouterr().err
    rc = cli(["calibrate", "intrinsics", "--images", str(chessboard_dir), "--board", "chessboard", "--squares",
              "2x7", "--square-mm", "30"])
    assert rc == 2
    assert "too small; count squares" in capsys.readouterr().err


def test_markers_off_the_floor(floor, tmp_path: Path):
    _, _, survey = floor
    lifted = [dict(m, z=0.12) if m["id"] == 4 else m for m in survey["markers"]]
    with pytest.raises(CalibrationError, match=r"marker 4 is surveyed at z = 0.120 m; the markers must lie on the "
                                               r"floor \(z = 0\)"):
        load_markers(_survey_file(tmp_path, survey, markers=lifted))


def test_unknown_marker_in_view(floor, tmp_path: Path):
    image, _, survey = floor
    fewer = MarkerSurvey.model_validate({**survey, "markers": [m for m in survey["markers"] if m["id"] != 5]})
    with pytest.raises(CalibrationError, match=r"marker id\(s\) \[5\] are in the image but not in the survey"):
        calibrate_top_view(image, fewer, IntrinsicCalibration(K_TRUE, DIST_TRUE, *SIZE, 0.0))


def test_marker_ids_outside_the_dictionary_and_twice(floor, tmp_path: Path):
    _, _, survey = floor
    with pytest.raises(CalibrationError, match=r"marker id 60 is not in DICT_4X4_50 \(ids 0-49\)"):
        load_markers(_survey_file(tmp_path, survey, markers=[*survey["markers"], {"id": 60, "x": 0, "y": 0}]))
    with pytest.raises(CalibrationError, match=r"marker id\(s\) \[3\] surveyed twice"):
        load_markers(_survey_file(tmp_path, survey, markers=[*survey["markers"], {"id": 3, "x": 0, "y": 0}]))
    with pytest.raises(CalibrationError, match=r"marker_size_m: Field required"):
        load_markers(_survey_file(tmp_path, {"markers": survey["markers"]}))


def test_markers_not_found(floor, tmp_path: Path):
    image, _, survey = floor
    other_dict = MarkerSurvey.model_validate({**survey, "dictionary": "DICT_6X6_50"})
    with pytest.raises(CalibrationError, match=r"found 0 of the 9 surveyed markers \(DICT_6X6_50\), 4 are needed; "
                                               r"check the dictionary"):
        calibrate_top_view(image, other_dict, IntrinsicCalibration(K_TRUE, DIST_TRUE, *SIZE, 0.0))


def test_wrongly_surveyed_marker(floor):
    image, _, survey = floor
    moved = [dict(m, x=m["x"] + 0.3) if m["id"] == 4 else m for m in survey["markers"]]
    bad = MarkerSurvey.model_validate({**survey, "markers": moved})
    with pytest.raises(CalibrationError, match=r"reproject \d+\.\d+ px RMS .* check each marker's surveyed x, y"):
        calibrate_top_view(image, bad, IntrinsicCalibration(K_TRUE, DIST_TRUE, *SIZE, 0.0))


def test_intrinsics_of_another_size(floor):
    image, _, survey = floor
    with pytest.raises(CalibrationError, match=r"the image is 640x640 px, the intrinsics are for 1280x720"):
        calibrate_top_view(image, MarkerSurvey.model_validate(survey),
                           IntrinsicCalibration(K_TRUE, DIST_TRUE, 1280, 720, 0.0))


def test_collinear_markers(tmp_path: Path):
    marks = [(i, -1.0 + 0.5 * i, 0.3, 0.0) for i in range(5)]
    tex, A, placed = floor_texture(marks, MARKER_M, DICT, (-2.2, 2.2, -2.2, 2.2))
    image = tmp_path / "line.png"
    cv2.imwrite(str(image), render_plane(tex, A, K_TRUE, DIST_TRUE, R_TOP, T_TOP, SIZE, seed=1))
    survey = MarkerSurvey(dictionary=DICT, marker_size_m=MARKER_M,
                          markers=[SurveyedMarker(id=i, x=x, y=y) for i, x, y, _ in placed])
    with pytest.raises(CalibrationError, match="lie on one line; spread them over the floor"):
        calibrate_top_view(image, survey, IntrinsicCalibration(K_TRUE, DIST_TRUE, *SIZE, 0.0))


def test_calibration_files_must_be_whole(tmp_path: Path):
    with pytest.raises(CalibrationError, match="no intrinsics file"):
        load_intrinsics(tmp_path / "absent.yaml")
    broken = tmp_path / "broken.yaml"
    broken.write_text("%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\n")
    with pytest.raises(CalibrationError, match="'camera_matrix' is missing or malformed; regenerate the file"):
        load_intrinsics(broken)
