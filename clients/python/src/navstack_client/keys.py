"""navstack's key expressions (``wire::keys``) and their parser: which stream a key is, and which message
type it carries (``wire::json::type_of_key``). Every key lives under ``navstack/<mission>/``."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "Key",
    "KINDS",
    "root",
    "all_of",
    "parse",
    "mission_of",
    "type_of",
    "type_of_key",
    "last_chunk",
]


def root(mission: str) -> str:
    """``navstack/<mission>``."""
    return f"navstack/{mission}"


def all_of(mission: str) -> str:
    """``navstack/<mission>/**``: every message of a mission but the clock's grants and readies, whose
    ``@grant`` / ``@ready`` chunks are Zenoh verbatim chunks that no wildcard matches."""
    return f"navstack/{mission}/**"


#: Each kind of key and the message type it carries (None: a liveliness token, no message).
KINDS: dict[str, str | None] = {
    "AcousticTx": "Transmit",
    "AcousticRx": "Reception",
    "ModemLink": "ModemLink",
    "DeadReckoning": "DeadReckoning",
    "BeaconNav": "NavFix",
    "BeaconCommand": "BeaconCommand",
    "Truth": "Truth",
    "Estimate": "Estimate",
    "PlannerState": "PlannerState",
    "PlannedPath": "PlannedPath",
    "SimGrant": "Grant",
    "SimReady": "Ready",
    "SimStop": "Stop",
    "Node": None,
    "Status": "NodeStatus",
}


@dataclass(frozen=True)
class Key:
    """A parsed key of a mission: its ``kind`` (a name of ``KINDS``, as ``wire::keys::Key``'s variants)
    and whose it is (``name``: the node, AUV or member; None for the keys that name nobody)."""

    kind: str
    name: str | None = None

    @property
    def type_name(self) -> str | None:
        """The message type the key carries (None for a liveliness token)."""
        return KINDS[self.kind]


def parse(mission: str, key: str) -> Key | None:
    """Parses ``key`` as one of ``mission``'s keys; None for anything else, wildcards included."""
    prefix = f"navstack/{mission}/"
    if not key.startswith(prefix):
        return None
    chunks = key[len(prefix) :].split("/")
    if any(c == "" or "*" in c or "$" in c for c in chunks):
        return None
    match chunks:
        case ["acoustic", "tx", node]:
            return Key("AcousticTx", node)
        case ["acoustic", "rx", node]:
            return Key("AcousticRx", node)
        case ["modem", node, "link"]:
            return Key("ModemLink", node)
        case ["vehicle", "beacon", "nav"]:
            return Key("BeaconNav")
        case ["vehicle", "beacon", "command"]:
            return Key("BeaconCommand")
        case ["vehicle", auv, "dr"]:
            return Key("DeadReckoning", auv)
        case ["truth", node]:
            return Key("Truth", node)
        case ["auv", auv, "estimate"]:
            return Key("Estimate", auv)
        case ["beacon", "state"]:
            return Key("PlannerState")
        case ["beacon", "plan"]:
            return Key("PlannedPath")
        case ["sim", "@grant", member]:
            return Key("SimGrant", member)
        case ["sim", "@ready", member]:
            return Key("SimReady", member)
        case ["sim", "stop"]:
            return Key("SimStop")
        case ["node", name]:
            return Key("Node", name)
        case ["status", member]:
            return Key("Status", member)
    return None


def mission_of(key: str) -> str | None:
    """The mission of a navstack key (``navstack/<mission>/…``), None for a key outside ``navstack/``."""
    if not key.startswith("navstack/"):
        return None
    return key[len("navstack/") :].split("/")[0]


def type_of(key: Key) -> str | None:
    """The message type a parsed key carries."""
    return key.type_name


def type_of_key(key: str) -> str | None:
    """The message type a concrete key of navstack carries (None for any other key, and for liveliness
    tokens)."""
    mission = mission_of(key)
    if mission is None:
        return None
    parsed = parse(mission, key)
    return parsed.type_name if parsed else None


def last_chunk(key: str) -> str:
    """The last chunk of a key expression (the node or member name of the keys above)."""
    return key.rsplit("/", 1)[-1]
