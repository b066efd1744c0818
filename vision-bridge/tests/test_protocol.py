"""The status decoder against driver-can's test vectors, and the DBC (cantools) agrees."""

import json
from pathlib import Path
from typing import Any

import pytest

from softgait_vision.protocol import FrameError, Status, decode_status, encode_status

DRIVER_CAN = Path(__file__).resolve().parents[2] / "driver-can"
VECTORS = json.loads((DRIVER_CAN / "test-vectors.json").read_text())["vectors"]
STATUS = [v for v in VECTORS if v.get("decoded", {}).get("kind") == "status"]
STATUS_ERRORS = [v for v in VECTORS if "error" in v and 0x180 <= int(v["id"], 16) <= 0x1FF]


def test_there_are_vectors() -> None:
    assert len(STATUS) >= 4 and len(STATUS_ERRORS) >= 4


@pytest.mark.parametrize("v", STATUS, ids=[v["name"] for v in STATUS])
def test_status_vectors_decode_and_encode(v: dict[str, Any]) -> None:
    can_id, data = int(v["id"], 16), bytes.fromhex(v["data"])
    s = decode_status(can_id, data)
    d = v["decoded"]
    assert (s.node, s.channel, s.seq_seen, s.duty_pct, s.current_ma) == (
        d["node"],
        d["channel"],
        d["seq_seen"],
        d["duty_pct"],
        d["current_ma"],
    )
    assert s.temperature_c == pytest.approx(d["temperature_c"])
    assert s.activated == d["activated"]
    assert sorted(s.faults) == sorted(d["faults"])
    assert encode_status(s) == (can_id, data)


@pytest.mark.parametrize("v", STATUS_ERRORS, ids=[v["name"] for v in STATUS_ERRORS])
def test_bad_status_frames_are_rejected(v: dict[str, Any]) -> None:
    with pytest.raises(FrameError) as e:
        decode_status(int(v["id"], 16), bytes.fromhex(v["data"]))
    assert e.value.kind == v["error"]


def test_dbc_agrees_with_the_decoder() -> None:
    cantools = pytest.importorskip("cantools")
    db = cantools.database.load_file(str(DRIVER_CAN / "sma.dbc"))
    for v in STATUS:
        can_id, data = int(v["id"], 16), bytes.fromhex(v["data"])
        signals = db.decode_message(can_id, data, decode_choices=False)
        s = decode_status(can_id, data)
        assert signals["Channel"] == s.channel
        assert signals["Activated"] == int(s.activated)
        assert signals["Temperature"] == pytest.approx(s.temperature_c)


def test_encode_round_trip() -> None:
    s = Status(5, 2, 9, 30, 1234, -3.5, True, ("overcurrent",))
    assert decode_status(*encode_status(s)) == s
