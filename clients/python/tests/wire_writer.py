"""A minimal postcard writer, for tests only: it builds payloads the decoders must read (error cases,
messages the Rust golden vectors do not cover, the README's examples). The package itself only reads."""

import struct

VERSION = 6


def varint(n: int) -> bytes:
    assert n >= 0
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def zigzag(n: int, bits: int) -> bytes:
    return varint(((n << 1) ^ (n >> (bits - 1))) & ((1 << bits) - 1))


def f64(x: float) -> bytes:
    return struct.pack("<d", x)


def u8(n: int) -> bytes:
    return bytes([n])


def string(s: str) -> bytes:
    raw = s.encode()
    return varint(len(raw)) + raw


def blob(b: bytes) -> bytes:
    return varint(len(b)) + b


def header(t_ns: int, seq: int) -> bytes:
    return varint(t_ns) + varint(seq)


def message(*parts: bytes) -> bytes:
    return bytes([VERSION]) + b"".join(parts)


def origin(sender: str, incarnation: int, seq: int) -> bytes:
    return message(string(sender), varint(incarnation), varint(seq))
