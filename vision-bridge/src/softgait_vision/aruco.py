"""`softgait-vision aruco`: the robot's pose on the table from an ArUco marker.

A fixed camera looks at the table. Reference markers lie flat on it at known positions (centre and
angle, table units); a homography fitted to their corners (RANSAC over every visible reference
corner, so any three references do) maps the table plane from the image to the table. The robot
carries one marker: its corners, mapped to the table, give its centre (x, y) and its x axis
(theta, plus a fixed heading offset to the robot's forward axis).

Detected corners are undistorted first when a camera calibration is given: the homography only
holds for an ideal pinhole camera, and lens distortion is a bias no filter removes.

The homography is exact for points on the table plane. A robot marker raised above the table by h
is seen displaced by about h * (distance from the point under the camera) / (camera height):
place the reference markers at the robot marker's height, or keep h small.
"""

from __future__ import annotations

import enum
import math
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from .calibration import CalibrationError, CameraCalibration
from .log import logger, say
from .rewards import wrap_angle

CORNER_REFINEMENTS = {
    "none": cv2.aruco.CORNER_REFINE_NONE,
    "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
    "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
    "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG,
}
# Chosen by measurement (bench/tracker.py, vision-bridge/README.md): contour is as exact as subpix
# on sharp images and keeps the heading within a degree under blur, where subpix does not.
DEFAULT_CORNER_REFINEMENT = "contour"


class ArucoConfigError(ValueError):
    """A bad tracker option; the message names it."""


@dataclass(frozen=True)
class Reference:
    marker_id: int
    x: float
    y: float
    angle_deg: float = 0.0
    """the marker's x axis (its image's rightward edge, as printed) from the table's +x axis"""


def parse_reference(text: str) -> Reference:
    """'ID:X:Y' or 'ID:X:Y:ANGLE_DEG' -> Reference."""
    parts = text.split(":")
    if len(parts) not in (3, 4):
        raise ArucoConfigError(f"--reference {text!r}: expected ID:X:Y[:ANGLE], e.g. 1:0:0")
    try:
        ref = Reference(int(parts[0]), *(float(p) for p in parts[1:]))
    except ValueError:
        raise ArucoConfigError(
            f"--reference {text!r}: ID must be an integer, X, Y and ANGLE numbers"
        ) from None
    if not all(math.isfinite(v) for v in (ref.x, ref.y, ref.angle_deg)):
        raise ArucoConfigError(f"--reference {text!r}: X, Y and ANGLE must be finite")
    if ref.marker_id < 0:
        raise ArucoConfigError(f"--reference {text!r}: ID must be >= 0")
    return ref


def dictionary(name: str) -> cv2.aruco.Dictionary:
    code = getattr(cv2.aruco, name, None)
    if not name.startswith("DICT_") or not isinstance(code, int):
        known = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_"))
        raise ArucoConfigError(f"unknown ArUco dictionary {name!r}; one of {', '.join(known)}")
    return cv2.aruco.getPredefinedDictionary(code)


class NoPoseReason(enum.Enum):
    """Why a frame gave no pose; published as valid=False and logged."""

    NO_ROBOT = "robot marker not seen"
    TOO_FEW_REFERENCES = "too few reference markers seen and no homography kept"
    REFERENCES_INCONSISTENT = "the reference markers seen do not fit one homography"
    HOMOGRAPHY_TOO_OLD = "too few reference markers seen and the kept homography is too old"
    CAMERA_MOVED = "the reference markers seen are off the kept homography (camera moved?)"


@dataclass(frozen=True)
class NoPose:
    reason: NoPoseReason
    detail: str

    def __str__(self) -> str:
        return f"{self.reason.value}: {self.detail}"


@dataclass(frozen=True)
class TableMeasurement:
    x: float
    y: float
    theta: float
    """radians"""
    quality: float
    fresh_homography: bool
    references_seen: int = 0
    homography_age_s: float = 0.0
    """how old the homography used is (0 when fitted in this frame)"""


@dataclass
class _Homography:
    image_to_table: np.ndarray
    table_to_image: np.ndarray
    capture_ns: int
    rms_px: float


@dataclass
class TrackerStats:
    frames: int = 0
    roi_frames: int = 0
    """frames answered from the regions around the last seen markers alone"""
    full_frames: int = 0


_SQUARE = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=np.float64) / 2


def marker_corners(x: float, y: float, theta: float, side: float) -> np.ndarray:
    """Table positions of a marker's corners in ArUco's order (its bitmap's TL, TR, BR, BL), for
    a marker whose x axis is at theta and whose bitmap-down axis is at theta + 90 degrees."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[x + side * (c * u - s * v), y + side * (s * u + c * v)] for u, v in _SQUARE])


class ArucoTracker:
    """Detects markers in a frame and returns the robot's table pose, or NoPose saying why not.

    reference_size: the side of the reference markers' black square in table units. With it, the
    homography is fitted to every visible reference corner (any three references do); without
    it, to their centres (all of at least four must be seen).
    max_homography_age_s: when too few references are seen, the last homography serves this long,
    and only while the references still seen agree with it within max_reference_error_px.
    roi: look for the markers near where they were in the last frame first (the whole frame when
    one is missing, and every full_frame_every frames to pick up returning references).
    """

    def __init__(
        self,
        dictionary_name: str,
        robot_id: int,
        references: list[Reference],
        *,
        reference_size: float | None = None,
        heading_offset_deg: float = 0.0,
        calibration: CameraCalibration | None = None,
        corner_refinement: str = DEFAULT_CORNER_REFINEMENT,
        max_homography_age_s: float = 5.0,
        max_reference_error_px: float = 2.0,
        roi: bool = True,
        full_frame_every: int = 30,
    ) -> None:
        need = 3 if reference_size is not None else 4
        if len(references) < need:
            how = "with --reference-size" if reference_size is not None else "by centre"
            raise ArucoConfigError(
                f"need at least {need} reference markers {how}, got {len(references)}"
            )
        ids = [r.marker_id for r in references]
        if len(set(ids)) != len(ids):
            raise ArucoConfigError(f"reference marker ids repeat: {ids}")
        if robot_id in ids:
            raise ArucoConfigError(f"robot marker {robot_id} is also a reference marker")
        table = np.array([(r.x, r.y) for r in references], dtype=np.float64)
        # Collinear references fix no homography.
        if np.linalg.matrix_rank(np.c_[table, np.ones(len(table))]) < 3:
            raise ArucoConfigError("the reference markers are collinear")
        if reference_size is not None and not (
            reference_size > 0 and math.isfinite(reference_size)
        ):
            raise ArucoConfigError(f"--reference-size must be > 0, got {reference_size}")
        if not (max_homography_age_s >= 0 and math.isfinite(max_homography_age_s)):
            raise ArucoConfigError(
                f"--max-homography-age must be a finite number >= 0, got {max_homography_age_s}"
            )
        if not (max_reference_error_px > 0 and math.isfinite(max_reference_error_px)):
            raise ArucoConfigError(
                f"--max-reference-error must be > 0 pixels, got {max_reference_error_px}"
            )
        if corner_refinement not in CORNER_REFINEMENTS:
            raise ArucoConfigError(
                f"--corner-refinement {corner_refinement!r}: one of {', '.join(CORNER_REFINEMENTS)}"
            )
        self.dictionary = dictionary(dictionary_name)
        if robot_id < 0 or max([*ids, robot_id]) >= self.dictionary.bytesList.shape[0]:
            raise ArucoConfigError(
                f"marker ids must be in 0..{self.dictionary.bytesList.shape[0] - 1} for "
                f"{dictionary_name}"
            )
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = CORNER_REFINEMENTS[corner_refinement]
        self.detector = cv2.aruco.ArucoDetector(self.dictionary, params)
        # For the search windows: OpenCV's minimum marker perimeter is relative to the image, so
        # in a small window every speck of sensor noise would be a candidate; it is set per
        # window from the marker's last size instead.
        self._window_params = params
        self._window_detector = cv2.aruco.ArucoDetector(self.dictionary, params)
        self.robot_id = robot_id
        self.references = {r.marker_id: r for r in references}
        self.reference_size = reference_size
        self.min_references = need
        # The table points each reference contributes: its 4 corners, or its centre.
        self._ref_table: dict[int, np.ndarray] = {}
        for r in references:
            if reference_size is None:
                self._ref_table[r.marker_id] = np.array([[r.x, r.y]])
            else:
                self._ref_table[r.marker_id] = marker_corners(
                    r.x, r.y, math.radians(r.angle_deg), reference_size
                )
        self.heading_offset = math.radians(heading_offset_deg)
        self.calibration = calibration
        self.max_homography_age_ns = int(max_homography_age_s * 1e9)
        self.max_reference_error_px = max_reference_error_px
        self.roi = roi
        self.full_frame_every = max(1, full_frame_every)
        self._homography: _Homography | None = None
        self._last_seen: dict[int, np.ndarray] = {}
        self._frames_since_full = 0
        self._checked_size = False
        self.stats = TrackerStats()
        self.warnings: list[str] = []
        """one line per reference found inconsistent (a moved marker, a wrong position/angle)"""
        self._warned: set[int] = set()

    @property
    def homography(self) -> np.ndarray | None:
        """Image (undistorted pixels) to table, or None before the first fit."""
        return None if self._homography is None else self._homography.image_to_table

    # --- detection -------------------------------------------------------------------------

    def _detect(self, gray: np.ndarray) -> dict[int, np.ndarray]:
        """Marker id -> 4 corners (raw pixels); ROI first, the whole frame when it falls short."""
        self.stats.frames += 1
        wanted = [self.robot_id, *self.references]
        if self.roi and self.robot_id in self._last_seen:
            self._frames_since_full += 1
            if self._frames_since_full < self.full_frame_every:
                found = self._detect_in_windows(gray, wanted)
                refs = sum(1 for i in self.references if i in found)
                if self.robot_id in found and refs >= self.min_references:
                    self.stats.roi_frames += 1
                    self._last_seen = found
                    return found
        self._frames_since_full = 0
        self.stats.full_frames += 1
        found = self._detect_in(gray, 0, 0)
        self._last_seen = {i: c for i, c in found.items() if i in wanted}
        return found

    def _detect_in(
        self, gray: np.ndarray, x0: int, y0: int, min_perimeter_px: float | None = None
    ) -> dict[int, np.ndarray]:
        detector = self.detector
        if min_perimeter_px is not None:
            self._window_params.minMarkerPerimeterRate = min(
                1.0, min_perimeter_px / max(gray.shape[:2])
            )
            self._window_detector.setDetectorParameters(self._window_params)
            detector = self._window_detector
        corners, ids, _ = detector.detectMarkers(gray)
        if ids is None:
            return {}
        offset = np.array([x0, y0], dtype=np.float64)
        out: dict[int, np.ndarray] = {}
        for i, c in zip(ids.ravel(), corners, strict=True):
            out.setdefault(int(i), c.reshape(4, 2).astype(np.float64) + offset)
        return out

    def _detect_in_windows(self, gray: np.ndarray, wanted: list[int]) -> dict[int, np.ndarray]:
        height, width = gray.shape[:2]
        found: dict[int, np.ndarray] = {}
        for marker_id in wanted:
            last = self._last_seen.get(marker_id)
            if last is None or marker_id in found:
                continue
            edges = np.linalg.norm(last - np.roll(last, 1, axis=0), axis=1)
            side = float(edges.max())
            # The robot may have moved since: a wider margin than for the still references.
            margin = side * (1.5 if marker_id == self.robot_id else 0.6) + 8
            x0 = max(0, int(last[:, 0].min() - margin))
            y0 = max(0, int(last[:, 1].min() - margin))
            x1 = min(width, int(last[:, 0].max() + margin) + 1)
            y1 = min(height, int(last[:, 1].max() + margin) + 1)
            if x1 - x0 < 8 or y1 - y0 < 8:
                continue
            # Half its last perimeter: no marker shrinks that much from one frame to the next.
            window = gray[y0:y1, x0:x1]
            for i, c in self._detect_in(window, x0, y0, 0.5 * float(edges.sum())).items():
                found.setdefault(i, c)
        return found

    # --- the homography --------------------------------------------------------------------

    def _undistort(self, corners: np.ndarray) -> np.ndarray:
        if self.calibration is None:
            return corners
        return self.calibration.undistort_points(corners)

    def _image_points(self, corners: np.ndarray) -> np.ndarray:
        pts = self._undistort(corners)
        return pts if self.reference_size is not None else _centre(pts)[None]

    def _centre_errors(
        self, table_to_image: np.ndarray, seen: list[int], image: dict[int, np.ndarray]
    ) -> dict[int, float]:
        """Pixels between each reference's image centre and where the homography puts it.

        Centres, not corners: thresholding and corner refinement shrink or grow every marker by a
        fraction of a pixel (blur: more), which moves its corners but not its centre.
        """
        return {
            i: float(
                _reprojection_errors(
                    table_to_image,
                    np.array([[self.references[i].x, self.references[i].y]]),
                    _centre(image[i]) if len(image[i]) == 4 else image[i],
                )[0]
            )
            for i in seen
        }

    def _fit(
        self, seen: list[int], image: dict[int, np.ndarray], capture_ns: int
    ) -> _Homography | NoPose:
        tol = self.max_reference_error_px

        def fit(ids: list[int], method: int) -> np.ndarray | None:
            # Table -> image, so that the RANSAC threshold is in pixels, whatever the unit.
            h, _ = cv2.findHomography(
                np.concatenate([self._ref_table[i] for i in ids]),
                np.concatenate([image[i] for i in ids]),
                method, 1.5 * tol, maxIters=500,
            )  # fmt: skip
            if h is None or not np.all(np.isfinite(h)) or abs(np.linalg.det(h)) < 1e-12:
                return None
            return np.asarray(h, dtype=np.float64)

        h = fit(seen, cv2.RANSAC)
        if h is None:
            return NoPose(
                NoPoseReason.REFERENCES_INCONSISTENT, f"no homography fits references {_ids(seen)}"
            )
        # A reference off the others is left out (and named once): a moved marker or a wrong
        # --reference must not bend the table.
        errors = self._centre_errors(h, seen, image)
        good = [i for i in seen if errors[i] <= tol]
        bad = [i for i in seen if errors[i] > tol]
        for i in bad:
            if i not in self._warned:
                self._warned.add(i)
                self.warnings.append(
                    f"reference {i} is {errors[i]:.1f} px off the homography of the others: "
                    "moved, or its --reference position or angle is wrong; left out"
                )
        if len(good) < self.min_references:
            return NoPose(
                NoPoseReason.REFERENCES_INCONSISTENT,
                f"references {_ids(bad)} are off the homography of {_ids(good)} by up to "
                f"{max(errors[i] for i in bad):.1f} px (limit {tol:g} px)",
            )
        # Least squares over every corner of the references that agree.
        h = fit(good, 0)
        if h is None:
            return NoPose(NoPoseReason.REFERENCES_INCONSISTENT, "the fit failed")
        errs = np.array(list(self._centre_errors(h, good, image).values()))
        return _Homography(np.linalg.inv(h), h, capture_ns, float(np.sqrt(np.mean(errs**2))))

    def measure(
        self, frame: np.ndarray, capture_ns: int | None = None
    ) -> TableMeasurement | NoPose:
        """The robot's pose in this frame. capture_ns (default now) ages the kept homography."""
        now = time.monotonic_ns() if capture_ns is None else capture_ns
        gray = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        if self.calibration is not None and not self._checked_size:
            self.calibration.check_size(gray.shape[1], gray.shape[0], "the source")
            self._checked_size = True
        found = self._detect(gray)
        seen = [i for i in self.references if i in found]
        image = {i: self._image_points(found[i]) for i in seen}
        fresh = False
        failure: NoPose | None = None
        if len(seen) >= self.min_references:
            fit = self._fit(seen, image, now)
            if isinstance(fit, _Homography):
                self._homography, fresh = fit, True
            else:
                failure = fit
        kept = self._homography
        if not fresh:
            if kept is None:
                return failure or NoPose(
                    NoPoseReason.TOO_FEW_REFERENCES,
                    f"{len(seen)} of {len(self.references)} seen ({_ids(seen)}), "
                    f"{self.min_references} needed",
                )
            age_ns = now - kept.capture_ns
            if age_ns > self.max_homography_age_ns:
                return failure or NoPose(
                    NoPoseReason.HOMOGRAPHY_TOO_OLD,
                    f"{len(seen)} of {len(self.references)} seen ({_ids(seen)}), "
                    f"{self.min_references} needed; the last homography is {age_ns / 1e9:.1f} s "
                    f"old (limit {self.max_homography_age_ns / 1e9:g} s)",
                )
            # The references still seen must sit where the kept homography puts them.
            worst = max(self._centre_errors(kept.table_to_image, seen, image).values(), default=0.0)
            if worst > self.max_reference_error_px:
                self._homography = None  # wrong from now on; only a new fit brings it back
                return NoPose(
                    NoPoseReason.CAMERA_MOVED,
                    f"references {_ids(seen)} are {worst:.1f} px from where the homography "
                    f"kept since {age_ns / 1e9:.1f} s ago puts them (limit "
                    f"{self.max_reference_error_px:g} px)",
                )
        robot = found.get(self.robot_id)
        if robot is None:
            return NoPose(NoPoseReason.NO_ROBOT, f"marker {self.robot_id} not found")
        assert self._homography is not None
        h = self._homography
        corners = cv2.perspectiveTransform(self._undistort(robot)[None], h.image_to_table)[0]
        centre = _centre(corners)
        # The marker's x axis: the mean of its top and bottom edges, on the table plane.
        axis = (corners[1] - corners[0]) + (corners[2] - corners[3])
        theta = math.atan2(axis[1], axis[0]) + self.heading_offset
        return TableMeasurement(
            float(centre[0]), float(centre[1]), wrap_angle(theta),
            quality=1.0 if fresh else 0.8, fresh_homography=fresh, references_seen=len(seen),
            homography_age_s=(now - h.capture_ns) / 1e9,
        )  # fmt: skip


def _ids(ids: list[int]) -> str:
    return "ids " + ", ".join(map(str, ids)) if ids else "none"


def _reprojection_errors(
    table_to_image: np.ndarray, table: np.ndarray, image: np.ndarray
) -> np.ndarray:
    projected = cv2.perspectiveTransform(table[None].astype(np.float64), table_to_image)[0]
    return np.asarray(np.linalg.norm(projected - image, axis=1))


def _centre(c: np.ndarray) -> np.ndarray:
    """Intersection of the diagonals c0-c2 and c1-c3 (perspective-correct, unlike the mean)."""
    p, r = c[0], c[2] - c[0]
    q, s = c[1], c[3] - c[1]
    denom = r[0] * s[1] - r[1] * s[0]
    if abs(denom) < 1e-12:
        return np.asarray(c.mean(axis=0))
    t = ((q[0] - p[0]) * s[1] - (q[1] - p[1]) * s[0]) / denom
    return np.asarray(p + t * r)


def render_scene(
    size: tuple[int, int],
    table_to_image: np.ndarray,
    markers: list[tuple[int, float, float, float, float]],
    dictionary_name: str = "DICT_4X4_50",
) -> np.ndarray:
    """A grey image of the table with markers drawn at known table poses (see synth)."""
    from .synth import render_scene as render

    return render(size, table_to_image, markers, dictionary_name)


# --- the camera ---------------------------------------------------------------------------------


def driver_capture_ns(pos_ms: float, read_ns: int) -> int | None:
    """The capture time from OpenCV's CAP_PROP_POS_MSEC of a V4L2 frame (the driver's buffer
    timestamp), or None when it is not plausibly CLOCK_MONOTONIC: within 5 s before read()."""
    if not (math.isfinite(pos_ms) and pos_ms > 0):
        return None
    stamp_ns = int(pos_ms * 1e6)
    # Some drivers (vivid) stamp a frame a little ahead of the dequeue: never after read().
    if -100_000_000 <= read_ns - stamp_ns <= 5_000_000_000:
        return min(stamp_ns, read_ns)
    return None


class FrameSource:
    """A camera or a video file, with each frame's capture time on CLOCK_MONOTONIC.

    V4L2: the driver's buffer timestamp (when the frame was captured, not when read() returned:
    frames queued in the driver are older than they look), when it is plausibly on
    CLOCK_MONOTONIC (within a few seconds before now); else the time read() returns, said once.
    Video file: the playback start plus the frame's own presentation time, and played at that
    pace, like a camera.
    """

    def __init__(self, source: str, log: Callable[[str], None]) -> None:
        self.source = source
        self.log = log
        self.is_file = Path(source).is_file()
        if source.isdigit():
            self.cap = cv2.VideoCapture(int(source), cv2.CAP_V4L2)
        elif source.startswith("/dev/video"):
            self.cap = cv2.VideoCapture(source, cv2.CAP_V4L2)
        elif self.is_file:
            self.cap = cv2.VideoCapture(source)
        else:
            raise ArucoConfigError(f"--source {source!r}: no such camera or video file")
        if not self.cap.isOpened():
            raise ArucoConfigError(f"--source {source!r}: OpenCV cannot open it")
        self._t0_ns: int | None = None
        self._pts0_ms = 0.0
        self._warned_stamp = False
        self.driver_stamps = self.read_stamps = 0
        self.read_minus_capture_ns: list[int] = []
        """read() return minus the capture time used, per frame (kept bounded)"""

    def read(self) -> tuple[np.ndarray, int] | None:
        ok, frame = self.cap.read()
        read_ns = time.monotonic_ns()
        if not ok:
            return None
        pos_ms = self.cap.get(cv2.CAP_PROP_POS_MSEC)
        if self.is_file:
            capture_ns = self._file_time(pos_ms, read_ns)
        else:
            capture_ns = self._driver_time(pos_ms, read_ns)
        if len(self.read_minus_capture_ns) < 100_000:
            # A file's frame is had at its due time at the earliest (read ahead, then paced).
            had_ns = time.monotonic_ns() if self.is_file else read_ns
            self.read_minus_capture_ns.append(had_ns - capture_ns)
        return frame, capture_ns

    def _file_time(self, pos_ms: float, read_ns: int) -> int:
        if not math.isfinite(pos_ms) or pos_ms < 0:
            return read_ns
        if self._t0_ns is None:
            self._t0_ns, self._pts0_ms = read_ns, pos_ms
        capture_ns = self._t0_ns + int((pos_ms - self._pts0_ms) * 1e6)
        delay = (capture_ns - time.monotonic_ns()) / 1e9
        if delay > 0:  # a file plays at its own pace, like a camera
            time.sleep(delay)
        return capture_ns

    def _driver_time(self, pos_ms: float, read_ns: int) -> int:
        if not (math.isfinite(pos_ms) and pos_ms > 0):
            return read_ns  # OpenCV gives no stamp for the first frame (or the backend none)
        stamp_ns = driver_capture_ns(pos_ms, read_ns)
        if stamp_ns is not None:
            self.driver_stamps += 1
            return stamp_ns
        self.read_stamps += 1
        if not self._warned_stamp:
            self._warned_stamp = True
            self.log(
                f"{self.source}: the driver's frame timestamps are not on CLOCK_MONOTONIC "
                f"({pos_ms:.0f} ms); stamping frames when they are read (queued frames will "
                "look younger than they are)"
            )
        return read_ns

    @property
    def stamp_kind(self) -> str:
        if self.is_file:
            return "file"
        return f"driver {self.driver_stamps}, read {self.read_stamps}"

    @property
    def size(self) -> tuple[int, int]:
        return (
            int(self.cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
            int(self.cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
        )

    def release(self) -> None:
        self.cap.release()


@dataclass
class NoPoseLog:
    """Says why frames have no pose: at each change of reason, and a count every `every_s`."""

    log: Callable[[str], None]
    every_s: float = 10.0
    counts: Counter[NoPoseReason] = field(default_factory=Counter)
    total: Counter[NoPoseReason] = field(default_factory=Counter)
    _last: NoPoseReason | None = None
    _without: int = 0
    _next_summary: float | None = None

    def frame(self, number: int, result: TableMeasurement | NoPose) -> None:
        now = time.monotonic()
        if self._next_summary is None:
            self._next_summary = now + self.every_s
        if isinstance(result, NoPose):
            self.counts[result.reason] += 1
            self.total[result.reason] += 1
            self._without += 1
            if result.reason is not self._last:
                self.log(f"frame {number}: no pose: {result}")
            self._last = result.reason
        elif self._last is not None:
            self.log(f"frame {number}: pose again after {self._without} frames without")
            self._last, self._without = None, 0
        if now >= self._next_summary:
            if self.counts:
                self.log(f"frames without a pose in the last {self.every_s:g} s: {self.summary()}")
            self.counts.clear()
            self._next_summary = now + self.every_s

    def summary(self, counts: Counter[NoPoseReason] | None = None) -> str:
        c = self.counts if counts is None else counts
        return ", ".join(f"{n} {r.name.lower()}" for r, n in c.most_common()) or "none"


def run_tracker(
    tracker: ArucoTracker,
    source: str,
    service: str,
    iceoryx2_config: Path | None,
    *,
    source_id: int,
    max_frames: int | None,
    print_poses: bool,
) -> int:
    from .transport import PosePublisher, Shutdown

    aruco_log = logger("aruco")

    def log(message: str) -> None:
        say(aruco_log, message)

    if max_frames is not None and max_frames <= 0:
        raise ArucoConfigError(f"--max-frames must be > 0, got {max_frames}")
    if tracker.reference_size is None:
        log(
            "no --reference-size: the homography uses the reference markers' centres, so at "
            "least 4 must be seen in every frame; with it, any 3 do"
        )
    cam = FrameSource(source, log)
    if tracker.calibration is not None:
        width, height = cam.size
        if width and height:
            tracker.calibration.check_size(width, height, f"--source {source}")
    frames = found = 0
    reasons = NoPoseLog(log)
    try:
        with PosePublisher(
            service, iceoryx2_config, node_name="softgait-vision-aruco", source_id=source_id
        ) as publisher:
            while max_frames is None or frames < max_frames:
                got = cam.read()
                if got is None:
                    break
                frame, capture_ns = got
                frames += 1
                m = tracker.measure(frame, capture_ns)
                while tracker.warnings:
                    log(tracker.warnings.pop(0))
                reasons.frame(frames, m)
                if isinstance(m, NoPose):
                    publisher.publish(
                        0.0, 0.0, 0.0, quality=0.0, capture_ns=capture_ns, valid=False
                    )
                    continue
                found += 1
                pose = publisher.publish(
                    m.x, m.y, m.theta, quality=m.quality, capture_ns=capture_ns
                )
                if print_poses:
                    print(
                        f"frame {frames}: x {pose.x:.3f} y {pose.y:.3f} "
                        f"theta {math.degrees(pose.theta):.2f} deg",
                        flush=True,
                    )
    except (KeyboardInterrupt, Shutdown):
        pass  # SIGINT / SIGTERM: the `with` has removed the node
    except CalibrationError as e:
        raise ArucoConfigError(str(e)) from None
    finally:
        cam.release()
    lag = sorted(cam.read_minus_capture_ns)
    lag_text = (
        f"; capture to read {lag[len(lag) // 2] / 1e6:.1f} ms median (stamps: {cam.stamp_kind})"
        if lag
        else ""
    )
    log(
        f"{frames} frames, robot found in {found}; without a pose: "
        f"{reasons.summary(reasons.total)}{lag_text}"
    )
    return 0
