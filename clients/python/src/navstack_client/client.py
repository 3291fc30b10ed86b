"""Reaching a navstack bus with eclipse-zenoh (1.x) and subscribing to a mission's messages, decoded.

>>> session = open_session(["tcp/127.0.0.1:7447"])
>>> with subscribe(session, "default", "auv/*/estimate") as sub:
...     for received in sub:
...         print(received.key, received.origin, received.message)

Zenoh hands each sample to a callback on its own thread; the callback only queues the bytes (bounded:
past ``queue`` samples it drops and counts, as ``navstack echo`` does, so a slow consumer never holds up
Zenoh), and the consumer decodes them in order, with a :class:`~navstack_client.jsonl.Tally` of what the
stream's origins say it missed.
"""

from __future__ import annotations

import collections
import json
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

import zenoh

from . import keys
from .jsonl import Tally, decode_sample
from .messages import Origin

__all__ = ["open_session", "zenoh_config", "key_expr", "Received", "Subscription", "subscribe"]

#: Samples queued between Zenoh's callback and the consumer; past it, samples are dropped and counted.
QUEUE = 65_536


def zenoh_config(
    connect: Iterable[str] | str = (),
    *,
    mode: str = "client",
    listen: Iterable[str] | str = (),
    zenoh_config_file: str | Path | None = None,
    multicast_scouting: bool = False,
) -> zenoh.Config:
    """The Zenoh configuration navstack's tools use: a client (by default) of the routers at
    ``connect``, multicast scouting off (endpoints are explicit). A JSON5 file, if given, is read first
    and the arguments override it."""
    connect = [connect] if isinstance(connect, str) else list(connect)
    listen = [listen] if isinstance(listen, str) else list(listen)
    config = zenoh.Config.from_file(str(zenoh_config_file)) if zenoh_config_file else zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("scouting/multicast/enabled", json.dumps(multicast_scouting))
    if connect:
        config.insert_json5("connect/endpoints", json.dumps(connect))
    if listen:
        config.insert_json5("listen/endpoints", json.dumps(listen))
    if mode == "client" and not connect and not zenoh_config_file:
        raise ValueError(
            "a client needs a router to connect to: pass an endpoint such as tcp/127.0.0.1:7447"
        )
    return config


def open_session(
    connect: Iterable[str] | str,
    *,
    mode: str = "client",
    zenoh_config_file: str | Path | None = None,
) -> zenoh.Session:
    """Opens a Zenoh session on a navstack bus: a client of the router(s) at ``connect`` (a run's
    ``--listen`` endpoint, a ``navstack router``, a vehicle's router), multicast scouting off."""
    return zenoh.open(zenoh_config(connect, mode=mode, zenoh_config_file=zenoh_config_file))


def key_expr(key: str | None, mission: str) -> str:
    """The key expression to subscribe to (as ``navstack echo``): ``key`` as given if it is absolute
    (``navstack/…``), under ``navstack/<mission>/`` if it is relative, everything of the mission if
    there is none. Raises ValueError if it is not a Zenoh key expression."""
    if key is None:
        expr = keys.all_of(mission)
    elif key.startswith("navstack/"):
        expr = key
    else:
        expr = f"{keys.root(mission)}/{key.lstrip('/')}"
    try:
        zenoh.KeyExpr(expr)
    except zenoh.ZError as e:
        raise ValueError(f"`{expr}` is not a Zenoh key expression: {e}") from None
    return expr


@dataclass(frozen=True)
class Received:
    """One sample, decoded: its key, the message type, the origin attachment, the message (a
    :mod:`navstack_client.messages` object, None if it does not decode: see ``error``), what the tally
    says of its stream, and the raw bytes."""

    key: str
    type_name: str | None
    origin: Origin | None
    message: Any
    error: str | None
    missed_before: int
    duplicate: bool
    payload: bytes
    attachment: bytes | None
    #: echo's line for this sample (a dict: dump it with :func:`navstack_client.jsonl.dumps`).
    line: dict


class Subscription:
    """A subscription to a mission's key expression: iterate for :class:`Received` samples (blocking), or
    give ``subscribe`` a callback. ``close()`` ends the iteration (and the Zenoh subscriber)."""

    def __init__(
        self,
        session: zenoh.Session,
        key_expression: str,
        callback: Callable[[Received], Any] | None = None,
        *,
        queue: int = QUEUE,
    ):
        self.key_expr = key_expression
        self.tally = Tally()
        #: Samples the queue had to drop (the consumer could not keep up).
        self.dropped = 0
        self._queue: collections.deque = collections.deque()
        self._limit = queue
        self._cond = threading.Condition()
        self._closed = False
        self._zenoh = session.declare_subscriber(key_expression, self._on_sample)
        self._thread = None
        if callback is not None:
            self._thread = threading.Thread(
                target=self._dispatch, args=(callback,), name="navstack-subscription", daemon=True
            )
            self._thread.start()

    def _on_sample(self, sample: zenoh.Sample) -> None:
        attachment = sample.attachment
        item = (
            str(sample.key_expr),
            sample.payload.to_bytes(),
            attachment.to_bytes() if attachment is not None else None,
        )
        with self._cond:
            if len(self._queue) >= self._limit:
                self.dropped += 1
                return
            self._queue.append(item)
            self._cond.notify()

    def _decode(self, item) -> Received:
        key, payload, attachment = item
        line, origin, decoded = decode_sample(key, payload, attachment, self.tally)
        return Received(
            key=key,
            type_name=line["type"],
            origin=origin,
            message=decoded.message if decoded is not None else None,
            error=line["error"],
            missed_before=line["missed_before"],
            duplicate=line["duplicate"],
            payload=payload,
            attachment=attachment,
            line=line,
        )

    def get(self, timeout: float | None = None) -> Received | None:
        """The next sample, decoded; None after ``timeout`` seconds without one, or once closed and
        drained."""
        with self._cond:
            if not self._queue and not self._closed:
                self._cond.wait(timeout)
            if not self._queue:
                return None
            item = self._queue.popleft()
        return self._decode(item)

    def get_raw(self, timeout: float | None = None):
        """The next sample undecoded: (key, payload, attachment), or None as ``get``."""
        with self._cond:
            if not self._queue and not self._closed:
                self._cond.wait(timeout)
            return self._queue.popleft() if self._queue else None

    def pending(self) -> int:
        with self._cond:
            return len(self._queue)

    @property
    def closed(self) -> bool:
        return self._closed

    def __iter__(self) -> Iterator[Received]:
        while True:
            r = self.get(timeout=0.25)
            if r is not None:
                yield r
            elif self._closed:
                return

    def _dispatch(self, callback: Callable[[Received], Any]) -> None:
        for received in self:
            callback(received)

    def close(self) -> None:
        """Undeclares the Zenoh subscriber; what is queued can still be read, then iteration ends."""
        with self._cond:
            if self._closed:
                return
            self._closed = True
            self._cond.notify_all()
        try:
            self._zenoh.undeclare()
        except zenoh.ZError:  # pragma: no cover - the session is already closed
            pass
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)

    def __enter__(self) -> "Subscription":
        return self

    def __exit__(self, *_exc) -> None:
        self.close()


def subscribe(
    session: zenoh.Session,
    mission: str,
    key_expression: str | None = None,
    callback: Callable[[Received], Any] | None = None,
    *,
    queue: int = QUEUE,
) -> Subscription:
    """Subscribes to ``key_expression`` of ``mission`` (relative to ``navstack/<mission>/``, or absolute;
    default ``**``: everything but the clock's grants and readies) on ``session``. With ``callback``,
    each decoded :class:`Received` is handed to it on a thread of the subscription's; without, iterate
    over the returned :class:`Subscription`."""
    return Subscription(session, key_expr(key_expression, mission), callback, queue=queue)
