"""Decoding the SMA boards' status frames (driver-can/PROTOCOL.md, tested against its vectors).

Only what the synthetic camera needs: the status frame 0x180 + node, one per channel, whose flags
bit 0 is the activation feedback (the limb's actual behaviour).
"""

from __future__ import annotations

import struct
from typing import NamedTuple

STATUS_BASE = 0x180
STATUS_DLC = 8
FAULT_BITS = {
    1: "open_circuit",
    2: "overcurrent",
    3: "overtemperature",
    4: "on_time_limit",
    5: "command_timeout",
}


class FrameError(ValueError):
    """A frame that is not a valid status frame; `kind` matches the vectors' error names."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


class Status(NamedTuple):
    """One channel's status report. A NamedTuple, not a dataclass: the camera decodes every
    status frame on the bus (150 a second for the paper's robot), and in the emulated test guest
    building a frozen dataclass was a third of that cost."""

    node: int
    channel: int
    seq_seen: int
    duty_pct: int
    current_ma: int
    temperature_c: float
    activated: bool
    faults: tuple[str, ...]


def is_status_id(can_id: int) -> bool:
    return STATUS_BASE < can_id <= STATUS_BASE + 127


def decode_status(
    can_id: int, data: bytes, *, extended: bool = False, remote: bool = False
) -> Status:
    """Decodes one status frame; raises FrameError naming what is wrong."""
    if extended:
        raise FrameError("extended_id", f"29-bit identifier {can_id:#x} is not a status frame")
    if remote:
        raise FrameError("remote_frame", f"remote frame {can_id:#x} is not a status frame")
    if not is_status_id(can_id):
        raise FrameError("unknown_id", f"identifier {can_id:#05x} is not a status frame")
    if len(data) != STATUS_DLC:
        raise FrameError("wrong_length", f"status frame {can_id:#05x} has {len(data)} bytes, not 8")
    channel, seq_seen, duty, current, temp, flags = struct.unpack("<BBBHhB", bytes(data))
    # Several errors: the first field by byte wins (PROTOCOL.md), as in the Rust codec.
    if channel > 3:
        raise FrameError("channel_out_of_range", f"status channel {channel} is above 3")
    if duty > 100:
        raise FrameError("duty_out_of_range", f"status duty {duty} % is above 100")
    if flags & 0xC0:
        raise FrameError("reserved_bits", f"status frame {can_id:#05x} sets reserved flag bits")
    faults: tuple[str, ...] = ()
    if flags & 0x3E:
        faults = tuple(name for bit, name in FAULT_BITS.items() if flags & (1 << bit))
    return Status(
        node=can_id - STATUS_BASE,
        channel=channel,
        seq_seen=seq_seen,
        duty_pct=duty,
        current_ma=current,
        temperature_c=temp / 10.0,
        activated=bool(flags & 1),
        faults=faults,
    )


def encode_status(status: Status) -> tuple[int, bytes]:
    """The frame of a status (for tests and tools that stand in for a board)."""
    flags = int(status.activated)
    for bit, name in FAULT_BITS.items():
        if name in status.faults:
            flags |= 1 << bit
    data = struct.pack(
        "<BBBHhB",
        status.channel,
        status.seq_seen,
        status.duty_pct,
        status.current_ma,
        round(status.temperature_c * 10),
        flags,
    )
    return STATUS_BASE + status.node, data
