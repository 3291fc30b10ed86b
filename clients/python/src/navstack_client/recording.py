"""Reading navstack's MCAP recordings (``run.mcap``, ``navstack record``): each key has a JSON channel
(topic ``<key>``, the message as echo's ``msg``) and a raw one (topic ``raw/<key>``, encoding
``navstack-raw``: the attachment's length as a little-endian u32, the attachment, the payload). Needs the
``mcap`` package (and ``zstandard`` for its chunks): ``pip install navstack_client[test]``."""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

__all__ = ["RAW_ENCODING", "RAW_PREFIX", "RawSample", "raw_samples", "samples_with_json"]

RAW_ENCODING = "navstack-raw"
RAW_PREFIX = "raw/"


@dataclass(frozen=True)
class RawSample:
    """One recorded sample: its key, payload and attachment exactly as published, the recording's log
    time (the message's header time), and the JSON the Rust recorder wrote for it (None when the
    payload did not decode on the Rust side, or when not asked for)."""

    key: str
    payload: bytes
    attachment: bytes | None
    log_time: int
    json: Any = None


def _split(topic: str, data: bytes) -> tuple[bytes | None, bytes]:
    if len(data) < 4:
        raise ValueError(f"a raw message on `{topic}` shorter than its length field")
    (n,) = struct.unpack_from("<I", data)
    if len(data) < 4 + n:
        raise ValueError(f"a raw message on `{topic}` shorter than its attachment")
    return (data[4 : 4 + n] if n > 0 else None), data[4 + n :]


def _messages(path: str | Path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        # File order: the recorder writes each sample's JSON message, then its raw one.
        yield from reader.iter_messages(log_time_order=False)


def raw_samples(path: str | Path) -> Iterator[RawSample]:
    """The raw samples of a recording, in the order they were recorded."""
    for _schema, channel, message in _messages(path):
        if channel.message_encoding != RAW_ENCODING:
            continue
        if not channel.topic.startswith(RAW_PREFIX):
            raise ValueError(f"raw channel `{channel.topic}` without the `raw/` prefix")
        attachment, payload = _split(channel.topic, bytes(message.data))
        yield RawSample(channel.topic[len(RAW_PREFIX) :], payload, attachment, message.log_time)


def samples_with_json(path: str | Path) -> Iterator[RawSample]:
    """The raw samples of a recording, each with the JSON the recorder wrote for it just before (the
    Rust side's ``msg``), None for a payload that had no JSON form. Channels that are not a bus key's
    (the scene, ``/scene``) are skipped."""
    pending: dict[str, Any] = {}
    for _schema, channel, message in _messages(path):
        if channel.message_encoding == "json" and not channel.topic.startswith("navstack/"):
            # Derived channels with no raw twin (the scene, `/scene`, in Foxglove's schema).
            continue
        if channel.message_encoding == "json":
            if channel.topic in pending:
                raise ValueError(f"two JSON messages on `{channel.topic}` without a raw one between")
            pending[channel.topic] = (json.loads(bytes(message.data)), message.log_time)
        elif channel.message_encoding == RAW_ENCODING:
            key = channel.topic[len(RAW_PREFIX) :]
            attachment, payload = _split(channel.topic, bytes(message.data))
            value = None
            if key in pending:
                value, log_time = pending.pop(key)
                if log_time != message.log_time:
                    raise ValueError(f"`{key}`: a JSON message and its raw one at different times")
            yield RawSample(key, payload, attachment, message.log_time, value)
    if pending:
        raise ValueError(f"JSON messages without their raw one on {sorted(pending)}")
