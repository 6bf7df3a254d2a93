"""Camera calibration with OpenCV: intrinsics from board images, the top camera's pose from floor markers.

- :func:`calibrate_intrinsics`: chessboard or ChArUco images -> K, distortion, RMS reprojection error.
- :func:`calibrate_top_view`: one image of ArUco markers at surveyed floor positions + the intrinsics ->
  solvePnP -> the top camera's camera-to-world pose (``world.camera.PinholeCamera``'s ``R_wc, t_wc``) and the
  floor homography (undistorted pixel <-> floor point).

Both write OpenCV ``FileStorage`` YAML (other tools open it too: ``cv::FileStorage``, ROS camera tools read the
same matrices) and refuse bad input with a :class:`CalibrationError` that says what was wrong and what to try.
Pixel coordinates in the files are OpenCV's (x = column, y = row), whose pixel-centre convention is the
project's (docs/architecture.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from sensors.cameras import IMAGE_SUFFIXES
from world.camera import PinholeCamera

MIN_VIEWS = 5            # fewer board views leave the distortion terms poorly constrained
MAX_RMS_PX = 1.0         # a good calibration reprojects to well under a pixel
MIN_CHARUCO_CORNERS = 6  # OpenCV needs this many non-collinear ChArUco corners per view
MIN_MARKERS = 4          # markers spread over the floor: 16 corners fix the pose well
MAX_TOP_RMS_PX = 2.0
FLOOR_TOLERANCE_M = 0.005  # the floor is world z = 0; a marker surveyed higher is not on it
DEFAULT_DICTIONARY = "DICT_4X4_50"


class CalibrationError(ValueError):
    """Calibration input that cannot give a trustworthy result; the message says why and what to try."""


# ---- the files --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class IntrinsicCalibration:
    """K (3, 3), distortion (OpenCV's k1 k2 p1 p2 k3 ...), the image size it holds for, and how well it fit."""

    K: np.ndarray
    dist: np.ndarray
    width: int
    height: int
    rms_px: float


@dataclass(frozen=True)
class TopViewCalibration:
    """The top camera: intrinsics + camera-to-world pose; frames must be undistorted (``undistort_maps``) before
    ``camera()``'s pinhole model holds. ``H_px_to_floor`` maps undistorted (x, y, 1) pixels to floor (x, y, 1)."""

    intrinsics: IntrinsicCalibration
    R_wc: np.ndarray
    t_wc: np.ndarray
    H_px_to_floor: np.ndarray
    rms_px: float
    marker_ids: tuple[int, ...]

    def camera(self) -> PinholeCamera:
        K = self.intrinsics.K
        return PinholeCamera(self.intrinsics.width, self.intrinsics.height, float(K[0, 0]), float(K[1, 1]),
                             float(K[0, 2]), float(K[1, 2]), self.R_wc.copy(), self.t_wc.copy())

    def undistort_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """``cv2.remap`` maps from a raw frame to the undistorted one with the same K (what ``camera()`` models)."""
        i = self.intrinsics
        return cv2.initUndistortRectifyMap(i.K, i.dist, None, i.K, (i.width, i.height), cv2.CV_32FC1)

    def pixel_to_floor(self, pixels_rc: np.ndarray) -> np.ndarray:
        """(N, 2) undistorted pixels (row, col) -> (N, 2) floor points (x, y) [m] through the homography."""
        px = np.atleast_2d(np.asarray(pixels_rc, float))
        h = np.c_[px[:, 1], px[:, 0], np.ones(len(px))] @ self.H_px_to_floor.T
        return h[:, :2] / h[:, 2:3]

    def floor_to_pixel(self, xy: np.ndarray) -> np.ndarray:
        """(N, 2) floor points (x, y) [m] -> (N, 2) undistorted pixels (row, col)."""
        p = np.atleast_2d(np.asarray(xy, float))
        h = np.c_[p, np.ones(len(p))] @ np.linalg.inv(self.H_px_to_floor).T
        return np.c_[h[:, 1] / h[:, 2], h[:, 0] / h[:, 2]]


def _write_storage(path: Path, values: dict) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_FORMAT_YAML)
    try:
        for key, value in values.items():
            fs.write(key, np.asarray(value, np.float64) if isinstance(value, np.ndarray) else value)
    finally:
        fs.release()
    return path


def _intrinsics_values(i: IntrinsicCalibration) -> dict:
    return {"image_width": int(i.width), "image_height": int(i.height), "camera_matrix": i.K,
            "distortion_coefficients": i.dist.reshape(1, -1), "rms_reprojection_error_px": float(i.rms_px)}


def write_intrinsics(path: Path, intr: IntrinsicCalibration, *, board: str, views: int) -> Path:
    return _write_storage(path, {**_intrinsics_values(intr), "board": board, "views_used": int(views)})


def write_top_view(path: Path, cal: TopViewCalibration) -> Path:
    return _write_storage(path, {**_intrinsics_values(cal.intrinsics), "R_wc": cal.R_wc, "t_wc": cal.t_wc.reshape(3, 1),
                                 "homography_pixel_to_floor": cal.H_px_to_floor,
                                 "top_view_rms_px": float(cal.rms_px),
                                 "marker_ids": np.asarray(cal.marker_ids, np.float64).reshape(1, -1)})


def _open_storage(path: Path | str, what: str) -> cv2.FileStorage:
    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"no {what} file {str(path)!r}; make it with `agentic-diffusion calibrate ...`")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error as exc:
        raise CalibrationError(f"{str(path)!r} is not an OpenCV FileStorage file ({exc.err}); regenerate it") from None
    if not fs.isOpened():
        raise CalibrationError(f"{str(path)!r} cannot be opened as OpenCV FileStorage; regenerate it")
    return fs


def _matrix(fs: cv2.FileStorage, key: str, shape: tuple[int, ...] | None, path: Path | str) -> np.ndarray:
    node = fs.getNode(key)
    m = None if node.empty() else node.mat()
    if m is None or (shape is not None and m.size != int(np.prod(shape))) or not np.all(np.isfinite(m)):
        raise CalibrationError(f"{str(path)!r}: '{key}' is missing or malformed; regenerate the file")
    return m.reshape(shape) if shape is not None else m.ravel()


def _read_intrinsics(fs: cv2.FileStorage, path: Path | str) -> IntrinsicCalibration:
    w, h = int(fs.getNode("image_width").real()), int(fs.getNode("image_height").real())
    if w <= 0 or h <= 0:
        raise CalibrationError(f"{str(path)!r}: image_width/image_height missing; regenerate the file")
    return IntrinsicCalibration(_matrix(fs, "camera_matrix", (3, 3), path),
                                _matrix(fs, "distortion_coefficients", None, path), w, h,
                                float(fs.getNode("rms_reprojection_error_px").real()))


def load_intrinsics(path: Path | str) -> IntrinsicCalibration:
    fs = _open_storage(path, "intrinsics")
    try:
        return _read_intrinsics(fs, path)
    finally:
        fs.release()


def load_top_view(path: Path | str) -> TopViewCalibration:
    fs = _open_storage(path, "top-view calibration")
    try:
        intr = _read_intrinsics(fs, path)
        R = _matrix(fs, "R_wc", (3, 3), path)
        if abs(np.linalg.det(R) - 1.0) > 1e-6:
            raise CalibrationError(f"{str(path)!r}: R_wc is not a rotation; regenerate with calibrate top-view")
        ids = fs.getNode("marker_ids")
        ids = None if ids.empty() else ids.mat()  # an empty matrix reads back as None
        return TopViewCalibration(intr, R, _matrix(fs, "t_wc", (3,), path),
                                  _matrix(fs, "homography_pixel_to_floor", (3, 3), path),
                                  float(fs.getNode("top_view_rms_px").real()),
                                  tuple(int(v) for v in ([] if ids is None else ids.ravel())))
    finally:
        fs.release()


# ---- intrinsics -------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BoardSpec:
    """A calibration board: ``squares`` (columns, rows) of squares, each ``square_m`` wide; ChArUco also has its
    markers' side and dictionary."""

    kind: str  # 'chessboard' | 'charuco'
    squares: tuple[int, int]
    square_m: float
    marker_m: float | None = None
    dictionary: str = "DICT_5X5_100"

    def __post_init__(self) -> None:
        if self.kind not in ("chessboard", "charuco"):
            raise CalibrationError(f"unknown board {self.kind!r}; use chessboard or charuco")
        if min(self.squares) < 3:
            raise CalibrationError(f"a {self.squares[0]}x{self.squares[1]} board is too small; count squares "
                                   "(not inner corners), at least 3 each way")
        if self.square_m <= 0:
            raise CalibrationError("--square-mm must be > 0")
        if self.kind == "charuco" and not (0 < (self.marker_m or 0) < self.square_m):
            raise CalibrationError("a ChArUco marker must be smaller than its square (--marker-mm < --square-mm)")

    def charuco_board(self) -> cv2.aruco.CharucoBoard:
        return cv2.aruco.CharucoBoard(self.squares, self.square_m, self.marker_m, aruco_dictionary(self.dictionary))

    def chessboard_points(self) -> np.ndarray:
        """Inner corners in the board frame (z = 0), row by row, as findChessboardCorners orders them."""
        cols, rows = self.squares[0] - 1, self.squares[1] - 1
        grid = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * self.square_m
        return np.c_[grid, np.zeros(len(grid))].astype(np.float32)


def aruco_dictionary(name: str):
    value = getattr(cv2.aruco, name, None) if name.startswith("DICT_") else None
    if not isinstance(value, int):
        raise CalibrationError(f"unknown ArUco dictionary {name!r}; use one of cv2.aruco's, e.g. {DEFAULT_DICTIONARY}")
    return cv2.aruco.getPredefinedDictionary(value)


def list_images(folder: Path | str) -> list[Path]:
    folder = Path(folder)
    if not folder.is_dir():
        raise CalibrationError(f"no image folder {str(folder)!r}")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise CalibrationError(f"{str(folder)!r} holds no images ({', '.join(IMAGE_SUFFIXES)})")
    return files


def _gray(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise CalibrationError(f"cannot read {str(path)!r} as an image; remove or replace it")
    return img


def find_board(gray: np.ndarray, board: BoardSpec) -> tuple[np.ndarray, np.ndarray] | None:
    """(object points (N, 3), image points (N, 2)) of the board in one image, or None when it is not found."""
    if board.kind == "chessboard":
        pattern = (board.squares[0] - 1, board.squares[1] - 1)
        # the classic detector + sub-pixel refinement: as accurate here as the SB one and 20x faster; SB only
        # when the classic one fails (it copes better with blur and uneven light)
        found, corners = cv2.findChessboardCorners(gray, pattern, cv2.CALIB_CB_ADAPTIVE_THRESH
                                                   | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK)
        if found:
            corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1),
                                       (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 50, 1e-4))
        else:
            found, corners = cv2.findChessboardCornersSB(gray, pattern, cv2.CALIB_CB_NORMALIZE_IMAGE)
        if not found:
            return None
        return board.chessboard_points(), corners.reshape(-1, 2).astype(np.float32)
    cb = board.charuco_board()
    corners, ids, _, _ = cv2.aruco.CharucoDetector(cb).detectBoard(gray)
    if ids is None or len(ids) < MIN_CHARUCO_CORNERS or cb.checkCharucoCornersCollinear(ids):
        return None
    obj, img = cb.matchImagePoints(corners, ids)
    return obj.reshape(-1, 3).astype(np.float32), img.reshape(-1, 2).astype(np.float32)


def calibrate_intrinsics(images: list[Path], board: BoardSpec, *, min_views: int = MIN_VIEWS,
                         max_rms_px: float = MAX_RMS_PX, free_k3: bool = False) -> tuple[IntrinsicCalibration, int]:
    """K, distortion and RMS reprojection error from board images; (intrinsics, views used). k3 stays 0 unless
    ``free_k3``: with an ordinary lens it only fits noise and bends the image corners the boards did not reach."""
    obj_pts, img_pts, missed, size = [], [], [], None
    for path in images:
        gray = _gray(path)
        if size is None:
            size = gray.shape[::-1]
        elif gray.shape[::-1] != size:
            raise CalibrationError(f"{path.name} is {gray.shape[1]}x{gray.shape[0]} px, the others "
                                   f"{size[0]}x{size[1]}; calibrate one camera mode at a time")
        found = find_board(gray, board)
        if found is None:
            missed.append(path.name)
            continue
        obj_pts.append(found[0])
        img_pts.append(found[1])
    what = f"{board.squares[0]}x{board.squares[1]} {board.kind}"
    if not obj_pts:
        raise CalibrationError(f"the {what} was found in none of {len(images)} images; check --board and --squares "
                               "(squares, not inner corners) and that the whole board is in view and sharp")
    if len(obj_pts) < min_views:
        raise CalibrationError(f"the {what} was found in only {len(obj_pts)} of {len(images)} images, {min_views} are "
                               f"needed; take more views at different angles and distances (not found in: "
                               f"{', '.join(missed[:8])}{' ...' if len(missed) > 8 else ''})")
    flags = 0 if free_k3 else cv2.CALIB_FIX_K3
    rms, K, dist, _, _ = cv2.calibrateCamera(obj_pts, img_pts, size, None, None, flags=flags)
    if not math.isfinite(rms) or rms > max_rms_px:
        raise CalibrationError(f"RMS reprojection error {rms:.2f} px is above {max_rms_px:g} px; remove blurred or "
                               "badly lit views, check --square-mm and that the board is flat")
    return IntrinsicCalibration(K, dist.ravel(), int(size[0]), int(size[1]), float(rms)), len(obj_pts)


# ---- the top camera's pose ------------------------------------------------------------------------------------
class SurveyedMarker(BaseModel):
    """An ArUco marker lying on the floor: its id, centre (x, y) [m], z (the floor: 0) and yaw [rad] of its
    printed top edge from world +y."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    id: int = Field(ge=0)
    x: float
    y: float
    z: float = 0.0
    yaw: float = 0.0


class MarkerSurvey(BaseModel):
    """``markers.yaml``: the dictionary, the markers' printed side and where each one lies."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    dictionary: str = DEFAULT_DICTIONARY
    marker_size_m: float = Field(gt=0.0)
    markers: list[SurveyedMarker] = Field(min_length=1)

    @field_validator("markers")
    @classmethod
    def _unique(cls, v: list[SurveyedMarker]) -> list[SurveyedMarker]:
        ids = [m.id for m in v]
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            raise ValueError(f"marker id(s) {dup} surveyed twice; each printed marker has its own id")
        return v

    def corners(self, marker: SurveyedMarker) -> np.ndarray:
        """(4, 3) world corners in ArUco's order (top-left, top-right, bottom-right, bottom-left of the print)."""
        s = self.marker_size_m / 2
        local = np.array([[-s, s], [s, s], [s, -s], [-s, -s]])
        c, sn = math.cos(marker.yaw), math.sin(marker.yaw)
        xy = local @ np.array([[c, sn], [-sn, c]]) + [marker.x, marker.y]
        return np.c_[xy, np.full(4, marker.z)]


def load_markers(path: Path | str) -> MarkerSurvey:
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
        survey = MarkerSurvey.model_validate(data)
    except (OSError, yaml.YAMLError) as exc:
        raise CalibrationError(f"cannot read the marker survey {str(path)!r}: {exc}") from None
    except ValidationError as exc:
        errs = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg'].removeprefix('Value error, ')}"
                         for e in exc.errors(include_url=False, include_input=False))
        raise CalibrationError(f"{str(path)!r}: {errs} (fields: dictionary, marker_size_m, markers: [{{id, x, y, z, "
                               "yaw}}])") from None
    size = aruco_dictionary(survey.dictionary).bytesList.shape[0]
    for m in survey.markers:
        if m.id >= size:
            raise CalibrationError(f"{str(path)!r}: marker id {m.id} is not in {survey.dictionary} (ids 0-{size - 1})")
        if abs(m.z) > FLOOR_TOLERANCE_M:
            raise CalibrationError(f"{str(path)!r}: marker {m.id} is surveyed at z = {m.z:.3f} m; the markers must "
                                   "lie on the floor (z = 0): put it on the floor and survey it again")
    return survey


def _detect_markers(gray: np.ndarray, survey: MarkerSurvey) -> dict[int, np.ndarray]:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector = cv2.aruco.ArucoDetector(aruco_dictionary(survey.dictionary), params)
    corners, ids, _ = detector.detectMarkers(gray)
    return {} if ids is None else {int(i): c.reshape(4, 2) for i, c in zip(ids.ravel(), corners)}


def calibrate_top_view(image: Path | str, survey: MarkerSurvey, intr: IntrinsicCalibration, *,
                       max_rms_px: float = MAX_TOP_RMS_PX) -> TopViewCalibration:
    """The top camera's pose from the surveyed floor markers one image shows (OpenCV solvePnP)."""
    gray = _gray(Path(image))
    if gray.shape[::-1] != (intr.width, intr.height):
        raise CalibrationError(f"the image is {gray.shape[1]}x{gray.shape[0]} px, the intrinsics are for "
                               f"{intr.width}x{intr.height}; use the same camera mode for both")
    found = _detect_markers(gray, survey)
    surveyed = {m.id: m for m in survey.markers}
    unknown = sorted(set(found) - set(surveyed))
    if unknown:
        raise CalibrationError(f"marker id(s) {unknown} are in the image but not in the survey; add their surveyed "
                               "positions to markers.yaml or cover them (a stray marker may also mean the wrong "
                               "dictionary)")
    used = sorted(found)
    if len(used) < MIN_MARKERS:
        raise CalibrationError(f"found {len(used)} of the {len(surveyed)} surveyed markers ({survey.dictionary}), "
                               f"{MIN_MARKERS} are needed; check the dictionary, the lighting and that the markers "
                               "are in view")
    obj = np.concatenate([survey.corners(surveyed[i]) for i in used])
    img = np.concatenate([found[i] for i in used]).astype(np.float64)
    centres = np.array([[surveyed[i].x, surveyed[i].y] for i in used])
    narrow = np.linalg.svd(centres - centres.mean(0), compute_uv=False)[-1] / math.sqrt(len(used))
    if narrow < survey.marker_size_m:  # a line of markers leaves the tilt about that line to noise
        raise CalibrationError("the markers found lie on one line; spread them over the floor")
    ok, rvec, tvec = cv2.solvePnP(obj, img, intr.K, intr.dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise CalibrationError("solvePnP found no pose for these markers; check the survey and the intrinsics")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, intr.K, intr.dist, rvec, tvec)
    reproj, _ = cv2.projectPoints(obj, rvec, tvec, intr.K, intr.dist)
    rms = float(np.sqrt(np.mean(np.sum((reproj.reshape(-1, 2) - img) ** 2, 1))))
    if rms > max_rms_px:
        raise CalibrationError(f"the markers reproject {rms:.2f} px RMS from where they were seen (above "
                               f"{max_rms_px:g} px); check each marker's surveyed x, y, yaw and id, the marker size "
                               "and that the intrinsics belong to this camera")
    R_cw, _ = cv2.Rodrigues(rvec)
    t = tvec.ravel()
    H_floor_to_px = intr.K @ np.c_[R_cw[:, 0], R_cw[:, 1], t]  # floor points have z = 0
    H = np.linalg.inv(H_floor_to_px)
    return TopViewCalibration(intr, R_cw.T, -R_cw.T @ t, H / H[2, 2], rms, tuple(used))
