"""The Python Pose mirrors the Rust one: type name, size, alignment, offsets, service settings."""

import ctypes
import dataclasses
from pathlib import Path

from conftest import run_json_lines

from softgait_vision import FLAG_SIMULATED, FLAG_VALID, SERVICE_SETTINGS, Pose
from softgait_vision.pose import pose_layout


def test_python_layout_is_packed_64_bytes() -> None:
    end = 0
    for name, offset, size in pose_layout():
        assert offset == end, f"{name} does not follow the previous field"
        end = offset + size
    assert end == ctypes.sizeof(Pose) == 64
    assert ctypes.alignment(Pose) == 8


def test_layout_matches_rust(pose_probe: Path) -> None:
    (rust,) = run_json_lines([pose_probe, "layout"])
    assert rust["type_name"] == Pose.type_name()
    assert rust["size"] == ctypes.sizeof(Pose)
    assert rust["alignment"] == ctypes.alignment(Pose)
    assert [(f["name"], f["offset"], f["size"]) for f in rust["fields"]] == pose_layout()
    assert rust["flags"] == {"VALID": FLAG_VALID, "SIMULATED": FLAG_SIMULATED}
    assert rust["settings"] == dataclasses.asdict(SERVICE_SETTINGS)
