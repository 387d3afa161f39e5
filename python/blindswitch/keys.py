"""The key rules of the bus: ``bs/<rig>/<service>/<topic>``, as ``schemas/src/keys.rs`` has them.

    >>> from blindswitch import keys
    >>> keys.topic_key("sim0", "hand/state")
    'bs/sim0/hand/state'
    >>> keys.query_key("sim0", "policy/start")
    'bs/sim0/policy/start'

The package's tests compare every key here with the Rust side's (``blindswitch topic list
--json``), so the two cannot drift.
"""

from __future__ import annotations

import re

#: Root of every key of the project.
ROOT = "bs"

#: Every data topic: its path under the rig, and the message type it carries.
TOPICS: dict[str, str] = {
    "hand/state": "HandState",
    "hand/command": "HandCommand",
    "tactile/raw": "TactileFrame",
    "tactile/features": "TactileFeatures",
    "policy/output": "PolicyOutput",
    "world/state": "WorldState",
    "supervisor/events": "TrialEvent",
    "teacher/state": "TeacherState",
    "teacher/events": "TrialEvent",
    "world/hand": "HandState",
    "hand/status": "DeviceStatus",
    "tactile/status": "DeviceStatus",
    "bench/ping": "Ping",
    "bench/pong": "Ping",
}

#: Every control query (JSON bodies; ``blindswitch.control`` has their shapes).
QUERIES: tuple[str, ...] = (
    "world/reset",
    "world/objects",
    "teacher/arm",
    "teacher/start",
    "encoder/start",
    "policy/start",
    "policy/stop",
    "supervisor/run",
    "supervisor/results",
    "supervisor/judge",
    "teacher/judge",
)

#: The services' names: the third chunk of their keys and of their liveliness token.
SERVICES: tuple[str, ...] = ("world", "hand", "tactile", "teacher", "recorder", "encoder", "policy", "supervisor")

_CHUNK = re.compile(r"[a-z0-9_-]{1,64}")


class NameError_(ValueError):
    """A rig id or service name that is not one key chunk."""


def check_chunk(what: str, value: str) -> str:
    """``value`` if it is a valid key chunk (1-64 of ``a-z 0-9 _ -``), else :class:`NameError_`."""
    if not isinstance(value, str) or not _CHUNK.fullmatch(value):
        raise NameError_(f"{what} `{value}` is not valid: use 1-64 characters of a-z, 0-9, `_` and `-`")
    return value


def _topic(path: str) -> str:
    path = path.strip("/")
    if path not in TOPICS:
        raise KeyError(f"`{path}` is not a topic (known: {', '.join(TOPICS)})")
    return path


def topic_key(rig: str, topic: str) -> str:
    """Key of a data topic, e.g. ``bs/sim0/hand/state``."""
    return f"{ROOT}/{check_chunk('rig id', rig)}/{_topic(topic)}"


def query_key(rig: str, query: str) -> str:
    """Key of a control query, e.g. ``bs/sim0/policy/start``."""
    if query not in QUERIES:
        raise KeyError(f"`{query}` is not a query (known: {', '.join(QUERIES)})")
    return f"{ROOT}/{check_chunk('rig id', rig)}/{query}"


def query_tree(rig: str, query: str) -> str:
    """Everything under a query's key: the results query takes its filters as chunks there."""
    return query_key(rig, query) + "/**"


def alive_key(rig: str, service: str) -> str:
    """Liveliness token of a running service: ``bs/<rig>/<service>/alive``."""
    return f"{ROOT}/{check_chunk('rig id', rig)}/{check_chunk('service name', service)}/alive"


def alive_selector(rig: str) -> str:
    """The liveliness tokens of every service of the rig."""
    return f"{ROOT}/{check_chunk('rig id', rig)}/*/alive"


def stats_key(rig: str, service: str) -> str:
    """A service's counters query (JSON reply)."""
    return f"{ROOT}/{check_chunk('rig id', rig)}/{check_chunk('service name', service)}/stats"


def rig_all(rig: str) -> str:
    """Every key of the rig: ``bs/<rig>/**``."""
    return f"{ROOT}/{check_chunk('rig id', rig)}/**"


def encoding(type_name: str) -> str:
    """The Zenoh encoding a message is published with: ``application/cdr;<type name>``."""
    return f"application/cdr;{type_name}"


def declared_type(encoding_: str) -> str | None:
    """The message type a sample's encoding declares, if any."""
    _, sep, schema = encoding_.partition(";")
    return schema or None if sep else None
