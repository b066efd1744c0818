"""Camera calibration: OpenCV's calibration file, and `softgait-vision calibrate` (ChArUco).

The file is OpenCV's own (cv2.FileStorage, YAML or XML, as written by OpenCV's calibration sample):
`camera_matrix` (3x3), `distortion_coefficients` (1xN, N in 4, 5, 8, 12, 14), and `image_width`,
`image_height` (the resolution it was made at; the tracker refuses frames of another size).
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

DISTORTION_LENGTHS = (4, 5, 8, 12, 14)


class CalibrationError(ValueError):
    """A calibration file or a calibration run that cannot be used; the message says why."""


@dataclass(frozen=True)
class CameraCalibration:
    camera_matrix: np.ndarray
    """3x3, pixels"""
    distortion: np.ndarray
    """1xN OpenCV distortion coefficients (k1 k2 p1 p2 [k3 ...])"""
    image_size: tuple[int, int] | None = None
    """(width, height) it was made at"""
    rms_px: float | None = None

    def __post_init__(self) -> None:
        k = np.asarray(self.camera_matrix, dtype=np.float64)
        d = np.asarray(self.distortion, dtype=np.float64).reshape(1, -1)
        if k.shape != (3, 3) or not np.all(np.isfinite(k)):
            raise CalibrationError(f"camera_matrix must be a finite 3x3 matrix, got {k.tolist()}")
        if not (
            k[0, 0] > 0 and k[1, 1] > 0 and k[2, 2] == 1 and k[1, 0] == k[2, 0] == k[2, 1] == 0
        ):
            raise CalibrationError(
                "camera_matrix must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, "
                f"got {k.tolist()}"
            )
        if d.shape[1] not in DISTORTION_LENGTHS or not np.all(np.isfinite(d)):
            raise CalibrationError(
                f"distortion_coefficients must be {', '.join(map(str, DISTORTION_LENGTHS))} "
                f"finite numbers, got {d.ravel().tolist()}"
            )
        if self.image_size is not None and not all(v > 0 for v in self.image_size):
            raise CalibrationError(f"image size must be positive, got {self.image_size}")
        object.__setattr__(self, "camera_matrix", k)
        object.__setattr__(self, "distortion", d)

    @classmethod
    def load(cls, path: str | Path) -> CameraCalibration:
        path = Path(path)
        if not path.is_file():
            raise CalibrationError(f"calibration file {path}: no such file")
        try:
            fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        except (cv2.error, SystemError) as e:  # OpenCV's parser error arrives as either
            cause = e.__cause__ or e
            # "... in function '/path(LINE): what'": the file, line and what is the news.
            why = str(cause).strip().rsplit("in function ", 1)[-1].strip("'")
            raise CalibrationError(f"calibration file {path}: not an OpenCV file: {why}") from None
        try:
            if not fs.isOpened():
                raise CalibrationError(f"calibration file {path}: OpenCV cannot read it")
            k = fs.getNode("camera_matrix").mat()
            d = fs.getNode("distortion_coefficients").mat()
            if k is None:
                raise CalibrationError(f"calibration file {path}: no camera_matrix")
            if d is None:
                raise CalibrationError(f"calibration file {path}: no distortion_coefficients")
            w, h = fs.getNode("image_width"), fs.getNode("image_height")
            size = None
            if not w.empty() and not h.empty():
                size = (int(w.real()), int(h.real()))
            rms = fs.getNode("avg_reprojection_error")
            rms_px = None if rms.empty() else float(rms.real())
        finally:
            fs.release()
        try:
            return cls(k, d, size, rms_px)
        except CalibrationError as e:
            raise CalibrationError(f"calibration file {path}: {e}") from None

    def save(self, path: str | Path, **extra: float | int | str) -> None:
        """Writes the file atomically, and only once it reads back as the same calibration."""
        path = Path(path)
        tmp = path.with_name(f".{path.name}.tmp{os.getpid()}{path.suffix or '.yaml'}")
        fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
        if not fs.isOpened():
            raise CalibrationError(f"cannot write calibration file {path}")
        try:
            fs.write("calibration_time", time.strftime("%Y-%m-%dT%H:%M:%S%z"))
            if self.image_size is not None:
                fs.write("image_width", int(self.image_size[0]))
                fs.write("image_height", int(self.image_size[1]))
            fs.write("camera_matrix", self.camera_matrix)
            fs.write("distortion_coefficients", self.distortion)
            if self.rms_px is not None:
                fs.write("avg_reprojection_error", float(self.rms_px))
            for key, value in extra.items():
                fs.write(key, value)
        finally:
            fs.release()
        try:
            back = CameraCalibration.load(tmp)
            if not (
                np.allclose(back.camera_matrix, self.camera_matrix)
                and np.allclose(back.distortion, self.distortion)
            ):
                raise CalibrationError(f"{tmp} did not read back as written")
            tmp.replace(path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise

    def check_size(self, width: int, height: int, source: str) -> None:
        if self.image_size is not None and self.image_size != (width, height):
            cw, ch = self.image_size
            raise CalibrationError(
                f"{source} gives {width}x{height} frames but the camera calibration was made at "
                f"{cw}x{ch}: calibrate at the resolution you track at"
            )

    def undistort_points(self, points: np.ndarray) -> np.ndarray:
        """Pixel points (N x 2) as an ideal pinhole camera with the same matrix would see them."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 1, 2)
        # Iterative inversion of the distortion; more iterations than OpenCV's default 5 keep
        # a wide-angle lens's corners exact to well under 0.01 px.
        out = cv2.undistortPoints(
            pts,
            self.camera_matrix,
            self.distortion,
            R=None,
            P=self.camera_matrix,
            criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-9),
        )
        return np.asarray(out, dtype=np.float64).reshape(-1, 2)


# --- `softgait-vision calibrate`: a printed ChArUco board ---------------------------------------


@dataclass(frozen=True)
class BoardSpec:
    squares_x: int
    squares_y: int
    square: float
    """side of a chessboard square, in any unit (only ratios matter for the intrinsics)"""
    marker: float
    dictionary_name: str = "DICT_4X4_50"

    def __post_init__(self) -> None:
        if self.squares_x < 3 or self.squares_y < 3:
            raise CalibrationError(
                f"--board {self.squares_x}x{self.squares_y}: at least 3x3 squares"
            )
        if not (0 < self.marker < self.square and math.isfinite(self.square)):
            raise CalibrationError(
                f"--marker {self.marker:g} must be > 0 and smaller than --square {self.square:g}"
            )

    def board(self) -> cv2.aruco.CharucoBoard:
        from .aruco import dictionary

        d = dictionary(self.dictionary_name)
        n_markers = self.squares_x * self.squares_y // 2
        if n_markers > d.bytesList.shape[0]:
            raise CalibrationError(
                f"a {self.squares_x}x{self.squares_y} board needs {n_markers} markers; "
                f"{self.dictionary_name} has {d.bytesList.shape[0]}"
            )
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square, self.marker, d)


def parse_board(text: str) -> tuple[int, int]:
    cols, sep, rows = text.lower().partition("x")
    if not sep or not cols.isdigit() or not rows.isdigit():
        raise CalibrationError(f"--board {text!r}: expected COLSxROWS (squares), e.g. 7x5")
    return int(cols), int(rows)


def write_board_image(spec: BoardSpec, path: Path, px_per_square: int) -> None:
    if px_per_square < 20:
        raise CalibrationError(f"--px-per-square must be >= 20, got {px_per_square}")
    board = spec.board()
    size = (spec.squares_x * px_per_square, spec.squares_y * px_per_square)
    image = board.generateImage(size, marginSize=px_per_square // 2)
    if not cv2.imwrite(str(path), image):
        raise CalibrationError(f"cannot write the board image {path}")


@dataclass(frozen=True)
class CalibrationResult:
    calibration: CameraCalibration
    views: int
    frames: int


def calibrate_from_frames(
    spec: BoardSpec,
    frames: Callable[[], np.ndarray | None],
    *,
    views: int = 20,
    min_views: int = 6,
    min_corners: int = 8,
    log: Callable[[str], None] = lambda m: print(m, file=sys.stderr),
) -> CalibrationResult:
    """Collects up to `views` frames in which the board shows >= min_corners inner corners, then
    calibrates. frames() returns the next frame to look at, None when the source is done."""
    board = spec.board()
    params = cv2.aruco.CharucoParameters()
    detector = cv2.aruco.CharucoDetector(board, params)
    objects: list[np.ndarray] = []
    images: list[np.ndarray] = []
    size: tuple[int, int] | None = None
    seen = 0
    while len(objects) < views:
        frame = frames()
        if frame is None:
            break
        seen += 1
        gray = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        if size is None:
            size = (gray.shape[1], gray.shape[0])
        elif size != (gray.shape[1], gray.shape[0]):
            raise CalibrationError(f"frame {seen} is {gray.shape[1]}x{gray.shape[0]}, not {size}")
        corners, ids, _, _ = detector.detectBoard(gray)
        n = 0 if ids is None else len(ids)
        if n < min_corners:
            continue
        obj, img = board.matchImagePoints(corners, ids)  # type: ignore[call-overload]
        objects.append(obj.astype(np.float32))
        images.append(img.astype(np.float32))
        log(f"view {len(objects)}/{views}: {n} corners (frame {seen})")
    if size is None:
        raise CalibrationError("the source gave no frames")
    if len(objects) < min_views:
        raise CalibrationError(
            f"the board was found (>= {min_corners} corners) in {len(objects)} of {seen} frames; "
            f"calibration needs at least {min_views} views: show the whole board, tilted, in "
            "different parts of the image"
        )
    rms, k, d, _, _ = cv2.calibrateCamera(objects, images, size, None, None)
    if not math.isfinite(rms):
        raise CalibrationError("calibration did not converge")
    return CalibrationResult(
        CameraCalibration(k, d.reshape(1, -1), size, float(rms)), len(objects), seen
    )
