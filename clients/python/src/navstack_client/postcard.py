"""A small reader of postcard 1.x, the encoding of every navstack payload after its version byte.

postcard is not self-describing: the reader is told what comes next. The rules (postcard's wire format,
as postcard 1.2 implements them):

- ``u8`` / ``i8``: one raw byte (not a varint);
- ``u16`` / ``u32`` / ``u64``: LEB128 varints of at most 3 / 5 / 10 bytes, whose last byte may hold only
  the bits that fit;
- ``i16`` / ``i32`` / ``i64``: the same varints, zigzag-encoded;
- ``f64``: 8 bytes, little-endian;
- ``bool``: one byte, 0 or 1; ``Option``: one byte, 0 (None) or 1 (Some, then the value);
- sequences (``Vec``), strings and byte strings: a varint length, then the elements (UTF-8 for strings);
- fixed arrays, tuples and structs: their elements in order, without a length;
- enums: the variant's index as a varint (u32), then the variant's fields.

Errors carry postcard's own messages, so that they read as the Rust side's do.
"""

from __future__ import annotations

import struct

__all__ = ["PostcardError", "Reader"]

# postcard::Error's Display text for the errors a reader can meet.
UNEXPECTED_END = "Hit the end of buffer, expected more data"
BAD_VARINT = "Found a varint that didn't terminate. Is the usize too big for this platform?"
BAD_BOOL = "Found a bool that wasn't 0 or 1"
BAD_UTF8 = "Tried to parse invalid utf-8"
BAD_OPTION = "Found an Option discriminant that wasn't 0 or 1"
# serde's "invalid value" for an unknown enum variant index reaches postcard as a custom error.
SERDE_CUSTOM = "Serde Deserialization Error"

_F64 = struct.Struct("<d")


class PostcardError(ValueError):
    """The bytes are not a valid postcard encoding of what was expected. ``str()`` is postcard's message;
    ``detail`` says more (what was being read, at which offset)."""

    def __init__(self, message: str, detail: str = ""):
        super().__init__(message)
        self.message = message
        self.detail = detail


def _max_bytes(bits: int) -> int:
    return (bits + 6) // 7


def _max_last(bits: int) -> int:
    return (1 << (bits % 7)) - 1


class Reader:
    """Reads postcard values from ``data`` in order; ``remaining()`` tells what is left."""

    __slots__ = ("data", "pos")

    def __init__(self, data: bytes | bytearray | memoryview):
        self.data = bytes(data)
        self.pos = 0

    def remaining(self) -> int:
        return len(self.data) - self.pos

    def _fail(self, message: str, what: str) -> PostcardError:
        return PostcardError(message, f"reading {what} at byte {self.pos}")

    def take(self, n: int, what: str = "bytes") -> bytes:
        if n > self.remaining():
            raise self._fail(UNEXPECTED_END, what)
        out = self.data[self.pos : self.pos + n]
        self.pos += n
        return out

    def u8(self, what: str = "u8") -> int:
        if self.pos >= len(self.data):
            raise self._fail(UNEXPECTED_END, what)
        b = self.data[self.pos]
        self.pos += 1
        return b

    def i8(self, what: str = "i8") -> int:
        b = self.u8(what)
        return b - 256 if b >= 128 else b

    def _varint(self, bits: int, what: str) -> int:
        out = 0
        limit = _max_bytes(bits)
        for i in range(limit):
            b = self.u8(what)
            out |= (b & 0x7F) << (7 * i)
            if b & 0x80 == 0:
                if i == limit - 1 and b > _max_last(bits):
                    raise self._fail(BAD_VARINT, what)
                return out
        raise self._fail(BAD_VARINT, what)

    def u16(self, what: str = "u16") -> int:
        return self._varint(16, what)

    def u32(self, what: str = "u32") -> int:
        return self._varint(32, what)

    def u64(self, what: str = "u64") -> int:
        return self._varint(64, what)

    @staticmethod
    def _unzigzag(n: int) -> int:
        return (n >> 1) ^ -(n & 1)

    def i16(self, what: str = "i16") -> int:
        return self._unzigzag(self._varint(16, what))

    def i32(self, what: str = "i32") -> int:
        return self._unzigzag(self._varint(32, what))

    def i64(self, what: str = "i64") -> int:
        return self._unzigzag(self._varint(64, what))

    def f64(self, what: str = "f64") -> float:
        return _F64.unpack(self.take(8, what))[0]

    def bool(self, what: str = "bool") -> bool:
        b = self.u8(what)
        if b > 1:
            self.pos -= 1
            raise self._fail(BAD_BOOL, what)
        return b == 1

    def option(self, read, what: str = "Option"):
        """None, or ``read(self)`` after a 1 byte."""
        tag = self.u8(what)
        if tag == 0:
            return None
        if tag == 1:
            return read(self)
        self.pos -= 1
        raise self._fail(BAD_OPTION, what)

    def length(self, what: str = "length") -> int:
        # usize on a 64-bit host: a u64 varint.
        return self._varint(64, what)

    def seq(self, read, what: str = "sequence") -> list:
        """A length, then that many ``read(self)``."""
        n = self.length(what)
        return [read(self) for _ in range(n)]

    def array(self, read, n: int) -> list:
        """A fixed-size array: ``n`` elements, no length."""
        return [read(self) for _ in range(n)]

    def bytes(self, what: str = "bytes") -> bytes:
        n = self.length(what)
        return self.take(n, what)

    def string(self, what: str = "string") -> str:
        raw = self.bytes(what)
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError:
            raise self._fail(BAD_UTF8, what) from None

    def variant(self, names: list[str] | tuple[str, ...], what: str = "enum") -> int:
        """An enum's variant index, checked against the enum's ``names``."""
        index = self.u32(what)
        if index >= len(names):
            raise PostcardError(
                SERDE_CUSTOM,
                f"variant index {index} of {what}, expected one of 0..{len(names) - 1} ({', '.join(names)})",
            )
        return index
