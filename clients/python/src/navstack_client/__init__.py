"""navstack's bus from Python: decoders for every message (a version byte, then postcard), the JSON
lines of ``navstack echo``, and a subscriber over eclipse-zenoh.

- :mod:`navstack_client.messages`: every message type, its postcard decoder and its JSON form;
- :mod:`navstack_client.codec`: :func:`decode` and ``WIRE_VERSION``; :mod:`navstack_client.postcard`:
  the postcard reader;
- :mod:`navstack_client.keys`: the key expressions and their parser;
- :mod:`navstack_client.jsonl`: echo's lines (:func:`line_of`, :func:`dumps`) and the :class:`Tally`
  of what a subscriber missed;
- :mod:`navstack_client.client`: :func:`open_session` and :func:`subscribe` (imports zenoh);
- ``python -m navstack_client echo``: the command line.
"""

from .codec import (
    WIRE_VERSION,
    DecodeError,
    EmptyPayload,
    MalformedBody,
    TrailingBytes,
    VersionMismatch,
    decode,
)
from .jsonl import Decoded, Tally, UnknownKey, decode_json, decode_message, dumps, line_of
from .keys import Key, parse as parse_key, type_of_key
from .messages import *  # noqa: F403
from .messages import __all__ as _messages_all
from .postcard import PostcardError, Reader

__version__ = "0.1.0"


def __getattr__(name):
    # The zenoh-facing helpers load zenoh only when asked for.
    if name in ("open_session", "subscribe", "Subscription", "Received", "zenoh_config", "key_expr"):
        from . import client

        return getattr(client, name)
    raise AttributeError(f"module 'navstack_client' has no attribute {name!r}")


__all__ = [
    "WIRE_VERSION",
    "DecodeError",
    "EmptyPayload",
    "VersionMismatch",
    "MalformedBody",
    "TrailingBytes",
    "decode",
    "Decoded",
    "Tally",
    "UnknownKey",
    "decode_json",
    "decode_message",
    "dumps",
    "line_of",
    "Key",
    "parse_key",
    "type_of_key",
    "PostcardError",
    "Reader",
    "open_session",
    "subscribe",
    "Subscription",
    "Received",
    "zenoh_config",
    "key_expr",
    *_messages_all,
]
