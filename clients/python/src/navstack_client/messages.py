"""Every navstack message, decoded from its postcard body (field order as in the Rust ``wire`` crate),
and its JSON form as the Rust side serialises it (serde's: field names as below, enums externally
tagged, unit variants as strings, tuples as arrays).

Decode with :func:`navstack_client.codec.decode` (``decode(Estimate, payload)``) or, by key, with
:func:`navstack_client.jsonl.decode_json`. Every class has ``NAME`` (the Rust type's name, which decode
errors and ``type`` in echo's lines use), ``read(reader)`` (the body, after the version byte), ``json()``
(the serde form) and ``check()`` (the impossible values a navstack process refuses: ``None`` if fine,
else why).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, fields, is_dataclass
from typing import Any, ClassVar

from .codec import decode
from .postcard import Reader

__all__ = [
    "Header",
    "BeaconPing",
    "ErrorReport",
    "RangeRequest",
    "TwoWayRange",
    "AcousticFrame",
    "FRAME_VARIANTS",
    "decode_frame",
    "Transmit",
    "Reception",
    "LinkState",
    "ModemCounters",
    "ModemLink",
    "DeadReckoning",
    "NavFix",
    "BeaconCommand",
    "Truth",
    "Estimate",
    "ModelEllipse",
    "PlannerState",
    "PlannedPath",
    "Grant",
    "Ready",
    "Stop",
    "NodeStatus",
    "Origin",
    "MESSAGES",
    "to_json",
    "MAX_PING_BYTES",
    "MAX_REPORT_BYTES",
]

#: A Micro-Modem rate-0 frame: the most a ping may take, version byte included.
MAX_PING_BYTES = 32
#: An EvoLogics instant message: the most any other frame may take, version byte included.
MAX_REPORT_BYTES = 64


def to_json(value: Any) -> Any:
    """The serde JSON form of a decoded value: dataclasses as objects (``json()`` where a class defines
    it), enums by name, tuples and lists as arrays, bytes as arrays of numbers, non-finite floats as
    null (as serde_json's ``to_value``)."""
    if hasattr(value, "json") and callable(value.json):
        return value.json()
    if is_dataclass(value):
        return {f.name: to_json(getattr(value, f.name)) for f in fields(value)}
    if isinstance(value, enum.Enum):
        return value.name
    if isinstance(value, bool) or value is None or isinstance(value, (int, str)):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (bytes, bytearray)):
        return list(value)
    if isinstance(value, (list, tuple)):
        return [to_json(v) for v in value]
    raise TypeError(f"no JSON form for {type(value).__name__}")


def _plain_json(self) -> dict:
    return {f.name: to_json(getattr(self, f.name)) for f in fields(self)}


def _finite(field: str, values) -> str | None:
    for v in values:
        if not math.isfinite(v):
            return f"`{field}` is {_rust_float(v)}, expected a finite number"
    return None


def _rust_float(v: float) -> str:
    if math.isnan(v):
        return "NaN"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return repr(v)


class _Message:
    """Shared behaviour: ``json()``, ``check()``, ``decode(bytes)``."""

    NAME: ClassVar[str]

    def json(self) -> Any:
        return _plain_json(self)

    def check(self) -> str | None:
        return None

    @classmethod
    def decode(cls, data: bytes):
        """Decodes one payload (version byte, then the body) as this message."""
        return decode(cls, data)


@dataclass(frozen=True)
class Header(_Message):
    """The first field of every bus message: when it was produced (ns) and its per-stream number."""

    NAME: ClassVar[str] = "Header"
    t_ns: int
    seq: int

    @classmethod
    def read(cls, r: Reader) -> "Header":
        return cls(t_ns=r.u64("Header.t_ns"), seq=r.u64("Header.seq"))


# --- Acoustic frames (wire::acoustic) -----------------------------------------------------------------


@dataclass(frozen=True)
class BeaconPing(_Message):
    """``AcousticFrame::Ping``: the beacon's ping."""

    NAME: ClassVar[str] = "BeaconPing"
    VARIANT: ClassVar[str] = "Ping"
    beacon: int  # u8: the beacon's modem address
    seq: int  # u16
    tx_time_us: int  # u64, µs since the mission epoch
    position_cm: tuple[int, int]  # [i32; 2]
    velocity_cm_s: tuple[int, int]  # [i16; 2]

    @classmethod
    def read(cls, r: Reader) -> "BeaconPing":
        return cls(
            beacon=r.u8("BeaconPing.beacon"),
            seq=r.u16("BeaconPing.seq"),
            tx_time_us=r.u64("BeaconPing.tx_time_us"),
            position_cm=(r.i32("BeaconPing.position_cm"), r.i32("BeaconPing.position_cm")),
            velocity_cm_s=(r.i16("BeaconPing.velocity_cm_s"), r.i16("BeaconPing.velocity_cm_s")),
        )


@dataclass(frozen=True)
class ErrorReport(_Message):
    """``AcousticFrame::Report``: an AUV's estimate and error ellipse, for the beacon's planner."""

    NAME: ClassVar[str] = "ErrorReport"
    VARIANT: ClassVar[str] = "Report"
    auv: int  # u8
    seq: int  # u16
    time_us: int  # u64
    position_cm: tuple[int, int]  # [i32; 2]
    minor_sigma_cm: int  # u32
    major_sigma_cm: int  # u32
    minor_axis_angle: int  # u16, 1/65536 turn

    @classmethod
    def read(cls, r: Reader) -> "ErrorReport":
        return cls(
            auv=r.u8("ErrorReport.auv"),
            seq=r.u16("ErrorReport.seq"),
            time_us=r.u64("ErrorReport.time_us"),
            position_cm=(r.i32("ErrorReport.position_cm"), r.i32("ErrorReport.position_cm")),
            minor_sigma_cm=r.u32("ErrorReport.minor_sigma_cm"),
            major_sigma_cm=r.u32("ErrorReport.major_sigma_cm"),
            minor_axis_angle=r.u16("ErrorReport.minor_axis_angle"),
        )


@dataclass(frozen=True)
class RangeRequest(_Message):
    """``AcousticFrame::RangeRequest``: an AUV asks its modem for a two-way range to the beacon's."""

    NAME: ClassVar[str] = "RangeRequest"
    VARIANT: ClassVar[str] = "RangeRequest"
    auv: int  # u8
    beacon: int  # u8
    ping_seq: int  # u16

    @classmethod
    def read(cls, r: Reader) -> "RangeRequest":
        return cls(
            auv=r.u8("RangeRequest.auv"),
            beacon=r.u8("RangeRequest.beacon"),
            ping_seq=r.u16("RangeRequest.ping_seq"),
        )


@dataclass(frozen=True)
class TwoWayRange(_Message):
    """``AcousticFrame::Range``: the one-way travel time the AUV's modem measured."""

    NAME: ClassVar[str] = "TwoWayRange"
    VARIANT: ClassVar[str] = "Range"
    auv: int  # u8
    beacon: int  # u8
    ping_seq: int  # u16
    travel_time_ns: int  # u64

    @classmethod
    def read(cls, r: Reader) -> "TwoWayRange":
        return cls(
            auv=r.u8("TwoWayRange.auv"),
            beacon=r.u8("TwoWayRange.beacon"),
            ping_seq=r.u16("TwoWayRange.ping_seq"),
            travel_time_ns=r.u64("TwoWayRange.travel_time_ns"),
        )


#: ``wire::acoustic::AcousticFrame``'s variants, in declaration order (the variant index on the wire).
FRAME_VARIANTS: tuple[type, ...] = (BeaconPing, ErrorReport, RangeRequest, TwoWayRange)


@dataclass(frozen=True)
class AcousticFrame(_Message):
    """What the acoustic channel carries: one of ``FRAME_VARIANTS`` (``value``). Its JSON is serde's
    externally tagged form, e.g. ``{"Ping": {...}}``."""

    NAME: ClassVar[str] = "AcousticFrame"
    value: BeaconPing | ErrorReport | RangeRequest | TwoWayRange

    @property
    def variant(self) -> str:
        return self.value.VARIANT

    @classmethod
    def read(cls, r: Reader) -> "AcousticFrame":
        index = r.variant([v.VARIANT for v in FRAME_VARIANTS], "AcousticFrame")
        return cls(FRAME_VARIANTS[index].read(r))

    def json(self) -> dict:
        return {self.value.VARIANT: to_json(self.value)}

    def max_bytes(self) -> int:
        return MAX_PING_BYTES if isinstance(self.value, BeaconPing) else MAX_REPORT_BYTES


TAG_BYTES = 8
"""Bytes of a sealed frame's tag (``[security] frame_key_file``; ``wire::auth``): the first 64 bits of
HMAC-SHA-256(key, b"navstack acoustic frame v1" + sender address + frame), after the frame."""


def decode_frame(data: bytes) -> AcousticFrame:
    """Decodes an acoustic frame (a ``Transmit``'s or ``Reception``'s ``frame``), sealed or not: a
    sealed frame's tag (the last ``TAG_BYTES``) is skipped, not checked, as ``wire::acoustic::
    decode_frame`` does; checking it needs the mission's key (``frame_tag_ok``)."""
    from .codec import TrailingBytes

    try:
        return decode(AcousticFrame, data)
    except TrailingBytes as e:
        if e.extra != TAG_BYTES:
            raise
        return decode(AcousticFrame, data[:-TAG_BYTES])


def frame_tag_ok(key: bytes, sender: int, sealed: bytes) -> bool:
    """Whether ``sealed`` (a frame and its tag) was sealed with ``key`` (32 bytes) by modem address
    ``sender``."""
    import hashlib
    import hmac

    if len(sealed) <= TAG_BYTES:
        return False
    frame, tag = sealed[:-TAG_BYTES], sealed[-TAG_BYTES:]
    mac = hmac.new(key, b"navstack acoustic frame v1" + bytes([sender]) + frame, hashlib.sha256)
    return hmac.compare_digest(mac.digest()[:TAG_BYTES], tag)


def _frame_json(frame: bytes) -> tuple[str, Any, str | None]:
    from .codec import DecodeError

    try:
        return frame.hex(), decode_frame(frame).json(), None
    except DecodeError as e:
        return frame.hex(), None, str(e)


# --- Nodes <-> the acoustic channel (wire::channel) --------------------------------------------------


@dataclass(frozen=True)
class Transmit(_Message):
    """``acoustic/tx/<node>``: a node hands a frame to its modem (``header.t_ns``: transmit time)."""

    NAME: ClassVar[str] = "Transmit"
    header: Header
    from_: int  # u8 `from`: the sender's modem address
    frame: bytes  # Vec<u8>: an encoded AcousticFrame

    @classmethod
    def read(cls, r: Reader) -> "Transmit":
        return cls(header=Header.read(r), from_=r.u8("Transmit.from"), frame=r.bytes("Transmit.frame"))

    def decoded_frame(self) -> AcousticFrame:
        return decode_frame(self.frame)

    def json(self) -> dict:
        # wire::json::TransmitJson: the frame in hex and decoded.
        frame_hex, frame, frame_error = _frame_json(self.frame)
        return {
            "header": to_json(self.header),
            "from": self.from_,
            "frame_hex": frame_hex,
            "frame": frame,
            "frame_error": frame_error,
        }

    def check(self) -> str | None:
        if len(self.frame) > MAX_REPORT_BYTES:
            return (
                f"a {len(self.frame)}-byte frame, more than any modem frame ({MAX_REPORT_BYTES} bytes)"
            )
        return None


@dataclass(frozen=True)
class Reception(_Message):
    """``acoustic/rx/<node>``: a modem delivers a frame (``header.t_ns``: delivery; ``arrival_ns``: when
    the signal arrived)."""

    NAME: ClassVar[str] = "Reception"
    header: Header
    from_: int  # u8 `from`
    arrival_ns: int  # u64
    frame: bytes  # Vec<u8>

    @classmethod
    def read(cls, r: Reader) -> "Reception":
        return cls(
            header=Header.read(r),
            from_=r.u8("Reception.from"),
            arrival_ns=r.u64("Reception.arrival_ns"),
            frame=r.bytes("Reception.frame"),
        )

    def decoded_frame(self) -> AcousticFrame:
        return decode_frame(self.frame)

    def json(self) -> dict:
        # wire::json::ReceptionJson.
        frame_hex, frame, frame_error = _frame_json(self.frame)
        return {
            "header": to_json(self.header),
            "from": self.from_,
            "arrival_ns": self.arrival_ns,
            "frame_hex": frame_hex,
            "frame": frame,
            "frame_error": frame_error,
        }

    def check(self) -> str | None:
        if self.arrival_ns > self.header.t_ns:
            return f"arrival at {self.arrival_ns} ns after its delivery at {self.header.t_ns} ns"
        if len(self.frame) > MAX_REPORT_BYTES:
            return f"a {len(self.frame)}-byte frame"
        return None


class LinkState(enum.Enum):
    """The state of a gateway's link to its modem (a unit enum: JSON ``"Down"`` …)."""

    Down = 0
    Configuring = 1
    Ready = 2

    @classmethod
    def read(cls, r: Reader) -> "LinkState":
        return cls(r.variant([s.name for s in cls], "LinkState"))


_COUNTERS = (
    "connects",
    "disconnects",
    "received",
    "sent",
    "unsent",
    "garbage",
    "bad_frames",
    "modem_errors",
    "reboots",
    "pings_without_arrival",
    "reports_not_our_turn",
)


@dataclass(frozen=True)
class ModemCounters(_Message):
    """What a gateway has counted since it started (every field u64)."""

    NAME: ClassVar[str] = "ModemCounters"
    connects: int
    disconnects: int
    received: int
    sent: int
    unsent: int
    garbage: int
    bad_frames: int
    modem_errors: int
    reboots: int
    pings_without_arrival: int
    reports_not_our_turn: int

    @classmethod
    def read(cls, r: Reader) -> "ModemCounters":
        return cls(**{name: r.u64(f"ModemCounters.{name}") for name in _COUNTERS})


@dataclass(frozen=True)
class ModemLink(_Message):
    """``modem/<node>/link``: a gateway's report on its modem link."""

    NAME: ClassVar[str] = "ModemLink"
    header: Header
    modem: str
    device: str
    state: LinkState
    since_ns: int  # u64
    counters: ModemCounters

    @classmethod
    def read(cls, r: Reader) -> "ModemLink":
        return cls(
            header=Header.read(r),
            modem=r.string("ModemLink.modem"),
            device=r.string("ModemLink.device"),
            state=LinkState.read(r),
            since_ns=r.u64("ModemLink.since_ns"),
            counters=ModemCounters.read(r),
        )

    def check(self) -> str | None:
        if self.since_ns > self.header.t_ns:
            return f"state since {self.since_ns} ns, after the report at {self.header.t_ns} ns"
        return None


# --- world-sim <-> the vehicles (wire::vehicle) ------------------------------------------------------


def _pair(r: Reader, what: str) -> tuple[float, float]:
    return (r.f64(what), r.f64(what))


@dataclass(frozen=True)
class DeadReckoning(_Message):
    """``vehicle/<auv>/dr``: an AUV's measured velocity over one interval."""

    NAME: ClassVar[str] = "DeadReckoning"
    header: Header
    interval_s: float
    velocity_mps: tuple[float, float]

    @classmethod
    def read(cls, r: Reader) -> "DeadReckoning":
        return cls(
            header=Header.read(r),
            interval_s=r.f64("DeadReckoning.interval_s"),
            velocity_mps=_pair(r, "DeadReckoning.velocity_mps"),
        )

    def check(self) -> str | None:
        why = _finite("interval_s", [self.interval_s]) or _finite("velocity_mps", self.velocity_mps)
        if why:
            return why
        if self.interval_s <= 0.0:
            return f"`interval_s` is {self.interval_s!r}, expected a positive length"
        return None


@dataclass(frozen=True)
class NavFix(_Message):
    """``vehicle/beacon/nav``: the beacon's own navigation (GPS)."""

    NAME: ClassVar[str] = "NavFix"
    header: Header
    position_m: tuple[float, float]
    heading_rad: float

    @classmethod
    def read(cls, r: Reader) -> "NavFix":
        return cls(
            header=Header.read(r),
            position_m=_pair(r, "NavFix.position_m"),
            heading_rad=r.f64("NavFix.heading_rad"),
        )

    def check(self) -> str | None:
        return _finite("position_m", self.position_m) or _finite("heading_rad", [self.heading_rad])


@dataclass(frozen=True)
class BeaconCommand(_Message):
    """``vehicle/beacon/command``: the planner's command to the beacon's autopilot."""

    NAME: ClassVar[str] = "BeaconCommand"
    header: Header
    step: int  # u64
    turn_rad: float
    speed_mps: float

    @classmethod
    def read(cls, r: Reader) -> "BeaconCommand":
        return cls(
            header=Header.read(r),
            step=r.u64("BeaconCommand.step"),
            turn_rad=r.f64("BeaconCommand.turn_rad"),
            speed_mps=r.f64("BeaconCommand.speed_mps"),
        )

    def check(self) -> str | None:
        return _finite("turn_rad", [self.turn_rad]) or _finite("speed_mps", [self.speed_mps])


@dataclass(frozen=True)
class Truth(_Message):
    """``truth/<node>``: ground truth of one vehicle (simulation only)."""

    NAME: ClassVar[str] = "Truth"
    header: Header
    position_m: tuple[float, float]
    velocity_mps: tuple[float, float]

    @classmethod
    def read(cls, r: Reader) -> "Truth":
        return cls(
            header=Header.read(r),
            position_m=_pair(r, "Truth.position_m"),
            velocity_mps=_pair(r, "Truth.velocity_mps"),
        )

    def check(self) -> str | None:
        return _finite("position_m", self.position_m) or _finite("velocity_mps", self.velocity_mps)


# --- Navigation outputs (wire::nav) ------------------------------------------------------------------


@dataclass(frozen=True)
class Estimate(_Message):
    """``auv/<auv>/estimate``: an AUV's position estimate and covariance [xx, xy, yy]."""

    NAME: ClassVar[str] = "Estimate"
    header: Header
    position_m: tuple[float, float]
    covariance_m2: tuple[float, float, float]
    ranges_accepted: int  # u32
    ranges_rejected: int  # u32

    @classmethod
    def read(cls, r: Reader) -> "Estimate":
        return cls(
            header=Header.read(r),
            position_m=_pair(r, "Estimate.position_m"),
            covariance_m2=tuple(r.array(lambda r: r.f64("Estimate.covariance_m2"), 3)),
            ranges_accepted=r.u32("Estimate.ranges_accepted"),
            ranges_rejected=r.u32("Estimate.ranges_rejected"),
        )

    def check(self) -> str | None:
        return _finite("position_m", self.position_m) or _finite("covariance_m2", self.covariance_m2)


@dataclass(frozen=True)
class ModelEllipse(_Message):
    """The planner's model of one AUV's error (ε, ε̄, θ)."""

    NAME: ClassVar[str] = "ModelEllipse"
    auv: str
    eps_m: float
    epsbar_m: float
    theta_rad: float

    @classmethod
    def read(cls, r: Reader) -> "ModelEllipse":
        return cls(
            auv=r.string("ModelEllipse.auv"),
            eps_m=r.f64("ModelEllipse.eps_m"),
            epsbar_m=r.f64("ModelEllipse.epsbar_m"),
            theta_rad=r.f64("ModelEllipse.theta_rad"),
        )


@dataclass(frozen=True)
class PlannerState(_Message):
    """``beacon/state``: the planner's decision and its model of every AUV's error."""

    NAME: ClassVar[str] = "PlannerState"
    header: Header
    step: int  # u64
    turn_rad: float
    feasible: bool
    model: tuple[ModelEllipse, ...]

    @classmethod
    def read(cls, r: Reader) -> "PlannerState":
        return cls(
            header=Header.read(r),
            step=r.u64("PlannerState.step"),
            turn_rad=r.f64("PlannerState.turn_rad"),
            feasible=r.bool("PlannerState.feasible"),
            model=tuple(r.seq(ModelEllipse.read, "PlannerState.model")),
        )

    def check(self) -> str | None:
        why = _finite("turn_rad", [self.turn_rad])
        if why:
            return why
        for m in self.model:
            why = _finite("model", [m.eps_m, m.epsbar_m, m.theta_rad])
            if why:
                return why
        return None


@dataclass(frozen=True)
class PlannedPath(_Message):
    """``beacon/plan``: an offline plan, the beacon's whole path."""

    NAME: ClassVar[str] = "PlannedPath"
    header: Header
    tau_s: float
    positions_m: tuple[tuple[float, float], ...]
    turns_rad: tuple[float, ...]

    @classmethod
    def read(cls, r: Reader) -> "PlannedPath":
        return cls(
            header=Header.read(r),
            tau_s=r.f64("PlannedPath.tau_s"),
            positions_m=tuple(r.seq(lambda r: _pair(r, "PlannedPath.positions_m"), "PlannedPath.positions_m")),
            turns_rad=tuple(r.seq(lambda r: r.f64("PlannedPath.turns_rad"), "PlannedPath.turns_rad")),
        )


# --- The lockstep clock (wire::sim) ------------------------------------------------------------------


def _counts(r: Reader, what: str) -> tuple[tuple[str, int], ...]:
    return tuple(r.seq(lambda r: (r.string(what), r.u64(what)), what))


@dataclass(frozen=True)
class Grant(_Message):
    """``sim/@grant/<member>``: the clock grants a step."""

    NAME: ClassVar[str] = "Grant"
    step: int  # u64
    t_ns: int  # u64
    expect: tuple[tuple[str, int], ...]  # Vec<(String, u64)>
    act: bool
    horizon_ns: int | None  # Option<u64>: the member may act at its own events before it, in this step
    wakers: tuple[str, ...]  # in step 0: the key expressions whose messages wake a member

    @classmethod
    def read(cls, r: Reader) -> "Grant":
        return cls(
            step=r.u64("Grant.step"),
            t_ns=r.u64("Grant.t_ns"),
            expect=_counts(r, "Grant.expect"),
            act=r.bool("Grant.act"),
            horizon_ns=r.option(lambda r: r.u64("Grant.horizon_ns"), "Grant.horizon_ns"),
            wakers=tuple(r.seq(lambda r: r.string("Grant.wakers"), "Grant.wakers")),
        )


@dataclass(frozen=True)
class Ready(_Message):
    """``sim/@ready/<member>``: a member is done with a step (``step`` = 2**64 - 1 before joining)."""

    NAME: ClassVar[str] = "Ready"
    JOINED: ClassVar[int] = (1 << 64) - 1
    member: str
    step: int  # u64
    next_event_ns: int | None  # Option<u64>
    published: tuple[tuple[str, int], ...]
    digest: int  # u64
    subscriptions: tuple[str, ...]
    sink: bool
    passive: tuple[str, ...]  # of ``subscriptions``, those whose messages do not wake the member
    t_ns: int  # u64: when the member last acted in ``step`` (later than the grant's if it ran ahead)

    @classmethod
    def read(cls, r: Reader) -> "Ready":
        return cls(
            member=r.string("Ready.member"),
            step=r.u64("Ready.step"),
            next_event_ns=r.option(lambda r: r.u64("Ready.next_event_ns"), "Ready.next_event_ns"),
            published=_counts(r, "Ready.published"),
            digest=r.u64("Ready.digest"),
            subscriptions=tuple(r.seq(lambda r: r.string("Ready.subscriptions"), "Ready.subscriptions")),
            sink=r.bool("Ready.sink"),
            passive=tuple(r.seq(lambda r: r.string("Ready.passive"), "Ready.passive")),
            t_ns=r.u64("Ready.t_ns"),
        )


@dataclass(frozen=True)
class Stop(_Message):
    """``sim/stop``: the run is over."""

    NAME: ClassVar[str] = "Stop"
    completed: bool
    reason: str
    steps: int  # u64
    digest: int  # u64

    @classmethod
    def read(cls, r: Reader) -> "Stop":
        return cls(
            completed=r.bool("Stop.completed"),
            reason=r.string("Stop.reason"),
            steps=r.u64("Stop.steps"),
            digest=r.u64("Stop.digest"),
        )


# --- Processes (wire::node, wire::origin) ------------------------------------------------------------


@dataclass(frozen=True)
class NodeStatus(_Message):
    """``status/<member>``: a process's account of what it accepted and refused."""

    NAME: ClassVar[str] = "NodeStatus"
    header: Header
    member: str
    incarnation: int  # u64
    accepted: int  # u64
    rejected: tuple[tuple[str, int], ...]  # Vec<(String, u64)>
    stopped: bool

    @classmethod
    def read(cls, r: Reader) -> "NodeStatus":
        return cls(
            header=Header.read(r),
            member=r.string("NodeStatus.member"),
            incarnation=r.u64("NodeStatus.incarnation"),
            accepted=r.u64("NodeStatus.accepted"),
            rejected=_counts(r, "NodeStatus.rejected"),
            stopped=r.bool("NodeStatus.stopped"),
        )

    def rejected_total(self) -> int:
        return sum(n for _, n in self.rejected)


@dataclass(frozen=True)
class Origin(_Message):
    """The Zenoh attachment of every payload: who published it, which incarnation, its number on the
    key (from 0)."""

    NAME: ClassVar[str] = "Origin"
    sender: str
    incarnation: int  # u64
    seq: int  # u64

    @classmethod
    def read(cls, r: Reader) -> "Origin":
        return cls(
            sender=r.string("Origin.sender"),
            incarnation=r.u64("Origin.incarnation"),
            seq=r.u64("Origin.seq"),
        )

    def json(self) -> dict:
        # Serialised as a struct inside echo's line: its own field order.
        return {"sender": self.sender, "incarnation": self.incarnation, "seq": self.seq}


#: Every bus message type, by its name (``type`` in echo's lines).
MESSAGES: dict[str, type] = {
    cls.NAME: cls
    for cls in (
        Transmit,
        Reception,
        ModemLink,
        DeadReckoning,
        NavFix,
        BeaconCommand,
        Truth,
        Estimate,
        PlannerState,
        PlannedPath,
        Grant,
        Ready,
        Stop,
        NodeStatus,
    )
}
