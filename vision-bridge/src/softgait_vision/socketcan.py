"""The status frames of a SocketCAN interface, read straight from a CAN_RAW socket.

The synthetic camera receives every status frame on the bus and decodes it in Python. Through
python-can each frame cost three times what the camera then did with it (a select, the receive,
a Message with its flags, an enum check): in the emulated test guest, where every process shares
one slow vCPU, a cProfile of the camera put 11.8 ms per frame in python-can's recv against 4.0 ms
in the camera's own handling, and the camera fell behind its socket. This reader
does one non-blocking recvmsg per frame and hands back the fields the camera reads, under
python-can's names, so the camera runs the same on it and on python-can's virtual bus (tests).
"""

from __future__ import annotations

import select
import socket
import struct
from typing import NamedTuple

CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_ERR_FLAG = 0x20000000
_FRAME = struct.Struct("=IB3x8s")  # struct can_frame: id, length, pad/res/len8_dlc, data
_FILTER = struct.Struct("=II")  # struct can_filter: id, mask
_TIMESPEC = struct.Struct("@ll")  # SO_TIMESTAMPNS: seconds, nanoseconds
_ANCILLARY = socket.CMSG_SPACE(_TIMESPEC.size)
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)


class CanFrame(NamedTuple):
    """One received classic CAN frame, with python-can's `Message` field names."""

    arbitration_id: int
    data: bytes
    timestamp: float
    """Kernel receive time, seconds on CLOCK_REALTIME (0.0 when the kernel gave none)."""
    is_extended_id: bool
    is_remote_frame: bool
    is_error_frame: bool


class SocketcanReader:
    """Receives the standard frames whose id matches `can_id` under `can_mask` on `channel`.

    `recv(timeout)` and `shutdown()` are python-can's Bus calls the camera uses. Errors are
    OSError (an interface that is missing or goes down), as python-can's are CanError."""

    def __init__(self, channel: str, can_id: int, can_mask: int) -> None:
        self.channel = channel
        self.sock = socket.socket(socket.PF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
        try:
            # Standard frames only (the extended flag is in the mask and not in the id).
            rule = _FILTER.pack(can_id, can_mask | CAN_EFF_FLAG)
            self.sock.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, rule)
            self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            self.sock.bind((channel,))
            self.sock.setblocking(False)
        except OSError:
            self.sock.close()
            raise

    def recv(self, timeout: float | None = None) -> CanFrame | None:
        """The next frame, waiting up to `timeout` seconds (None: for ever); None if none came."""
        try:
            raw, ancillary, _flags, _addr = self.sock.recvmsg(_FRAME.size, _ANCILLARY)
        except BlockingIOError:
            if timeout == 0:
                return None
            ready, _, _ = select.select([self.sock], [], [], timeout)
            if not ready:
                return None
            try:
                raw, ancillary, _flags, _addr = self.sock.recvmsg(_FRAME.size, _ANCILLARY)
            except BlockingIOError:
                return None
        if len(raw) < _FRAME.size:
            return None  # a CAN FD frame cannot arrive on a socket that did not ask for them
        ident, length, data = _FRAME.unpack(raw)
        stamp = 0.0
        for level, kind, value in ancillary:
            if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                sec, nsec = _TIMESPEC.unpack_from(value)
                stamp = sec + nsec * 1e-9
        extended = bool(ident & CAN_EFF_FLAG)
        return CanFrame(
            arbitration_id=ident & (0x1FFFFFFF if extended else 0x7FF),
            data=data[: min(length, 8)],
            timestamp=stamp,
            is_extended_id=extended,
            is_remote_frame=bool(ident & CAN_RTR_FLAG),
            is_error_frame=bool(ident & CAN_ERR_FLAG),
        )

    def shutdown(self) -> None:
        self.sock.close()
