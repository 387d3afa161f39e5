"""Joining a rig's bus from Python: sessions, typed publishers and subscribers, control queries.

An open bus (the hub on loopback, as ``blindswitch up`` starts it)::

    from blindswitch import bus
    from blindswitch.messages import HandState

    session = bus.open_session(connect="tcp/127.0.0.1:7447")
    sub = bus.subscribe(session, "sim0", "hand/state", lambda s: print(s.position_rad[:4]))

A secured bus: the identity's certificates from ``blindswitch certs init`` (its bundle folder,
``tls/bundles/policy``, or the whole ``tls/`` folder) and the hub's TLS endpoint::

    session = bus.open_session(connect="tls/rig-host:7447", tls_dir="policy", identity="policy")

The rules are those of the Rust services (``crates/bus``): every message is ROS 2 CDR under
the encoding ``application/cdr;<type>``, published express and lossless; control queries
carry JSON; a service announces itself with a liveliness token ``bs/<rig>/<service>/alive``
and answers ``bs/<rig>/<service>/stats``.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from pathlib import Path
from typing import Any, Callable

import zenoh

from blindswitch import keys, messages
from blindswitch.cdr import DecodeError, stamp_of

log = logging.getLogger("blindswitch.bus")

#: The hub ``blindswitch up`` starts, seen from the same machine.
DEFAULT_CONNECT = "tcp/127.0.0.1:7447"


class BusError(RuntimeError):
    """A query nobody answered, a refusal, or a bad reply; the message names the key."""


class CertError(BusError):
    """A certificate file of the identity is missing."""


def cert_files(tls_dir: str | os.PathLike, identity: str) -> tuple[Path, Path, Path]:
    """The CA, certificate and key of ``identity`` in ``tls_dir``; names a missing one."""
    d = Path(tls_dir)
    files = (d / "ca.pem", d / f"{identity}.pem", d / f"{identity}.key")
    for f in files:
        if not f.is_file():
            raise CertError(
                f"{f} is missing: the certificates of identity `{identity}` "
                f"(make them with `blindswitch certs init --dir {d}`)"
            )
    return files


def session_config(
    connect: str | list[str] = DEFAULT_CONNECT,
    tls_dir: str | os.PathLike | None = None,
    identity: str | None = None,
    mode: str = "client",
    listen: str = "tcp/127.0.0.1:0",
) -> zenoh.Config:
    """The Zenoh config of a session on the rig's bus (as ``crates/bus/src/config.rs`` makes one).

    ``mode="client"`` (tools, and every session of a secured bus) goes through the hub;
    ``mode="peer"`` (a service on an open bus, as the Rust services are) meets the other
    services through the hub and then talks to them directly, listening on ``listen``. On an
    open bus the hub drops what it forwards to a member whose link is full, so a service on the
    loop's path is a peer there (docs/python.md).

    With ``tls_dir`` the session presents ``identity``'s certificate (mutual TLS) and checks
    that the hub's certificate names the host it dials; the hub then grants what the access
    table gives that identity (docs/security.md).
    """
    if mode not in ("client", "peer"):
        raise BusError(f"mode `{mode}` is neither `client` nor `peer`")
    if tls_dir is not None and mode != "client":
        raise BusError("on a secured bus every session is a client of the hub: it is where the access control is")
    endpoints = [connect] if isinstance(connect, str) else list(connect)
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("connect/endpoints", json.dumps(endpoints))
    config.insert_json5("scouting/multicast/enabled", "false")
    if mode == "peer":
        config.insert_json5("listen/endpoints", json.dumps([listen]))
        # Connect in the background, as the Rust services do: no wait for scouted peers.
        config.insert_json5("open/return_conditions/connect_scouted", "false")
    if tls_dir is not None:
        if identity is None:
            raise CertError("a secured bus needs the identity whose certificate to present (e.g. `policy`)")
        ca, cert, key = cert_files(tls_dir, identity)
        config.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(ca)))
        config.insert_json5("transport/link/tls/connect_private_key", json.dumps(str(key)))
        config.insert_json5("transport/link/tls/connect_certificate", json.dumps(str(cert)))
        config.insert_json5("transport/link/tls/enable_mtls", "true")
        config.insert_json5("transport/link/tls/verify_name_on_connect", "true")
    return config


def open_session(
    connect: str | list[str] = DEFAULT_CONNECT,
    tls_dir: str | os.PathLike | None = None,
    identity: str | None = None,
    mode: str = "client",
) -> zenoh.Session:
    """A Zenoh session on the bus of the hub at ``connect`` (see :func:`session_config`)."""
    return zenoh.open(session_config(connect, tls_dir, identity, mode))


def message_type(topic: str) -> type:
    """The message class a topic carries."""
    return getattr(messages, keys.TOPICS[keys._topic(topic)])


class Publisher:
    """Typed messages on one topic: stamps each with its ``seq`` and ``source``."""

    def __init__(self, session: zenoh.Session, rig: str, topic: str, source: str):
        self.cls = message_type(topic)
        self.key = keys.topic_key(rig, topic)
        self.source = source
        self.seq = 0
        self.published = 0
        self._pub = session.declare_publisher(
            self.key,
            encoding=zenoh.Encoding(keys.encoding(self.cls.TYPE_NAME)),
            # Control-loop traffic: sent at once, never dropped (as the Rust publishers).
            express=True,
            congestion_control=zenoh.CongestionControl.BLOCK,
        )

    def publish(self, message, stamp_ns: int | None = None):
        """Publishes ``message`` (of this topic's type) with the next seq and this source."""
        if not isinstance(message, self.cls):
            raise TypeError(f"{self.key} carries {self.cls.TYPE_NAME}, not {type(message).__name__}")
        if stamp_ns is not None:
            message.stamp_ns = stamp_ns
        message.seq = self.seq
        message.source = self.source
        self.seq = (self.seq + 1) & 0xFFFFFFFF
        self._pub.put(message.encode())
        self.published += 1

    def undeclare(self):
        self._pub.undeclare()


class Counters:
    """What the stats query reports: messages in, out, malformed; step times."""

    MAX_STEPS = 4096

    def __init__(self):
        self.received = 0
        self.malformed = 0
        self.steps_us: list[float] = []
        self.steps = 0
        self.lock = threading.Lock()

    def add_step(self, seconds: float):
        with self.lock:
            self.steps += 1
            self.steps_us.append(seconds * 1e6)
            if len(self.steps_us) > self.MAX_STEPS:
                del self.steps_us[: len(self.steps_us) - self.MAX_STEPS]

    def snapshot(self, published: int) -> dict[str, Any]:
        """The JSON the Rust ``CounterSnapshot`` has."""
        with self.lock:
            s = sorted(self.steps_us)
        pick = (lambda q: s[int((len(s) - 1) * q)]) if s else (lambda q: 0.0)
        return {
            "received": self.received,
            "published": published,
            "malformed": self.malformed,
            "overflow": 0,
            "steps": self.steps,
            "step_us": {"median": pick(0.5), "p99": pick(0.99)},
        }


def subscribe(
    session: zenoh.Session,
    rig: str,
    topic: str,
    callback: Callable[[Any], None],
    counters: Counters | None = None,
    stamps: Callable[[int], bool] | None = None,
):
    """Calls ``callback`` with each decoded message of ``topic``, on Zenoh's receive thread.

    A sample that does not decode as the topic's type, or whose encoding declares another
    type, is dropped, counted in ``counters`` and logged; the subscription goes on. With
    ``stamps``, only messages whose ``stamp_ns`` (every message's first field) it accepts are
    decoded at all: the policy takes one 100 Hz state in ten.
    """
    cls = message_type(topic)
    key = keys.topic_key(rig, topic)

    def on_sample(sample: zenoh.Sample):
        declared = keys.declared_type(str(sample.encoding))
        payload = sample.payload.to_bytes()
        stamp = stamp_of(payload)
        if stamps is not None and stamp is not None and not stamps(stamp):
            if counters is not None:
                counters.received += 1
            return
        try:
            if declared is not None and declared != cls.TYPE_NAME:
                raise DecodeError(f"expected a {cls.TYPE_NAME}, but the sender declared {declared}")
            message = cls.decode(payload)
        except DecodeError as e:
            if counters is not None:
                counters.malformed += 1
            log.warning("dropped a malformed message on %s: %s", key, e)
            return
        if counters is not None:
            counters.received += 1
        callback(message)

    return session.declare_subscriber(key, logged(on_sample, key))


def logged(callback: Callable[[Any], None], what: str) -> Callable[[Any], None]:
    """``callback``, with any exception it raises logged with its traceback: zenoh-python
    drops what a callback raises without a word."""

    def call(arg):
        try:
            callback(arg)
        except Exception:
            log.exception("a callback on %s failed", what)

    return call


def ask(session: zenoh.Session, key: str, body: Any = None, timeout: float = 10.0) -> Any:
    """A control query's JSON reply (asking again while no service answers, until ``timeout``).

    A refusal raises :class:`BusError` with the service's reason.
    """
    payload = json.dumps(body).encode() if body is not None else b""
    deadline = time.monotonic() + timeout
    while True:
        left = max(deadline - time.monotonic(), 0.05)
        replies = session.get(key, payload=payload, timeout=left)
        for reply in replies:
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes() or b"null")
            raw = reply.err.payload.to_bytes()
            try:
                reason = json.loads(raw)["error"]
            except (ValueError, KeyError, TypeError):
                reason = raw.decode("utf-8", "replace")
            raise BusError(f"{key}: refused: {reason}")
        if time.monotonic() + 0.05 >= deadline:
            raise BusError(f"{key}: no service answered within {timeout:.1f} s")
        time.sleep(0.05)


def results(session: zenoh.Session, rig: str, timeout: float = 10.0, **filters: str) -> list[dict]:
    """The trials the supervisor stored, as ``blindswitch results`` gets them.

    ``filters`` are the results query's selector parameters: ``model``, ``variant``, ``set``,
    ``outcome``.
    """
    key = keys.query_key(rig, "supervisor/results")
    if filters:
        key += "?" + ";".join(f"{k}={v}" for k, v in filters.items())
    return ask(session, key, timeout=timeout)


def run_protocol(session: zenoh.Session, rig: str, protocol: str | os.PathLike, timeout: float = 30.0) -> dict:
    """Asks the supervisor to run a protocol file with the policy on the bus, as ``blindswitch
    eval --external`` does: the reply names the run and the trials it will run (those not
    stored yet); their outcomes come as ``supervisor/events`` and then from :func:`results`."""
    path = Path(protocol)
    body = {"protocol_toml": path.read_text(encoding="utf-8"), "protocol_origin": str(path)}
    return ask(session, keys.query_key(rig, "supervisor/run"), body, timeout=timeout)


class Node:
    """A service on the bus: its liveliness token, and its counters under the stats query."""

    def __init__(self, session: zenoh.Session, rig: str, service: str):
        self.session = session
        self.rig = keys.check_chunk("rig id", rig)
        self.service = keys.check_chunk("service name", service)
        self.source = f"{rig}/{service}"
        self.counters = Counters()
        self.publishers: list[Publisher] = []
        self._token = session.liveliness().declare_token(keys.alive_key(rig, service))
        stats = keys.stats_key(rig, service)
        self._stats = session.declare_queryable(stats, logged(self._answer_stats, stats))

    def _answer_stats(self, query: zenoh.Query):
        published = sum(p.published for p in self.publishers)
        query.reply(query.key_expr, json.dumps(self.counters.snapshot(published)).encode())

    def publisher(self, topic: str) -> Publisher:
        """A typed publisher stamped with this node's source."""
        p = Publisher(self.session, self.rig, topic, self.source)
        self.publishers.append(p)
        return p

    def subscribe(self, topic: str, callback: Callable[[Any], None], stamps: Callable[[int], bool] | None = None):
        """:func:`subscribe`, counted in this node's counters."""
        return subscribe(self.session, self.rig, topic, callback, self.counters, stamps)

    def serve(self, query: str, handler: Callable[[Any], Any]):
        """Answers ``query`` with ``handler(body)`` as JSON; an exception is the error reply."""
        key = keys.query_key(self.rig, query)

        def on_query(q: zenoh.Query):
            try:
                raw = q.payload.to_bytes() if q.payload is not None else b""
                body = json.loads(raw) if raw else None
                q.reply(key, json.dumps(handler(body)).encode())
            except Exception as e:  # the caller gets the reason; the service goes on
                log.warning("refused a control request on %s: %s", key, e)
                q.reply_err(json.dumps({"error": f"{key}: {e}"}).encode())

        return self.session.declare_queryable(key, logged(on_query, key))

    def close(self):
        """Withdraws the liveliness token and closes the session."""
        self._token.undeclare()
        self.session.close()
