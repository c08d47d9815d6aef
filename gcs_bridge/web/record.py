"""The page's recording of a run: every event as a JSON line, and back.

`uav-replan sitl --web` writes `events.jsonl` into the run's folder (one
line per event: its agent-clock time, its UAV, its name and fields, as
`Event.to_json` gives them); `uav-replan view` reads it back into the same
typed events and replays them through the same `LiveModel`.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgspec

from gcs_bridge import events as ev

log = logging.getLogger(__name__)

EVENTS_FILE = "events.jsonl"


class RecordError(ValueError):
    """A recording line that is not an event; the message names the file and line."""


def _subclasses(cls: type[ev.Event]) -> Iterator[type[ev.Event]]:
    for sub in cls.__subclasses__():
        yield sub
        yield from _subclasses(sub)


EVENT_TYPES: dict[str, type[ev.Event]] = {c.name: c for c in _subclasses(ev.Event)}


def encode_line(uid: int, event: ev.Event) -> str:
    return json.dumps({"at": event.at, "uid": uid, **event.to_json()}, separators=(",", ":"))


def decode_line(line: str) -> tuple[int, ev.Event]:
    """(UAV, event) from one line; raises RecordError."""
    try:
        raw: dict[str, Any] = json.loads(line)
        uid = int(raw.pop("uid"))
        cls = EVENT_TYPES[str(raw.pop("event"))]
        event = msgspec.convert(raw, cls, strict=False)
    except (ValueError, KeyError, TypeError, msgspec.ValidationError) as exc:
        raise RecordError(f"not an event ({exc!r})") from None
    return uid, event


def read_events(path: Path) -> list[tuple[int, ev.Event]]:
    """Every event of a recording, in file order; a truncated last line (a run
    killed while writing) is skipped, any other bad line raises RecordError."""
    lines = path.read_text(encoding="utf-8").splitlines()
    out = []
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            out.append(decode_line(line))
        except RecordError as exc:
            if n == len(lines):
                log.warning("%s: line %d is cut short; ignored", path, n)
                continue
            raise RecordError(f"{path}: line {n}: {exc}") from None
    return out
