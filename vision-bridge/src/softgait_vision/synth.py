"""Synthetic camera images of the table for tests and the benchmark: markers rendered at known
table poses, then degraded as a webcam degrades them (lens distortion, blur, noise, JPEG, an
occluded marker, a nudged camera)."""

from __future__ import annotations

import math

import cv2
import numpy as np

from .aruco import dictionary


def render_scene(
    size: tuple[int, int],
    table_to_image: np.ndarray,
    markers: list[tuple[int, float, float, float, float]],
    dictionary_name: str = "DICT_4X4_50",
    base: np.ndarray | None = None,
) -> np.ndarray:
    """A grey image of the table with markers drawn at known table poses.

    markers: (id, x, y, theta_rad, side) in table units; table_to_image: a 3x3 homography;
    base: an image to draw on (a copy is drawn on), e.g. the still reference markers.
    """
    width, height = size
    image = np.full((height, width), 200, dtype=np.uint8) if base is None else base.copy()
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


def table_view(size: tuple[int, int], table: tuple[float, float] = (600.0, 400.0)) -> np.ndarray:
    """A table_to_image homography: the table filling most of the image, seen a little from one
    side (a real perspective, not just a scale): the rendered-image tests' view at 1280x800,
    stretched to the image size."""
    width, height = size
    tw, th = table
    quad = np.array([[150, 80], [1130, 60], [1240, 760], [40, 740]], dtype=np.float64)
    quad *= [width / 1280.0, height / 800.0]
    src = np.array([[0, 0], [tw, 0], [tw, th], [0, th]], dtype=np.float32)
    return np.asarray(cv2.getPerspectiveTransform(src, quad.astype(np.float32)))


def camera_matrix(size: tuple[int, int], focal: float = 1.0) -> np.ndarray:
    """A pinhole camera of focal length focal x the image width, principal point at the centre."""
    width, height = size
    f = focal * width
    return np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1]], dtype=np.float64)


_distortion_maps: dict[bytes, np.ndarray] = {}


def distort(image: np.ndarray, k: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """The image an ideal pinhole image becomes through a lens with these distortion
    coefficients: each output (distorted) pixel samples the ideal image where it came from."""
    height, width = image.shape[:2]
    key = np.asarray(k).tobytes() + np.asarray(dist).tobytes() + bytes(f"{width}x{height}", "ascii")
    ideal = _distortion_maps.get(key)
    if ideal is None:
        xs, ys = np.meshgrid(
            np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64)
        )
        pts = np.stack([xs.ravel(), ys.ravel()], axis=1).reshape(-1, 1, 2)
        ideal = np.asarray(cv2.undistortPoints(
            pts, k, dist, R=None, P=k,
            criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-6),
        )).reshape(height, width, 2).astype(np.float32)  # fmt: skip
        if len(_distortion_maps) > 8:  # a few lenses at a few sizes; bounded
            _distortion_maps.clear()
        _distortion_maps[key] = ideal
    return np.asarray(
        cv2.remap(image, ideal[..., 0], ideal[..., 1], cv2.INTER_LINEAR, borderValue=200)
    )


def defocus(image: np.ndarray, radius: float) -> np.ndarray:
    """Out of focus: a disc of this radius (pixels)."""
    r = max(1, math.ceil(radius))
    kernel = np.zeros((2 * r + 1, 2 * r + 1), np.float32)
    cv2.circle(kernel, (r, r), round(radius), 1.0, -1, cv2.LINE_AA)
    return cv2.filter2D(image, -1, kernel / kernel.sum())


def motion_blur(image: np.ndarray, length: int, angle_deg: float = 30.0) -> np.ndarray:
    """The camera or the robot moving during the exposure: a line of this length (pixels)."""
    n = max(1, int(length))
    kernel = np.zeros((n, n), np.float32)
    kernel[n // 2, :] = 1.0
    rot = cv2.getRotationMatrix2D(((n - 1) / 2, (n - 1) / 2), angle_deg, 1.0)
    line = np.asarray(cv2.warpAffine(kernel, rot, (n, n)))
    return np.asarray(cv2.filter2D(image, -1, line / line.sum()))


def sensor_noise(image: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Per-pixel Gaussian noise of this standard deviation (grey levels)."""
    noisy = image.astype(np.float32) + rng.normal(0.0, sigma, image.shape).astype(np.float32)
    return np.clip(noisy, 0, 255).astype(np.uint8)


def jpeg(image: np.ndarray, quality: int) -> np.ndarray:
    ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return np.asarray(cv2.imdecode(data, cv2.IMREAD_UNCHANGED))


def cover_marker(
    image: np.ndarray,
    table_to_image: np.ndarray,
    x: float,
    y: float,
    side: float,
    fraction: float = 0.3,
    level: int = 255,
) -> np.ndarray:
    """Covers a band across `fraction` of a marker (a cable, glare, the robot parked on it)."""
    out = image.copy()
    half = side / 2
    band = np.array(
        [[x - half - 2, y - half - 2], [x + half + 2, y - half - 2],
         [x + half + 2, y - half + side * fraction], [x - half - 2, y - half + side * fraction]],
    )  # fmt: skip
    poly = cv2.perspectiveTransform(band[None], table_to_image)[0]
    cv2.fillConvexPoly(out, np.round(poly).astype(np.int32), level, cv2.LINE_AA)
    return out


def nudge(table_to_image: np.ndarray, dx_px: float, dy_px: float) -> np.ndarray:
    """The same view after the camera was knocked: the image shifted by (dx, dy) pixels."""
    shift = np.array([[1, 0, dx_px], [0, 1, dy_px], [0, 0, 1]], dtype=np.float64)
    return np.asarray(shift @ table_to_image)


def rotation(rx_deg: float, ry_deg: float, rz_deg: float) -> np.ndarray:
    rvec = np.radians([rx_deg, ry_deg, 0.0])
    tilt = np.asarray(cv2.Rodrigues(rvec)[0])
    c, s = math.cos(math.radians(rz_deg)), math.sin(math.radians(rz_deg))
    return np.asarray(tilt @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]))


def planar_view(
    plane_image: np.ndarray,
    units_per_px: float,
    size: tuple[int, int],
    k: np.ndarray,
    r: np.ndarray,
    centre: np.ndarray,
    background: int = 128,
) -> np.ndarray:
    """A flat printed image (e.g. a ChArUco board, units_per_px of its size a pixel) seen by an
    ideal pinhole camera k, the plane rotated by r with its middle at `centre` (camera frame)."""
    h, w = plane_image.shape[:2]
    middle = np.array([w * units_per_px / 2, h * units_per_px / 2, 0.0])
    t = np.asarray(centre, dtype=np.float64) - r @ middle
    # Plane pixel u (centre of [u, u+1)) is at plane coordinate (u + 0.5) * units_per_px.
    s = np.array(
        [[units_per_px, 0, units_per_px / 2], [0, units_per_px, units_per_px / 2], [0, 0, 1]]
    )
    homography = k @ np.c_[r[:, :2], t] @ s
    return np.asarray(
        cv2.warpPerspective(
            plane_image, homography, size, flags=cv2.INTER_AREA, borderValue=background
        )
    )
