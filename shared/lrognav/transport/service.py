"""The service runner every service uses: lifecycle, queues, counters, presence, clean shutdown.

Consumes a service name, its config object and a :class:`BusConfig`; produces a running process
that prints its config at start, declares ``lrognav/<robot>/alive/<service>``, answers its
counters on ``lrognav/<robot>/stats/<service>``, stops cleanly on SIGTERM and SIGINT, and runs
every handler on one thread (the one that calls :meth:`Service.spin`), so handlers need no locks.

Zenoh callbacks only copy the sample into a bounded per-subscription queue; a full queue drops
its oldest sample and counts it (``dropped`` in ``lrognav stats``). A sample bigger than its
topic's ``max_bytes`` is refused before it is queued, one whose arrays would decode beyond it
when it is decoded (``refused``); gaps in the publishers' sequence numbers are samples the
transport dropped on the way (``transport_dropped``). Subscriptions to the topic
table's large topics (frames, maps, potentials) keep only the newest sample by default: a slow
consumer (a model on a CPU) then acts on the latest frame, and its memory stays at one payload
instead of a backlog of megabytes. A payload that does not
decode, or a handler that raises, is logged (rate-limited), counted and dropped; the service
keeps running.
"""

from __future__ import annotations

import collections
import concurrent.futures
import ctypes
import logging
import os
import queue
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from lrognav import codec
from lrognav.codec import DecodeError, DecodeFailure
from lrognav.config import BusConfig, describe
from lrognav.messages import Direction, Message, ServiceStats, TopicCounters
from lrognav.topics import Topic, alive_key, check_name, stats_key, stats_pattern
from lrognav.transport.bus import Bus, Publisher, RawSample
from lrognav.transport.sequence import GapCounter

# Queued samples per subscription before the oldest is dropped: generous for small messages
# (a command must not be lost to a burst); large topics keep the newest one only (latest wins).
DEFAULT_QUEUE_LENGTH = 1024
LOG_EVERY_S = 5.0


@dataclass
class _Subscription:
    key: str
    topic: Topic | None
    handler: Callable[[Any], None]
    maxlen: int
    raw: bool
    max_bytes: int | None = None  # a bound on the payload bytes waiting, besides maxlen
    pending: collections.deque = field(default_factory=collections.deque)
    pending_bytes: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock)
    messages: int = 0
    bytes: int = 0
    dropped: int = 0
    decode_errors: int = 0
    refused: int = 0
    handler_errors: int = 0
    handler_time_total_s: float = 0.0
    handler_time_max_s: float = 0.0
    handled: int = 0  # handler calls, whatever became of the message
    discarded: int = 0  # of those, discarded by the handler (counted in dropped instead)
    gaps: GapCounter = field(default_factory=GapCounter)
    zenoh_sub: Any = None

    def counters(self) -> TopicCounters:
        mean_ms = 1e3 * self.handler_time_total_s / self.handled if self.handled else 0.0
        return TopicCounters(
            key=self.key,
            direction=Direction.IN,
            messages=self.messages,
            bytes=self.bytes,
            dropped=self.dropped,
            decode_errors=self.decode_errors,
            handler_errors=self.handler_errors,
            handler_time_mean_ms=mean_ms,
            handler_time_max_ms=1e3 * self.handler_time_max_s,
            # A message a handler discarded is a drop, not handled, so received = handled +
            # dropped + refused + bad (+ queued) holds exactly.
            handled=max(0, self.handled - self.discarded),
            refused=self.refused,
            transport_dropped=self.gaps.dropped,
        )


class _RateLimitedLog:
    """At most one line per (what, reason) every LOG_EVERY_S, with the count it stands for."""

    def __init__(self, logger: logging.Logger) -> None:
        self._log = logger
        self._last: dict[tuple[str, str], tuple[float, int]] = {}

    def warning(self, what: str, reason: str, text: str) -> None:
        now = time.monotonic()
        last, skipped = self._last.get((what, reason), (-1e9, 0))
        if now - last >= LOG_EVERY_S:
            more = f" (+{skipped} more like it)" if skipped else ""
            self._log.warning("%s%s", text, more)
            self._last[(what, reason)] = (now, 0)
        else:
            self._last[(what, reason)] = (last, skipped + 1)


class Service:
    """A running service. Open with ``with Service(...) as svc:``, declare, then ``svc.spin()``."""

    def __init__(
        self,
        name: str,
        bus_config: BusConfig,
        config: Any = None,
        *,
        logger: logging.Logger | None = None,
    ) -> None:
        self.name = check_name(name, "service")
        self.bus_config = bus_config
        self.config = config
        self.log = logger or logging.getLogger(f"lrognav.{name}")
        self._rl = _RateLimitedLog(self.log)
        self._subs: list[_Subscription] = []
        self._pubs: list[Publisher] = []
        self._timers: list[list[Any]] = []  # [period_s, next_due, fn]
        self._inbox: queue.SimpleQueue[int] = queue.SimpleQueue()
        self._calls: queue.SimpleQueue[tuple[Callable[[], Any], concurrent.futures.Future]] = (
            queue.SimpleQueue()
        )
        self._stop = threading.Event()
        self._started = time.monotonic()
        self.bus: Bus | None = None
        self._token: Any = None
        self._stats_q: Any = None
        self._queryables: list[Any] = []

    # ---- lifecycle --------------------------------------------------------------------------
    def __enter__(self) -> Service:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> None:
        self.log.info(
            "starting %s (pid %d, robot %s, zenoh %s connect=%s listen=%s)",
            self.name,
            os.getpid(),
            self.bus_config.robot,
            self.bus_config.mode,
            ",".join(self.bus_config.connect) or "-",
            ",".join(self.bus_config.listen) or "-",
        )
        if self.config is not None:
            self.log.info("config:\n%s", describe(self.config))
        self.bus = Bus(self.bus_config)
        robot = self.bus_config.robot
        self._stats_q = self.bus.queryable(stats_key(robot, self.name), self._answer_stats)
        self._token = self.bus.declare_token(alive_key(robot, self.name))

    def close(self) -> None:
        if self.bus is None:
            return
        bus, self.bus = self.bus, None
        # Undeclare the token first so monitors see the service leave before its topics stop.
        for entity in (
            self._token,
            *[s.zenoh_sub for s in self._subs],
            self._stats_q,
            *self._queryables,
        ):
            if entity is not None:
                try:
                    entity.undeclare()
                except Exception:  # already gone with a dying session
                    pass
        bus.close()
        self.log.info("%s stopped", self.name)

    def stop(self) -> None:
        """Ask :meth:`spin` to return (safe from any thread and from signal handlers)."""
        self._stop.set()
        self._inbox.put(-1)

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def install_signal_handlers(self) -> None:
        def on_signal(signum: int, _frame: Any) -> None:
            self.log.info("received %s, shutting down", signal.Signals(signum).name)
            self.stop()

        signal.signal(signal.SIGTERM, on_signal)
        signal.signal(signal.SIGINT, on_signal)

    # ---- declarations -----------------------------------------------------------------------
    def _need_bus(self) -> Bus:
        if self.bus is None:
            raise RuntimeError(f"service {self.name} is not open; use `with Service(...)`")
        return self.bus

    def publisher(
        self, topic: Topic, codecs: dict[str, codec.ArrayCodec] | None = None
    ) -> Publisher:
        pub = self._need_bus().publisher(topic, codecs)
        self._pubs.append(pub)
        return pub

    def raw_publisher(self, key: str, encoding: str, *, large: bool = False) -> Publisher:
        pub = self._need_bus().raw_publisher(key, encoding, large=large)
        self._pubs.append(pub)
        return pub

    def subscribe(
        self,
        topic: Topic,
        handler: Callable[[Message], None],
        *,
        latest: bool | None = None,
        queue_length: int | None = None,
    ) -> None:
        """Run ``handler(message)`` on the spin thread for each valid message of ``topic``.

        ``latest=True`` keeps only the newest unhandled message (for consumers slower than the
        producer); it is the default for ``topic.large``. Otherwise up to ``queue_length``
        (default :data:`DEFAULT_QUEUE_LENGTH`) wait, and older ones are dropped beyond that.
        """
        if latest is None:
            latest = topic.large and queue_length is None
        if queue_length is None:
            queue_length = DEFAULT_QUEUE_LENGTH
        maxlen = 1 if latest else queue_length
        self._add_sub(topic.key(self.bus_config.robot), topic, handler, maxlen, False)

    def subscribe_raw(
        self,
        key_expr: str,
        handler: Callable[[RawSample], None],
        *,
        queue_length: int = DEFAULT_QUEUE_LENGTH,
        queue_bytes: int | None = None,
    ) -> None:
        """Run ``handler(raw_sample)`` on the spin thread for every sample under ``key_expr``.

        ``queue_bytes`` bounds the payload bytes waiting as well: beyond it the oldest samples
        are dropped (counted), though the newest one always waits."""
        if queue_bytes is not None and queue_bytes < 1:
            raise ValueError("queue_bytes must be at least 1")
        self._add_sub(key_expr, None, handler, queue_length, True, queue_bytes)

    def _add_sub(
        self,
        key: str,
        topic: Topic | None,
        handler: Callable[[Any], None],
        maxlen: int,
        raw: bool,
        max_bytes: int | None = None,
    ) -> None:
        if maxlen < 1:
            raise ValueError("queue_length must be at least 1")
        sub = _Subscription(
            key=key, topic=topic, handler=handler, maxlen=maxlen, raw=raw, max_bytes=max_bytes
        )
        index = len(self._subs)
        self._subs.append(sub)

        cap = topic.max_bytes if topic is not None else None

        def on_sample(sample: RawSample) -> None:
            size = len(sample.payload)
            with sub.lock:
                sub.messages += 1
                sub.bytes += size
                sub.gaps.observe(sample.attachment)
                # Refused before it is queued: a queue of bombs is the growth the cap bounds.
                refused = cap is not None and size > cap
                if refused:
                    sub.refused += 1
                else:
                    if len(sub.pending) >= sub.maxlen:
                        sub.pending_bytes -= len(sub.pending.popleft().payload)
                        sub.dropped += 1
                    sub.pending.append(sample)
                    sub.pending_bytes += size
                    if sub.max_bytes is not None:
                        while sub.pending_bytes > sub.max_bytes and len(sub.pending) > 1:
                            sub.pending_bytes -= len(sub.pending.popleft().payload)
                            sub.dropped += 1
            if refused:
                self._rl.warning(
                    key,
                    DecodeFailure.REFUSED.value,
                    f"refused a {size} B payload on {sample.key}: the topic allows {cap} B",
                )
                return
            self._inbox.put(index)

        sub.zenoh_sub = self._need_bus().subscribe_raw(key, on_sample)

    def note_dropped(self, topic: Topic, count: int = 1) -> None:
        """Count messages of ``topic`` that a handler received but had to discard (a frame
        that never completed its pairing) in that subscription's ``dropped``, and no longer in
        its ``handled``."""
        key = topic.key(self.bus_config.robot)
        for sub in self._subs:
            if sub.key == key:
                with sub.lock:
                    sub.dropped += count
                    sub.discarded += count
                return
        raise KeyError(f"service {self.name} does not subscribe {key}")

    def pending(self, topic: Topic) -> int:
        """Messages of ``topic`` received and not yet handled (a handler that must see every
        message, map deltas, can still act on the newest only)."""
        key = topic.key(self.bus_config.robot)
        for sub in self._subs:
            if sub.key == key:
                with sub.lock:
                    return len(sub.pending)
        raise KeyError(f"service {self.name} does not subscribe {key}")

    def every(self, period_s: float, fn: Callable[[], None]) -> None:
        """Call ``fn()`` on the spin thread every ``period_s`` (first call one period from now)."""
        if period_s <= 0:
            raise ValueError("period_s must be positive")
        self._timers.append([period_s, time.monotonic() + period_s, fn])

    def queryable(self, key: str, handler: Callable[[bytes, str], tuple[bytes, str]]) -> None:
        """Answer queries on ``key`` from Zenoh's thread (keep handlers quick and thread-safe)."""
        self._queryables.append(self._need_bus().queryable(key, handler))

    def call_on_spin(self, fn: Callable[[], Any], timeout_s: float = 30.0) -> Any:
        """Run ``fn`` on the spin thread and return its result (from a queryable's thread, say).

        Raises what ``fn`` raised, or TimeoutError when the spin thread does not get to it.
        """
        future: concurrent.futures.Future = concurrent.futures.Future()
        self._calls.put((fn, future))
        self._inbox.put(-2)
        try:
            return future.result(timeout=timeout_s)
        finally:
            # A raised exception's traceback holds this frame, which holds the future, which
            # holds the exception: a cycle that keeps the caller's frames alive until the garbage
            # collector runs. A queryable's Zenoh query is one of them, and its asker waits for
            # it to close (an error reply took the whole get timeout).
            del future

    # ---- running ----------------------------------------------------------------------------
    def spin(self, *, duration_s: float | None = None) -> None:
        """Dispatch messages and timers until :meth:`stop` (or ``duration_s`` elapses)."""
        self._need_bus()
        end = None if duration_s is None else time.monotonic() + duration_s
        while not self._stop.is_set():
            now = time.monotonic()
            if end is not None and now >= end:
                break
            wake = end if end is not None else now + 0.5
            for timer in self._timers:
                period_s, due, fn = timer
                if now >= due:
                    timer[1] = max(due + period_s, now)
                    self._call(fn, None)
                wake = min(wake, timer[1])
            try:
                index = self._inbox.get(timeout=max(0.0, wake - time.monotonic()))
            except queue.Empty:
                continue
            if index >= 0:
                self._dispatch(self._subs[index])
            elif index == -2:
                fn, future = self._calls.get()
                if future.set_running_or_notify_cancel():
                    try:
                        future.set_result(fn())
                    except Exception as exc:
                        future.set_exception(exc)
                del fn, future  # only call_on_spin may hold the future (see there)

    def _dispatch(self, sub: _Subscription) -> None:
        with sub.lock:
            if not sub.pending:
                return  # its sample was superseded (keep-latest) and already handled
            sample = sub.pending.popleft()
            sub.pending_bytes -= len(sample.payload)
        if sub.raw:
            self._call(sub.handler, sample, sub)
            return
        try:
            assert sub.topic is not None
            message = codec.decode(
                sample.payload, sub.topic.message, sample.encoding, sub.topic.max_bytes
            )
        except DecodeError as exc:
            refused = exc.reason == DecodeFailure.REFUSED
            if refused:
                sub.refused += 1
            else:
                sub.decode_errors += 1
            self._rl.warning(
                sub.key,
                exc.reason.value,
                f"{'refused' if refused else 'dropped'} a bad payload on {sample.key} "
                f"({len(sample.payload)} B): {exc}",
            )
            return
        self._call(sub.handler, message, sub)

    def _call(self, fn: Callable[..., None], arg: Any, sub: _Subscription | None = None) -> None:
        t0 = time.perf_counter()
        try:
            fn() if sub is None and arg is None else fn(arg)
        except Exception as exc:
            if sub is not None:
                sub.handler_errors += 1
            where = sub.key if sub is not None else getattr(fn, "__name__", "timer")
            self._rl.warning(where, type(exc).__name__, f"handler for {where} failed: {exc!r}")
            self.log.debug("traceback", exc_info=True)
        finally:
            if sub is not None:
                dt = time.perf_counter() - t0
                sub.handled += 1
                sub.handler_time_total_s += dt
                sub.handler_time_max_s = max(sub.handler_time_max_s, dt)

    # ---- stats ------------------------------------------------------------------------------
    def stats(self) -> ServiceStats:
        counters = [s.counters() for s in self._subs]
        counters += [
            TopicCounters(key=p.key, direction=Direction.OUT, messages=p.messages, bytes=p.bytes)
            for p in self._pubs
        ]
        return ServiceStats(
            service=self.name,
            pid=os.getpid(),
            uptime_s=time.monotonic() - self._started,
            topics=tuple(counters),
        )

    def _answer_stats(self, _payload: bytes, parameters: str) -> tuple[bytes, str]:
        stats = self.stats()
        if "format=json" in parameters:
            return stats.model_dump_json().encode(), "application/json"
        return codec.encode(stats), codec.encoding_of(ServiceStats)


def service_main(
    name: str,
    config_cls: type,
    build: Callable[[Any, Service], Any] | None = None,
    argv: list[str] | None = None,
    *,
    run: Callable[[Any, BusConfig], int] | None = None,
    errors: tuple[type[BaseException], ...] = (),
) -> int:
    """The whole life of a service process: config from env and flags, then either the bus, the
    handlers ``build(cfg, svc)`` declares and the spin loop until SIGTERM/SIGINT (status 0), or,
    for a service that owns its loop, ``run(cfg, bus_cfg)`` (its status). A bad config, an
    unreachable router, any :class:`~lrognav.errors.LrognavError` or one of ``errors`` (what
    else the service reports as a setup fault) ends it with one line ``<name>: <error>`` on
    stderr and status 1."""
    import sys

    from lrognav.config import load_config
    from lrognav.errors import LrognavError

    if (build is None) == (run is None):
        raise TypeError("service_main takes one of build and run")
    configure_logging()
    try:
        cfg, bus_cfg = load_config(config_cls, name, sys.argv[1:] if argv is None else argv)
        if run is not None:
            return run(cfg, bus_cfg)
        with Service(name, bus_cfg, cfg) as svc:
            svc.install_signal_handlers()
            build(cfg, svc)
            svc.spin()
        return 0
    except (LrognavError, ValueError, *errors) as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 1


def release_freed_memory() -> None:
    """Hand memory that was freed back to the system (glibc's ``malloc_trim``; no-op elsewhere).

    A service that swaps a large working set (the sim loading another house) otherwise keeps
    the freed pages of the old one in its heap: its resident set then follows the largest house
    it ever loaded, which a soak cannot tell from a leak."""
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def configure_logging(level: str | None = None) -> None:
    """One log format for every process (``LROGNAV_LOG_LEVEL`` overrides the level)."""
    level = (level or os.environ.get("LROGNAV_LOG_LEVEL") or "INFO").upper()
    logging.basicConfig(
        level=level,
        format="%(asctime)s.%(msecs)03d %(levelname).1s %(name)s: %(message)s",
        datefmt="%H:%M:%S",
    )


def fetch_stats(
    bus: Bus, robot: str, service: str = "*", timeout_s: float = 2.0
) -> list[ServiceStats]:
    """Ask the stats queryables of one or all services of a robot."""
    out = []
    selector = stats_pattern(robot) if service == "*" else stats_key(robot, service)
    for _key, payload, encoding, ok in bus.get(selector, timeout_s=timeout_s):
        if ok:
            msg = codec.decode(payload, ServiceStats, encoding)
            assert isinstance(msg, ServiceStats)
            out.append(msg)
    return sorted(out, key=lambda s: s.service)
