"""The pose message: the Python mirror of `WirePose` in daemon/src/pose/wire.rs.

The layout is defined once, in Rust; this ctypes structure repeats it field for field. iceoryx2
refuses to connect a publisher and a subscriber whose type name, size or alignment differ, and the
cross-language tests (tests/test_rust_interop.py) check every field offset against the Rust side.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass

DEFAULT_SERVICE = "softgait/pose"
"""The service the daemon subscribes to by default (publish-subscribe and event share it)."""

POSE_TYPE_NAME = "softgait::PoseV1"

FLAG_VALID = 1 << 0
"""The robot was found in this frame; x, y, theta are meaningful."""
FLAG_SIMULATED = 1 << 1
"""The pose comes from the synthetic camera, not a real one."""


class Pose(ctypes.Structure):
    """One planar pose of the robot on the table, as seen by one camera frame.

    x, y: table length unit (the reward table's unit); theta: radians, counter-clockwise.
    capture_ns, publish_ns: CLOCK_MONOTONIC nanoseconds (`time.monotonic_ns()`).
    """

    _fields_ = [
        ("capture_ns", ctypes.c_uint64),
        ("publish_ns", ctypes.c_uint64),
        ("sequence", ctypes.c_uint64),
        ("x", ctypes.c_double),
        ("y", ctypes.c_double),
        ("theta", ctypes.c_double),
        ("quality", ctypes.c_float),
        ("flags", ctypes.c_uint32),
        ("source_id", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
    ]

    capture_ns: int
    publish_ns: int
    sequence: int
    x: float
    y: float
    theta: float
    quality: float
    flags: int
    source_id: int
    reserved: int

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name; must equal the Rust `#[type_name]`."""
        return POSE_TYPE_NAME

    @property
    def valid(self) -> bool:
        return bool(self.flags & FLAG_VALID)

    def copy(self) -> Pose:
        """A copy that outlives the shared-memory sample it was read from."""
        return Pose.from_buffer_copy(self)

    def as_dict(self) -> dict[str, int | float]:
        return {name: getattr(self, name) for name, *_ in self._fields_}

    def __repr__(self) -> str:
        return (
            f"Pose(seq={self.sequence}, x={self.x:.4f}, y={self.y:.4f}, theta={self.theta:.4f}, "
            f"quality={self.quality:.2f}, flags={self.flags:#x}, capture_ns={self.capture_ns})"
        )


def pose_layout() -> list[tuple[str, int, int]]:
    """(field, offset, size) of every field, for the layout test."""
    return [
        (name, getattr(Pose, name).offset, getattr(Pose, name).size) for name, *_ in Pose._fields_
    ]


@dataclass(frozen=True)
class ServiceSettings:
    """The service settings; must equal `ServiceSettings::DEFAULT` in daemon/src/pose/wire.rs.

    Whoever creates the service first fixes them and an opener asking for more fails, so both
    sides ask for exactly these.
    """

    subscriber_max_buffer_size: int = 16
    history_size: int = 1
    max_publishers: int = 4
    max_subscribers: int = 8
    max_nodes: int = 16
    max_notifiers: int = 4
    max_listeners: int = 8


SERVICE_SETTINGS = ServiceSettings()
