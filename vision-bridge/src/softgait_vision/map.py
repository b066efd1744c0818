"""The table the robot walks on, from the daemon's map TOML, and what the robot's disc touches.

```toml
[table]
bounds = [0, 0, 300, 200]      # x0, y0, x1, y1, in the rewards' length unit
robot_radius = 15
[[circle]]
center = [150, 100]
radius = 40
[[polygon]]
points = [[200, 20], [240, 20], [240, 60]]
```

The same schema and rules as the daemon's reader (daemon/src/map.rs) and the planner's
`Map::validate` (planner/src/route.rs): unknown keys are refused; bounds finite with x0 < x1 and
y0 < y1; robot_radius finite, >= 0 and less than half the table's shorter side; circles finite
with radius > 0; polygons of 3 to 1024 finite points; at most 10000 obstacles. The contact tests
are the planner's too (`contact_along`): a disc touches a circle when the centres are closer than
the radii's sum, a polygon when the centre is closer to it than the radius (or inside it), and the
table's edge when it is not wholly inside the bounds; a move is the disc swept along the straight
segment from the old centre to the new one.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

MAX_MAP_BYTES = 1 << 20
"""A map file is a description: a few kB (the daemon refuses more than this too)."""
MAX_POLYGON_POINTS = 1024
MAX_OBSTACLES = 10_000

Point = tuple[float, float]

EDGE = "edge"
"""The name of the table's edge as an obstacle; the others are `circle I` and `polygon I`."""


class MapError(ValueError):
    """A map file cannot be used; the message names the file and what is wrong."""


@dataclass(frozen=True)
class Circle:
    center: Point
    radius: float


@dataclass(frozen=True)
class Polygon:
    points: tuple[Point, ...]


@dataclass(frozen=True)
class Map:
    bounds: tuple[float, float, float, float]
    robot_radius: float
    circles: tuple[Circle, ...] = ()
    polygons: tuple[Polygon, ...] = ()

    def validate(self) -> None:
        """The planner's rules (`Map::validate`); raises MapError without a file name."""
        x0, y0, x1, y1 = self.bounds
        if not all(math.isfinite(v) for v in self.bounds) or x0 >= x1 or y0 >= y1:
            raise MapError(
                f"table bounds {list(self.bounds)}: expected finite [x0, y0, x1, y1] "
                "with x0 < x1 and y0 < y1"
            )
        r = self.robot_radius
        if not (math.isfinite(r) and r >= 0):
            raise MapError(f"robot_radius {r}: expected a finite number >= 0")
        if 2 * r >= min(x1 - x0, y1 - y0):
            raise MapError(f"robot_radius {r}: the robot does not fit on the table")
        if len(self.circles) + len(self.polygons) > MAX_OBSTACLES:
            raise MapError(f"more than {MAX_OBSTACLES} obstacles")
        for i, c in enumerate(self.circles):
            if not (all(math.isfinite(v) for v in c.center) and math.isfinite(c.radius)):
                raise MapError(f"circle {i}: center and radius must be finite, radius > 0")
            if not c.radius > 0:
                raise MapError(f"circle {i}: radius {c.radius:g}: expected radius > 0")
        for i, p in enumerate(self.polygons):
            if not 3 <= len(p.points) <= MAX_POLYGON_POINTS:
                raise MapError(
                    f"polygon {i}: needs 3 to {MAX_POLYGON_POINTS} points, has {len(p.points)}"
                )
            if not all(math.isfinite(v) for q in p.points for v in q):
                raise MapError(f"polygon {i}: every point must be finite")

    @property
    def names(self) -> list[str]:
        """Every obstacle's name, in the order `contacts_along` reports them."""
        return (
            [EDGE]
            + [f"circle {i}" for i in range(len(self.circles))]
            + [f"polygon {i}" for i in range(len(self.polygons))]
        )

    def contacts_at(self, p: Point) -> list[str]:
        """What the disc centred at p touches (names, see `names`)."""
        return self.contacts_along(p, p)

    def contacts_along(self, a: Point, b: Point) -> list[str]:
        """Everything the disc touches while its centre moves straight from a to b."""
        r = self.robot_radius
        x0, y0, x1, y1 = self.bounds
        found = []

        # The free region for the centre is the table shrunk by r: convex, so a segment is in it
        # when both of its ends are.
        def inside(p: Point) -> bool:
            return p[0] - r >= x0 and p[0] + r <= x1 and p[1] - r >= y0 and p[1] + r <= y1

        if not (inside(a) and inside(b)):
            found.append(EDGE)
        for i, c in enumerate(self.circles):
            if point_segment_distance(c.center, a, b) < c.radius + r:
                found.append(f"circle {i}")
        for i, poly in enumerate(self.polygons):
            d = polygon_segment_distance(poly.points, a, b)
            if d < r or (r == 0 and d == 0):
                found.append(f"polygon {i}")
        return found


def point_segment_distance(p: Point, a: Point, b: Point) -> float:
    """Distance from p to the segment a-b."""
    abx, aby = b[0] - a[0], b[1] - a[1]
    len2 = abx * abx + aby * aby
    t = 0.0
    if len2 > 0:
        t = min(1.0, max(0.0, ((p[0] - a[0]) * abx + (p[1] - a[1]) * aby) / len2))
    return math.hypot(p[0] - (a[0] + t * abx), p[1] - (a[1] + t * aby))


def _cross(o: Point, a: Point, b: Point) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def _segments_cross(a: Point, b: Point, c: Point, d: Point) -> bool:
    d1, d2 = _cross(a, b, c), _cross(a, b, d)
    d3, d4 = _cross(c, d, a), _cross(c, d, b)
    return ((d1 > 0 > d2) or (d1 < 0 < d2)) and ((d3 > 0 > d4) or (d3 < 0 < d4))


def point_in_polygon(p: Point, pts: tuple[Point, ...]) -> bool:
    inside = False
    n = len(pts)
    for i in range(n):
        a, b = pts[i], pts[(i + 1) % n]
        if (a[1] > p[1]) != (b[1] > p[1]):
            x = a[0] + (p[1] - a[1]) / (b[1] - a[1]) * (b[0] - a[0])
            if p[0] < x:
                inside = not inside
    return inside


def polygon_segment_distance(pts: tuple[Point, ...], a: Point, b: Point) -> float:
    """Distance from the segment a-b to a polygon (0 when they overlap)."""
    if point_in_polygon(a, pts) or point_in_polygon(b, pts):
        return 0.0
    best = math.inf
    n = len(pts)
    for i in range(n):
        c, d = pts[i], pts[(i + 1) % n]
        if _segments_cross(a, b, c, d):
            return 0.0
        best = min(
            best,
            point_segment_distance(c, a, b),
            point_segment_distance(d, a, b),
            point_segment_distance(a, c, d),
            point_segment_distance(b, c, d),
        )
    return best


# --- the file -----------------------------------------------------------------------------------

_KEYS: dict[str, set[str]] = {
    "": {"table", "circle", "polygon"},
    "table": {"bounds", "robot_radius"},
    "circle": {"center", "radius"},
    "polygon": {"points"},
}
_HEADER = re.compile(r"^\s*(\[\[?)\s*([A-Za-z0-9_-]+)\s*\]\]?")


def _key_line(text: str, section: str, index: int | None, key: str) -> int | None:
    """The line (from 1) where `key` is set in [section] (the index-th [[section]]), if found."""
    current, count = "", -1
    key_re = re.compile(rf"^\s*[\"']?{re.escape(key)}[\"']?\s*[=.]")
    for n, line in enumerate(text.splitlines(), start=1):
        m = _HEADER.match(line)
        if m:
            current = m.group(2)
            if current == section:
                count += 1
            if section == "" and current == key:
                return n
            continue
        in_section = current == section and (index is None or count == index)
        if in_section and key_re.match(line):
            return n
    return None


def _number(v: Any, what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise MapError(f"{what}: expected a number, got {v!r}")
    return float(v)


def _numbers(v: Any, n: int | None, what: str) -> list[float]:
    if not isinstance(v, list) or (n is not None and len(v) != n):
        count = f"{n} numbers" if n is not None else "a list of numbers"
        raise MapError(f"{what}: expected {count}, got {v!r}")
    return [_number(x, what) for x in v]


def parse_map(text: str, source: str) -> Map:
    """Parses a map's text; errors start with `source`: '{source}: line 6: unknown key ...'."""

    def unknown(d: dict[str, Any], section: str, index: int | None, where: str) -> None:
        extra = sorted(set(d) - _KEYS[section])
        if extra:
            line = _key_line(text, section, index, extra[0])
            at = f"line {line}: " if line is not None else ""
            expected = ", ".join(sorted(_KEYS[section]))
            raise MapError(
                f"{source}: {at}unknown key {extra[0]!r} in {where} (expected {expected})"
            )

    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise MapError(f"{source}: {e}") from None  # tomllib says "(at line L, column C)"
    unknown(doc, "", None, "the map")
    try:
        table = doc.get("table")
        if not isinstance(table, dict):
            raise MapError("missing [table] (bounds, robot_radius)")
        unknown(table, "table", None, "[table]")
        for key in ("bounds", "robot_radius"):
            if key not in table:
                raise MapError(f"[table]: missing {key}")
        b = _numbers(table["bounds"], 4, "table bounds")
        radius = _number(table["robot_radius"], "robot_radius")
        circles = []
        for i, c in enumerate(_array(doc, "circle")):
            unknown(c, "circle", i, f"circle {i}")
            if "center" not in c or "radius" not in c:
                raise MapError(f"circle {i}: needs center and radius")
            x, y = _numbers(c["center"], 2, f"circle {i}: center")
            circles.append(Circle((x, y), _number(c["radius"], f"circle {i}: radius")))
        polygons = []
        for i, p in enumerate(_array(doc, "polygon")):
            unknown(p, "polygon", i, f"polygon {i}")
            if "points" not in p:
                raise MapError(f"polygon {i}: needs points")
            if not isinstance(p["points"], list):
                raise MapError(f"polygon {i}: points: expected a list of [x, y]")
            pts = []
            for k, q in enumerate(p["points"]):
                qx, qy = _numbers(q, 2, f"polygon {i}: point {k}")
                pts.append((qx, qy))
            polygons.append(Polygon(tuple(pts)))
        m = Map((b[0], b[1], b[2], b[3]), radius, tuple(circles), tuple(polygons))
        m.validate()
    except MapError as e:
        if str(e).startswith(f"{source}: "):
            raise
        raise MapError(f"{source}: {e}") from None
    return m


def _array(doc: dict[str, Any], name: str) -> list[dict[str, Any]]:
    v = doc.get(name, [])
    if not isinstance(v, list) or not all(isinstance(x, dict) for x in v):
        raise MapError(f"{name} must be an array of tables ([[{name}]])")
    return v


def read_map(path: str | Path) -> Map:
    """Reads and parses a map file (at most MAX_MAP_BYTES)."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            data = f.read(MAX_MAP_BYTES + 1)
    except OSError as e:
        raise MapError(f"cannot read map {path}: {e.strerror}") from None
    if len(data) > MAX_MAP_BYTES:
        raise MapError(f"map {path}: larger than {MAX_MAP_BYTES} bytes")
    try:
        text = data.decode()
    except UnicodeDecodeError as e:
        raise MapError(f"map {path}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    return parse_map(text, f"map {path}")
