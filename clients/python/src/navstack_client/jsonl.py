"""Every bus sample as one line of JSON, exactly as ``navstack echo`` prints it (``wire::json::Line``),
and a subscriber's tally of what it missed (``wire::json::Tally``, ``wire::origin::SeqWindow``).

A line is ``{"key", "type", "t_ns", "seq", "origin", "msg", "error", "payload_hex", "missed_before",
"duplicate"}``; ``msg`` is the message as serde_json's ``to_value`` gives it (so its objects' keys are in
sorted order), an acoustic frame in hex and decoded inside. :func:`dumps` writes a line as serde_json
does (compact, floats in Rust's shortest form).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from . import keys as keys_mod
from . import messages as m
from .codec import DecodeError, decode

__all__ = [
    "SEQ_WINDOW",
    "MAX_JUMP",
    "SeqWindow",
    "Tally",
    "UnknownKey",
    "Decoded",
    "decode_message",
    "decode_json",
    "decode_origin",
    "line_of",
    "decode_sample",
    "dumps",
    "sort_keys",
]

#: How far back out-of-order sequence numbers are still accepted.
SEQ_WINDOW = 64
#: How far ahead of the highest sequence number seen a new one may be.
MAX_JUMP = 1 << 20
_U64_MAX = (1 << 64) - 1
_MASK64 = _U64_MAX


class SeqWindow:
    """Duplicate and stale detection for one stream: the highest sequence number seen and a bitmap of
    the 64 before it (``wire::origin::SeqWindow``)."""

    __slots__ = ("next", "seen")

    def __init__(self) -> None:
        self.next = 0  # one more than the highest accepted (0: none yet)
        self.seen = 0  # bit i set: next - 1 - i was accepted

    def accept(self, seq: int) -> bool:
        if seq == _U64_MAX or (self.next > 0 and seq > min(self.next - 1 + MAX_JUMP, _U64_MAX)):
            return False
        if seq >= self.next:
            shift = seq - self.next + 1
            self.seen = 0 if shift >= 64 else (self.seen << shift) & _MASK64
            self.seen |= 1
            self.next = seq + 1
            return True
        age = self.next - 1 - seq
        if age >= SEQ_WINDOW:
            return False
        bit = 1 << age
        if self.seen & bit:
            return False
        self.seen |= bit
        return True


@dataclass
class _Stream:
    window: SeqWindow = field(default_factory=SeqWindow)
    next: int = 0
    missed: int = 0


class Tally:
    """One subscriber's view of the bus by the origins' sequence numbers: per stream (key, sender,
    incarnation), how many it never got, and how many came twice."""

    def __init__(self) -> None:
        self._streams: dict[tuple[str, str, int], _Stream] = {}
        #: Samples seen.
        self.received = 0
        #: Samples seen twice.
        self.duplicates = 0

    def count(self, key: str, origin: m.Origin) -> tuple[int, bool]:
        """Counts a sample of ``key`` with ``origin``: (how many of its stream were missed just before it,
        whether it is a duplicate). The first of a stream has missed nothing."""
        self.received += 1
        stream_key = (key, origin.sender, origin.incarnation)
        s = self._streams.get(stream_key)
        if s is None:
            s = self._streams[stream_key] = _Stream()
            s.next = origin.seq
        if not s.window.accept(origin.seq):
            self.duplicates += 1
            return 0, True
        if origin.seq >= s.next:
            gap = origin.seq - s.next
            s.missed += gap
            s.next = origin.seq + 1
            return gap, False
        # A late one, within the window: it fills a gap counted before.
        s.missed = max(s.missed - 1, 0)
        return 0, False

    def not_counted(self) -> None:
        """A sample without a (valid) origin: seen, in no stream."""
        self.received += 1

    def missed(self) -> int:
        """Samples never received, over every stream (between the first and the last seen of each)."""
        return sum(s.missed for s in self._streams.values())

    def streams(self) -> int:
        return len(self._streams)

    def gaps(self) -> list[tuple[str, str, int]]:
        """The streams with gaps, in (key, sender, incarnation) order: (key, sender, missed)."""
        return [
            (k, sender, s.missed)
            for (k, sender, _inc), s in sorted(self._streams.items())
            if s.missed > 0
        ]


class UnknownKey(ValueError):
    """The key is not one of a navstack mission's (or is a liveliness token's)."""

    def __init__(self, key: str):
        super().__init__(f"`{key}` is not a navstack key")
        self.key = key


@dataclass(frozen=True)
class Decoded:
    """A decoded payload: its type's name, header time and sequence number where it has them, the
    message (a :mod:`navstack_client.messages` object) and its JSON form (serde's, keys sorted)."""

    type_name: str
    t_ns: int | None
    seq: int | None
    message: Any
    json: Any


def decode_message(key: str, payload: bytes):
    """Decodes ``payload`` as the message ``key`` carries: (the message class, the message). Raises
    :class:`UnknownKey` or :class:`navstack_client.codec.DecodeError`."""
    mission = keys_mod.mission_of(key)
    parsed = keys_mod.parse(mission, key) if mission is not None else None
    if parsed is None or parsed.type_name is None:
        raise UnknownKey(key)
    cls = m.MESSAGES[parsed.type_name]
    return cls, decode(cls, payload)


def decode_json(key: str, payload: bytes) -> Decoded:
    """Decodes ``payload`` as the message ``key`` carries and gives its JSON form
    (``wire::json::decode_json``)."""
    cls, msg = decode_message(key, payload)
    header = getattr(msg, "header", None)
    if header is not None:
        t_ns, seq = header.t_ns, header.seq
    elif cls is m.Grant:
        t_ns, seq = msg.t_ns, None
    else:
        t_ns, seq = None, None
    return Decoded(cls.NAME, t_ns, seq, msg, sort_keys(m.to_json(msg)))


def decode_origin(attachment: bytes | None) -> m.Origin | None:
    """The origin in a sample's attachment, None if there is none or it does not decode."""
    if attachment is None:
        return None
    try:
        return decode(m.Origin, attachment)
    except DecodeError:
        return None


def line_of(key: str, payload: bytes, attachment: bytes | None, tally: Tally) -> dict:
    """The line of one sample, counted in ``tally`` by its origin (``wire::json::Line::of``)."""
    return decode_sample(key, payload, attachment, tally)[0]


def decode_sample(
    key: str, payload: bytes, attachment: bytes | None, tally: Tally
) -> tuple[dict, m.Origin | None, Decoded | None]:
    """A sample's line (as :func:`line_of`), its origin, and its decoded message (None if it does not
    decode: the line says why)."""
    origin = decode_origin(attachment)
    decoded = None
    if origin is not None:
        missed_before, duplicate = tally.count(key, origin)
    else:
        tally.not_counted()
        missed_before, duplicate = 0, False
    try:
        decoded = d = decode_json(key, payload)
        type_name, t_ns, seq, msg, error, payload_hex = d.type_name, d.t_ns, d.seq, d.json, None, None
    except (UnknownKey, DecodeError) as e:
        type_name = keys_mod.type_of_key(key)
        t_ns = seq = msg = None
        error, payload_hex = str(e), bytes(payload).hex()
    line = {
        "key": key,
        "type": type_name,
        "t_ns": t_ns,
        "seq": seq,
        "origin": origin.json() if origin is not None else None,
        "msg": msg,
        "error": error,
        "payload_hex": payload_hex,
        "missed_before": missed_before,
        "duplicate": duplicate,
    }
    return line, origin, decoded


def sort_keys(value: Any) -> Any:
    """``value`` with every object's keys in sorted order (serde_json's ``Value`` keeps its maps in a
    BTreeMap)."""
    if isinstance(value, dict):
        return {k: sort_keys(value[k]) for k in sorted(value)}
    if isinstance(value, list):
        return [sort_keys(v) for v in value]
    return value


# --- serde_json's compact writer ---------------------------------------------------------------------

_ESCAPES = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\f": "\\f", "\n": "\\n", "\r": "\\r", "\t": "\\t"}


def _string(s: str) -> str:
    out = ['"']
    for ch in s:
        e = _ESCAPES.get(ch)
        if e is not None:
            out.append(e)
        elif ch < " ":
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def format_f64(x: float) -> str:
    """``x`` as serde_json writes an ``f64`` (the ryu crate's shortest form: ``1e16``, ``0.00001``,
    ``1.5e-7``, ``10.0``); non-finite numbers as ``null``."""
    if not math.isfinite(x):
        return "null"
    if x == 0.0:
        return "-0.0" if math.copysign(1.0, x) < 0 else "0.0"
    s = repr(x)
    sign = ""
    if s[0] == "-":
        sign, s = "-", s[1:]
    mant, _, exp = s.partition("e")
    ip, _, fp = mant.partition(".")
    digits = ip + fp
    kk = len(ip) + (int(exp) if exp else 0)  # value = 0.<digits> × 10^kk
    stripped = digits.lstrip("0")
    kk -= len(digits) - len(stripped)
    digits = stripped.rstrip("0")
    length = len(digits)
    k = kk - length  # value = digits × 10^k
    if 0 <= k and kk <= 16:
        text = digits + "0" * k + ".0"
    elif 0 < kk <= 16:
        text = digits[:kk] + "." + digits[kk:]
    elif -5 < kk <= 0:
        text = "0." + "0" * (-kk) + digits
    elif length == 1:
        text = f"{digits}e{kk - 1}"
    else:
        text = f"{digits[0]}.{digits[1:]}e{kk - 1}"
    return sign + text


def dumps(value: Any) -> str:
    """``value`` (dicts in their order, lists, strings, numbers, booleans, None) as serde_json's
    ``to_writer`` writes it: no spaces, strings escaped as serde_json does, floats as :func:`format_f64`."""
    if value is None:
        return "null"
    if value is True:
        return "true"
    if value is False:
        return "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return format_f64(value)
    if isinstance(value, str):
        return _string(value)
    if isinstance(value, dict):
        return "{" + ",".join(f"{_string(k)}:{dumps(v)}" for k, v in value.items()) + "}"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(dumps(v) for v in value) + "]"
    raise TypeError(f"no JSON form for {type(value).__name__}")
