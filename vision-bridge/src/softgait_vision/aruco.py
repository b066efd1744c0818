"""`softgait-vision aruco`: the robot's pose on the table from an ArUco marker.

A fixed camera looks at the table. Four (or more) reference markers lie on the table at known
positions (their centres, in table units); the homography from their image centres to those
positions maps any point of the table plane from the image to the table. The robot carries one
marker: its centre gives x, y and its x axis (from the left edge's midpoint to the right edge's)
gives theta, plus a fixed heading offset to the robot's forward axis.

The homography is exact for points on the table plane. A robot marker raised above the table by h
is seen displaced by about h * (distance from the point under the camera) / (camera height):
place the reference markers at the robot marker's height, or keep h small.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .rewards import wrap_angle


class ArucoConfigError(ValueError):
    """A bad tracker option; the message names it."""


@dataclass(frozen=True)
class Reference:
    marker_id: int
    x: float
    y: float


def parse_reference(text: str) -> Reference:
    """'ID:X:Y' -> Reference."""
    parts = text.split(":")
    if len(parts) != 3:
        raise ArucoConfigError(f"--reference {text!r}: expected ID:X:Y, e.g. 1:0:0")
    try:
        ref = Reference(int(parts[0]), float(parts[1]), float(parts[2]))
    except ValueError:
        raise ArucoConfigError(
            f"--reference {text!r}: ID must be an integer, X and Y numbers"
        ) from None
    if not (math.isfinite(ref.x) and math.isfinite(ref.y)):
        raise ArucoConfigError(f"--reference {text!r}: X and Y must be finite")
    return ref


def dictionary(name: str) -> cv2.aruco.Dictionary:
    code = getattr(cv2.aruco, name, None)
    if not name.startswith("DICT_") or not isinstance(code, int):
        known = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_"))
        raise ArucoConfigError(f"unknown ArUco dictionary {name!r}; one of {', '.join(known)}")
    return cv2.aruco.getPredefinedDictionary(code)


@dataclass(frozen=True)
class TableMeasurement:
    x: float
    y: float
    theta: float
    """radians"""
    quality: float
    fresh_homography: bool


class ArucoTracker:
    """Detects markers in a frame and returns the robot's table pose (or None if not seen)."""

    def __init__(
        self,
        dictionary_name: str,
        robot_id: int,
        references: list[Reference],
        *,
        heading_offset_deg: float = 0.0,
    ) -> None:
        if len(references) < 4:
            raise ArucoConfigError(f"need at least 4 reference markers, got {len(references)}")
        ids = [r.marker_id for r in references]
        if len(set(ids)) != len(ids):
            raise ArucoConfigError(f"reference marker ids repeat: {ids}")
        if robot_id in ids:
            raise ArucoConfigError(f"robot marker {robot_id} is also a reference marker")
        table = np.array([(r.x, r.y) for r in references], dtype=np.float64)
        # Collinear references fix no homography.
        if np.linalg.matrix_rank(np.c_[table, np.ones(len(table))]) < 3:
            raise ArucoConfigError("the reference markers are collinear")
        self.dictionary = dictionary(dictionary_name)
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self.detector = cv2.aruco.ArucoDetector(self.dictionary, params)
        self.robot_id = robot_id
        self.references = {r.marker_id: (r.x, r.y) for r in references}
        self.heading_offset = math.radians(heading_offset_deg)
        self.homography: np.ndarray | None = None

    def measure(self, frame: np.ndarray) -> TableMeasurement | None:
        gray = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        corners, ids, _ = self.detector.detectMarkers(gray)
        if ids is None:
            return None
        found = {
            int(i): c.reshape(4, 2).astype(np.float64)
            for i, c in zip(ids.ravel(), corners, strict=False)
        }
        fresh = False
        seen = [i for i in self.references if i in found]
        if len(seen) >= 4:
            image_pts = np.array([_centre(found[i]) for i in seen])
            table_pts = np.array([self.references[i] for i in seen])
            h, _ = cv2.findHomography(image_pts, table_pts, 0)
            if h is not None:
                self.homography, fresh = h, True
        robot = found.get(self.robot_id)
        if robot is None or self.homography is None:
            return None
        # The marker's centre is where its diagonals cross (perspective-correct), not the mean.
        pts = cv2.perspectiveTransform(
            np.array([[_centre(robot), (robot[0] + robot[3]) / 2, (robot[1] + robot[2]) / 2]]),
            self.homography,
        )[0]
        centre, left, right = pts
        theta = math.atan2(right[1] - left[1], right[0] - left[0]) + self.heading_offset
        return TableMeasurement(
            float(centre[0]), float(centre[1]), wrap_angle(theta),
            quality=1.0 if fresh else 0.8, fresh_homography=fresh,
        )  # fmt: skip


def _centre(c: np.ndarray) -> np.ndarray:
    """Intersection of the diagonals c0-c2 and c1-c3."""
    p, r = c[0], c[2] - c[0]
    q, s = c[1], c[3] - c[1]
    denom = r[0] * s[1] - r[1] * s[0]
    if abs(denom) < 1e-12:
        return c.mean(axis=0)
    t = ((q[0] - p[0]) * s[1] - (q[1] - p[1]) * s[0]) / denom
    return p + t * r


# --- rendering synthetic scenes (tests, demos) -------------------------------------------------


def render_scene(
    size: tuple[int, int],
    table_to_image: np.ndarray,
    markers: list[tuple[int, float, float, float, float]],
    dictionary_name: str = "DICT_4X4_50",
) -> np.ndarray:
    """A grey image of the table with markers drawn at known table poses.

    markers: (id, x, y, theta_rad, side) in table units; table_to_image: a 3x3 homography.
    """
    width, height = size
    image = np.full((height, width), 200, dtype=np.uint8)
    d = dictionary(dictionary_name)
    for marker_id, x, y, theta, side in markers:
        px = 200
        bitmap = cv2.aruco.generateImageMarker(d, marker_id, px)
        border = px // 4
        bitmap = cv2.copyMakeBorder(
            bitmap, border, border, border, border, cv2.BORDER_CONSTANT, value=255
        )
        full = px + 2 * border
        scale = side * full / px  # the white border is part of the printed square
        c, s = math.cos(theta), math.sin(theta)
        # Bitmap corners TL, TR, BR, BL <- marker frame (-1,-1) (1,-1) (1,1) (-1,1) with the
        # marker's x axis along theta and its image-down axis along +theta+90 deg on the table.
        local = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=np.float64) * scale / 2
        table_corners = np.array([[x + c * u - s * v, y + s * u + c * v] for u, v in local])
        image_corners = cv2.perspectiveTransform(table_corners[None], table_to_image)[0]
        src = np.array([[0, 0], [full, 0], [full, full], [0, full]], dtype=np.float32)
        warp = cv2.getPerspectiveTransform(src, image_corners.astype(np.float32))
        warped = cv2.warpPerspective(
            bitmap, warp, (width, height), flags=cv2.INTER_AREA, borderValue=0
        )
        mask = cv2.warpPerspective(
            np.full_like(bitmap, 255), warp, (width, height), flags=cv2.INTER_NEAREST, borderValue=0
        )
        image[mask > 0] = warped[mask > 0]
    return image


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

    if max_frames is not None and max_frames <= 0:
        raise ArucoConfigError(f"--max-frames must be > 0, got {max_frames}")
    is_file = Path(source).is_file()
    if source.isdigit():
        cap = cv2.VideoCapture(int(source), cv2.CAP_V4L2)
    elif source.startswith("/dev/video"):
        cap = cv2.VideoCapture(source, cv2.CAP_V4L2)
    elif is_file:
        cap = cv2.VideoCapture(source)
    else:
        raise ArucoConfigError(f"--source {source!r}: no such camera or video file")
    if not cap.isOpened():
        raise ArucoConfigError(f"--source {source!r}: OpenCV cannot open it")
    fps = cap.get(cv2.CAP_PROP_FPS) if is_file else 0.0
    period = 1.0 / fps if fps and fps > 0 else 0.0
    frames = found = 0
    try:
        with PosePublisher(
            service, iceoryx2_config, node_name="softgait-vision-aruco", source_id=source_id
        ) as publisher:
            next_t = time.monotonic()
            while max_frames is None or frames < max_frames:
                ok, frame = cap.read()
                capture_ns = time.monotonic_ns()
                if not ok:
                    break
                frames += 1
                m = tracker.measure(frame)
                if m is None:
                    publisher.publish(
                        0.0, 0.0, 0.0, quality=0.0, capture_ns=capture_ns, valid=False
                    )
                else:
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
                if period:  # a file plays at its own frame rate, like a camera
                    next_t += period
                    delay = next_t - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
    except (KeyboardInterrupt, Shutdown):
        pass  # SIGINT / SIGTERM: the `with` has removed the node
    finally:
        cap.release()
    print(f"softgait-vision aruco: {frames} frames, robot found in {found}", file=sys.stderr)
    return 0
