"""`softgait record`'s MCAP files, read back with Foxglove's `mcap` reader (the Python package,
not softgait's own code): the messages in file order, and the summary's counts."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.reader import make_reader


@dataclass(frozen=True)
class Message:
    topic: str
    schema: str
    log_time_ns: int
    body: Any


@dataclass(frozen=True)
class Recording:
    messages: list[Message]
    # Per topic, from the file's summary (its statistics record).
    counted: dict[str, int]
    # The messages per topic, in file order: built once, as a check of each topic would
    # otherwise scan all of them (75,000 CAN frames in the e2e run).
    by_topic: dict[str, list[Message]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        by_topic: dict[str, list[Message]] = {}
        for m in self.messages:
            by_topic.setdefault(m.topic, []).append(m)
        object.__setattr__(self, "by_topic", by_topic)

    def on(self, topic: str) -> list[Message]:
        return self.by_topic.get(topic, [])

    def events(self) -> list[str]:
        return [m.body["message"] for m in self.on("/events")]


def read_recording(path: Path) -> Recording:
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None, f"{path}: no summary"
        counted = {
            summary.channels[cid].topic: n
            for cid, n in summary.statistics.channel_message_counts.items()
        }
        messages = [
            Message(
                channel.topic, schema.name if schema else "", msg.log_time, json.loads(msg.data)
            )
            for schema, channel, msg in reader.iter_messages(log_time_order=False)
        ]
    return Recording(messages, counted)
