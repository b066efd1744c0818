"""The vision bridge's log, through the `logging` module: one logger per command
(`softgait_vision.sim`), written to stderr as `softgait-vision sim: message`. When stderr is the
journal (systemd's `JOURNAL_STREAM` names it), each line starts with its syslog priority (`<4>` for
a warning), which journald takes as the line's priority, so the camera's warnings and errors reach
`journalctl -p warning`. An application embedding the package can add its own handlers to the
`softgait_vision` logger."""

from __future__ import annotations

import logging
import os
import sys

ROOT = "softgait_vision"

# syslog(3) priorities of logging's levels.
_PRIORITY = {logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3}


def stderr_is_journal() -> bool:
    """Whether stderr is the stream systemd's JOURNAL_STREAM (`device:inode`) names."""
    dev, _, ino = os.environ.get("JOURNAL_STREAM", "").partition(":")
    try:
        st = os.fstat(sys.stderr.fileno())
        return bool(ino) and st.st_dev == int(dev) and st.st_ino == int(ino)
    except (OSError, ValueError, AttributeError):
        return False


def priority(levelno: int) -> int:
    """The syslog priority of a logging level (CRITICAL and above: 2)."""
    if levelno >= logging.CRITICAL:
        return 2
    return next(p for lv, p in sorted(_PRIORITY.items(), reverse=True) if levelno >= lv)


class Formatter(logging.Formatter):
    """`softgait-vision COMMAND: message`, each line prefixed `<priority>` for the journal."""

    def __init__(self, journal: bool) -> None:
        super().__init__()
        self.journal = journal

    def format(self, record: logging.LogRecord) -> str:
        command = record.name.rpartition(".")[2]
        text = f"softgait-vision {command}: {record.getMessage()}"
        if not self.journal:
            return text
        return "\n".join(f"<{priority(record.levelno)}>{line}" for line in text.splitlines())


class _Stderr(logging.Handler):
    """To whatever sys.stderr is when a record comes (a test may have replaced it), flushed."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            text = Formatter(stderr_is_journal()).format(record)
            sys.stderr.write(text + "\n")
            sys.stderr.flush()
        except Exception:  # logging's contract: a failed emit is reported, never raised
            self.handleError(record)


def logger(command: str) -> logging.Logger:
    """The logger of one command (`sim`, `aruco`, `calibrate`, `echo`)."""
    root = logging.getLogger(ROOT)
    if not any(isinstance(h, _Stderr) for h in root.handlers):
        root.addHandler(_Stderr())
        root.setLevel(logging.INFO)
        root.propagate = False
    return logging.getLogger(f"{ROOT}.{command}")


def level_of(message: str) -> int:
    """A message's level from how it reads: `error: ...`, `warning: ...`, else info."""
    if message.startswith("error:"):
        return logging.ERROR
    if message.startswith("warning:"):
        return logging.WARNING
    return logging.INFO


def say(log: logging.Logger, message: str) -> None:
    """Logs `message` at the level its text says (the simulator and tracker report through a
    plain callback)."""
    log.log(level_of(message), message)
