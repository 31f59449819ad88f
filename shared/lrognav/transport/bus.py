"""The Zenoh side of the contract: sessions, typed publishers and subscribers, presence, queries.

Consumes a :class:`~lrognav.config.BusConfig` and the topic table; produces an open Zenoh session
wrapped in :class:`Bus`. This package (``lrognav.transport``) and the bus tools are the only code
that imports Zenoh; the algorithms never do.

Pitfalls handled here (measured, the reference specs/platform_probe.md): sessions are always closed
(an unclosed callback subscriber hangs the process at exit); multicast scouting is off and peers
listen on 127.0.0.1 unless told otherwise; a client with no reachable router fails at once, so
opening retries until ``connect_timeout_s``; ``put()`` takes bytes only; large payloads go through
shared memory when enabled (about 2x lower latency for a 2 MB frame on one host). Zenoh drops
samples of droppable topics under congestion without a word, so every put carries a sequence
number (:mod:`lrognav.transport.sequence`) from which subscribers count the gaps.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from lrognav.codec import ArrayCodec, DecodeError, decode, encode, encoding_of
from lrognav.config import BusConfig
from lrognav.errors import LrognavError
from lrognav.messages import Message
from lrognav.topics import Topic
from lrognav.transport.sequence import SequenceStamper

log = logging.getLogger("lrognav.bus")

SHM_POOL_BYTES = 64 * 1024 * 1024
SHM_THRESHOLD_BYTES = 64 * 1024


class BusError(LrognavError, RuntimeError):
    """The bus could not be opened or used; the message says what to check."""


def zenoh_config(cfg: BusConfig) -> zenoh.Config:
    """A zenoh.Config from our settings, applied over ``cfg.zenoh_config_file`` if given.

    The file's connect and listen endpoints stand unless ``cfg`` names endpoints of its own
    (see :class:`~lrognav.config.BusConfig`); mode, scouting and shared memory always come from
    ``cfg``, and ``cfg.tls_*`` sets the client certificate over whatever the file says.
    """
    if cfg.zenoh_config_file is not None:
        try:
            zc = zenoh.Config.from_file(str(cfg.zenoh_config_file))
        except zenoh.ZError as exc:
            raise BusError(f"cannot read zenoh config {cfg.zenoh_config_file}: {exc}") from None
    else:
        zc = zenoh.Config()
    zc.insert_json5("mode", json.dumps(cfg.mode))
    zc.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    listen = list(cfg.listen)
    if not listen and cfg.mode == "peer" and cfg.zenoh_config_file is None:
        # Zenoh's default for a peer is every interface; peers that meet through a router
        # need their own endpoint to see each other's queryables and tokens.
        listen = ["tcp/127.0.0.1:0"]
    if listen or cfg.zenoh_config_file is None:
        zc.insert_json5("listen/endpoints", json.dumps(listen))
    if cfg.connect or cfg.zenoh_config_file is None:
        zc.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    if cfg.mode == "client" and not json.loads(zc.get_json("connect/endpoints")):
        raise BusError(
            f"zenoh config {cfg.zenoh_config_file} has no connect endpoints for a client: "
            "add connect.endpoints to it or set LROGNAV_ZENOH_CONNECT"
        )
    if cfg.tls_dir is not None:
        d = cfg.tls_dir
        tls = {
            "root_ca_certificate": str(d / "ca.crt"),
            "connect_private_key": str(d / f"{cfg.tls_identity}.key"),
            "connect_certificate": str(d / f"{cfg.tls_identity}.crt"),
            "enable_mtls": True,
        }
        for field_name, value in tls.items():
            zc.insert_json5(f"transport/link/tls/{field_name}", json.dumps(value))
    zc.insert_json5("transport/shared_memory/enabled", json.dumps(cfg.shared_memory))
    if cfg.admin_space:
        zc.insert_json5(
            "adminspace",
            json.dumps({"enabled": True, "permissions": {"read": True, "write": False}}),
        )
    return zc


def connect_endpoints(cfg: BusConfig) -> list[str]:
    """Where a session made from ``cfg`` connects (the file's endpoints when ``cfg`` has none)."""
    return json.loads(zenoh_config(cfg).get_json("connect/endpoints"))


def listen_endpoints(cfg: BusConfig) -> list[str]:
    """Where a session made from ``cfg`` listens (the file's endpoints when ``cfg`` has none)."""
    return json.loads(zenoh_config(cfg).get_json("listen/endpoints"))


def open_session(cfg: BusConfig) -> zenoh.Session:
    """Open a session; a client retries until its router answers or ``connect_timeout_s``."""
    deadline = time.monotonic() + cfg.connect_timeout_s
    delay_s = 0.05
    warned = False
    zc = zenoh_config(cfg)
    connect = json.loads(zc.get_json("connect/endpoints"))
    while True:
        try:
            return zenoh.open(zc)
        except zenoh.ZError as exc:
            if cfg.mode != "client" or time.monotonic() + delay_s > deadline:
                where = ", ".join(connect) or "(no endpoints)"
                if cfg.zenoh_config_file is not None:
                    where += f" from {cfg.zenoh_config_file}"
                hint = (
                    "Is the router up (`lrognav up`), and does LROGNAV_ZENOH_CONNECT point at it?"
                    if cfg.mode == "client"
                    else "Is another process (another `lrognav up`?) listening there, and is "
                    "the address one of this host's?"
                )
                raise BusError(
                    f"cannot open a Zenoh {cfg.mode} session (connect {where}, "
                    f"listen {', '.join(cfg.listen) or '-'}): {exc}. {hint}"
                ) from None
            if not warned:
                log.warning(
                    "router %s not reachable yet; retrying for %.0f s",
                    ",".join(connect),
                    cfg.connect_timeout_s,
                )
                warned = True
            time.sleep(delay_s)
            delay_s = min(delay_s * 2, 1.0)


@dataclass(frozen=True)
class RawSample:
    """A received sample before decoding."""

    key: str
    payload: bytes
    encoding: str
    arrival_ns: int
    shm: bool = False
    deleted: bool = False
    attachment: bytes | None = None  # rmw_zenoh samples carry their sequence number and GID here


def _raw(sample: zenoh.Sample) -> RawSample:
    payload = sample.payload
    attachment = sample.attachment
    return RawSample(
        key=str(sample.key_expr),
        payload=payload.to_bytes(),
        encoding=str(sample.encoding),
        arrival_ns=time.time_ns(),
        shm=payload.as_shm() is not None,
        deleted=sample.kind == zenoh.SampleKind.DELETE,
        attachment=None if attachment is None else attachment.to_bytes(),
    )


class Publisher:
    """Publishes one topic's messages (or raw payloads on any key), counting what it sends;
    each sample carries the next sequence number of this publisher as its attachment."""

    def __init__(
        self,
        bus: Bus,
        key: str,
        encoding: str,
        *,
        codecs: dict[str, ArrayCodec] | None = None,
        droppable: bool = True,
        large: bool = False,
        express: bool = False,
    ) -> None:
        self.key = key
        self.encoding = encoding
        self.codecs = codecs or {}
        self.messages = 0
        self.bytes = 0
        self._bus = bus
        self._use_shm = large and bus.config.shared_memory
        self._stamper = SequenceStamper()
        self._put_lock = threading.Lock()  # sequence numbers must leave in their order
        self._pub = bus.session.declare_publisher(
            key,
            encoding=zenoh.Encoding(encoding),
            congestion_control=(
                zenoh.CongestionControl.DROP if droppable else zenoh.CongestionControl.BLOCK
            ),
            priority=zenoh.Priority.DATA if droppable else zenoh.Priority.INTERACTIVE_HIGH,
            express=express,
        )

    def put(self, message: Message, codecs: dict[str, ArrayCodec] | None = None) -> int:
        """Encode and send; returns the payload size in bytes. ``codecs`` override the
        publisher's for this message (the mapper deflates only its keyframes)."""
        return self.put_bytes(encode(message, {**self.codecs, **codecs} if codecs else self.codecs))

    def put_bytes(self, payload: bytes) -> int:
        shm_buf = self._bus.shm_buffer(payload) if self._use_shm else None
        data = zenoh.ZBytes(shm_buf) if shm_buf is not None else payload
        with self._put_lock:
            self._pub.put(data, attachment=self._stamper.next())
        self.messages += 1
        self.bytes += len(payload)
        return len(payload)

    def has_subscribers(self) -> bool:
        return bool(self._pub.matching_status.matching)

    def wait_for_subscribers(self, timeout_s: float) -> bool:
        """Block until a subscriber matches this key (Zenoh drops puts nobody wants)."""
        deadline = time.monotonic() + timeout_s
        while not self.has_subscribers():
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)
        return True

    def undeclare(self) -> None:
        self._pub.undeclare()


class Bus:
    """An open Zenoh session with the project's conventions. Use as a context manager."""

    def __init__(self, config: BusConfig) -> None:
        self.config = config
        self.session = open_session(config)
        self._closed = False
        self._shm_provider: Any = None
        self._shm_lock = threading.Lock()
        self._shm_failed = False

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self.session.close()

    @property
    def robot(self) -> str:
        return self.config.robot

    # ---- shared memory ----------------------------------------------------------------------
    def shm_buffer(self, payload: bytes) -> Any:
        """A shared-memory copy of a large payload, or None to send it inline."""
        if len(payload) < SHM_THRESHOLD_BYTES or self._shm_failed:
            return None
        with self._shm_lock:
            if self._shm_provider is None:
                try:
                    self._shm_provider = zenoh.shm.ShmProvider.default_backend(SHM_POOL_BYTES)
                except Exception as exc:  # no /dev/shm in some containers
                    log.warning("shared memory unavailable, sending inline: %s", exc)
                    self._shm_failed = True
                    return None
            try:
                buf = self._shm_provider.alloc(
                    len(payload), zenoh.shm.BlockOn(zenoh.shm.GarbageCollect())
                )
            except Exception as exc:
                log.debug("shm alloc of %d bytes failed (%s); sending inline", len(payload), exc)
                return None
        buf[0 : len(payload)] = payload
        return buf

    # ---- publishing -------------------------------------------------------------------------
    def publisher(self, topic: Topic, codecs: dict[str, ArrayCodec] | None = None) -> Publisher:
        """A publisher for ``topic``; ``codecs`` override the table's (which apply only with
        ``config.compression``)."""
        table = dict(topic.codecs) if self.config.compression else {}
        return Publisher(
            self,
            topic.key(self.robot),
            encoding_of(topic.message),
            codecs={**table, **(codecs or {})},
            droppable=topic.droppable,
            large=topic.large,
            express=not topic.droppable,
        )

    def raw_publisher(self, key: str, encoding: str, *, large: bool = False) -> Publisher:
        return Publisher(self, key, encoding, droppable=False, large=large)

    # ---- subscribing ------------------------------------------------------------------------
    def subscribe_raw(self, key_expr: str, callback: Callable[[RawSample], None]) -> Any:
        """Call ``callback`` on Zenoh's thread for each sample; keep it short."""

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                callback(_raw(sample))
            except Exception:  # a callback must never take down Zenoh's thread
                log.exception("subscriber callback for %s failed", key_expr)

        return self.session.declare_subscriber(key_expr, on_sample)

    def subscribe(
        self,
        topic: Topic,
        callback: Callable[[Message, RawSample], None],
        on_error: Callable[[DecodeError, RawSample], None] | None = None,
    ) -> Any:
        """Decode on Zenoh's thread (tools and tests; services use :class:`Service` queues)."""

        def on_raw(raw: RawSample) -> None:
            try:
                msg = decode(raw.payload, topic.message, raw.encoding, topic.max_bytes)
            except DecodeError as exc:
                if on_error is not None:
                    on_error(exc, raw)
                else:
                    log.warning("dropped a bad payload on %s: %s", raw.key, exc)
                return
            callback(msg, raw)

        return self.subscribe_raw(topic.key(self.robot), on_raw)

    # ---- presence -------------------------------------------------------------------------
    def declare_token(self, key: str) -> Any:
        return self.session.liveliness().declare_token(key)

    def watch_liveliness(self, pattern: str, callback: Callable[[str, bool], None]) -> Any:
        """``callback(key, alive)`` for tokens present now (history) and as they come and go."""

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)
            except Exception:
                log.exception("liveliness callback failed")

        return self.session.liveliness().declare_subscriber(pattern, on_sample, history=True)

    def alive(self, pattern: str, timeout_s: float = 1.0) -> list[str]:
        replies = self.session.liveliness().get(pattern, timeout=timeout_s)
        return sorted({str(r.ok.key_expr) for r in replies if r.ok is not None})

    # ---- queries ----------------------------------------------------------------------------
    def queryable(self, key: str, handler: Callable[[bytes, str], tuple[bytes, str]]) -> Any:
        """Answer queries on ``key``: ``handler(payload, parameters) -> (reply, encoding)``.

        A handler that raises answers with an error reply carrying the message, so the asker
        gets a reason instead of a timeout.
        """

        def on_query(query: zenoh.Query) -> None:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            try:
                reply, encoding = handler(payload, str(query.parameters))
            except Exception as exc:
                log.warning("query on %s failed: %s", key, exc)
                query.reply_err(f"{type(exc).__name__}: {exc}".encode())
                return
            query.reply(key, reply, encoding=zenoh.Encoding(encoding))

        return self.session.declare_queryable(key, on_query)

    def get(
        self, selector: str, payload: bytes | None = None, timeout_s: float = 2.0
    ) -> list[tuple[str, bytes, str, bool]]:
        """Ask every matching queryable; returns ``(key, payload, encoding, ok)`` per reply."""
        out = []
        kwargs: dict[str, Any] = {"timeout": timeout_s}
        if payload is not None:
            kwargs["payload"] = payload
        for reply in self.session.get(selector, **kwargs):
            if reply.ok is not None:
                s = reply.ok
                out.append((str(s.key_expr), s.payload.to_bytes(), str(s.encoding), True))
            else:
                e = reply.err
                out.append(("", e.payload.to_bytes(), str(e.encoding), False))
        return out
