"""The codec gate: one version byte (``WIRE_VERSION``), then the message in postcard. A payload with
another version, a body that does not decode, or bytes left after the message is refused, with the
message type named (the same wording as the Rust ``wire::DecodeError``)."""

from __future__ import annotations

from typing import TypeVar

from .postcard import PostcardError, Reader

__all__ = [
    "WIRE_VERSION",
    "DecodeError",
    "EmptyPayload",
    "VersionMismatch",
    "MalformedBody",
    "TrailingBytes",
    "decode",
]

#: The version of every message layout this package decodes (``wire::WIRE_VERSION``).
WIRE_VERSION = 6

T = TypeVar("T")


class DecodeError(ValueError):
    """Bytes that are not a valid message. ``message`` is the expected type's name."""

    def __init__(self, text: str, message: str):
        super().__init__(text)
        self.message = message


class EmptyPayload(DecodeError):
    def __init__(self, message: str):
        super().__init__(
            f"{message}: empty payload (expected a version byte, then the message)", message
        )


class VersionMismatch(DecodeError):
    def __init__(self, message: str, found: int, expected: int = WIRE_VERSION):
        super().__init__(
            f"{message}: wire version {found}, but this build speaks version {expected}", message
        )
        self.found = found
        self.expected = expected


class MalformedBody(DecodeError):
    def __init__(self, message: str, reason: str, detail: str = ""):
        super().__init__(f"{message}: malformed body: {reason}", message)
        self.reason = reason
        #: Where the reader was (not part of the Rust text).
        self.detail = detail


class TrailingBytes(DecodeError):
    def __init__(self, message: str, extra: int):
        super().__init__(f"{message}: {extra} trailing byte(s) after the message", message)
        self.extra = extra


def decode(cls: type[T], data: bytes | bytearray | memoryview) -> T:
    """Decodes a ``cls`` (a message class of this package: it has ``NAME`` and ``read``) from ``data``:
    the version byte must be ``WIRE_VERSION`` and nothing may follow the message."""
    name = cls.NAME  # type: ignore[attr-defined]
    data = bytes(data)
    if not data:
        raise EmptyPayload(name)
    if data[0] != WIRE_VERSION:
        raise VersionMismatch(name, data[0])
    reader = Reader(data[1:])
    try:
        value = cls.read(reader)  # type: ignore[attr-defined]
    except PostcardError as e:
        raise MalformedBody(name, e.message, e.detail) from None
    if reader.remaining():
        raise TrailingBytes(name, reader.remaining())
    return value
