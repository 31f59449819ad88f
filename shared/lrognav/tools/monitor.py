"""Live health table of the bus: per key rate, size, latency, staleness; which services are alive.

Consumes every sample under a key expression (default ``lrognav/**``) and the liveliness tokens
``lrognav/*/alive/*``; produces a text table, redrawn in place on a terminal or printed every
``--every`` seconds into a log. Latency is arrival time minus the message's ``stamp_ns``, for
topics whose stamp is a capture time, and not for a resent sample (same ``seq`` and stamp as
the one before: the sim resends an unanswered frame with its capture stamp). Staleness compares
the time since the last sample with the topic's expected rate (``lrognav.topics``). While
``cmd/action`` flows (discrete control, lock-step evaluation) the per-frame topics run at the
stack's pace: their rate is shown, health ``paced``, never ``slow``. Payloads that do not decode
(or exceed their topic's byte cap) are counted per key, never fatal. ``transport dropped``:
samples our publishers sent that never arrived here (gaps in their sequence numbers, see
:mod:`lrognav.transport.sequence`): Zenoh's congestion drops on droppable topics.
"""

from __future__ import annotations

import argparse
import collections
import statistics
import sys
import threading
import time
from dataclasses import dataclass, field

from lrognav import codec
from lrognav.codec import DecodeError
from lrognav.config import BusConfig, add_bus_arguments, bus_from_args
from lrognav.topics import alive_pattern, parse_key
from lrognav.transport.bus import Bus, RawSample
from lrognav.transport.sequence import GapCounter

WINDOW_S = 5.0


class Health:
    OK = "ok"
    SLOW = "slow"
    PACED = "paced"  # per-frame topic under discrete control: the rate is the stack's pace
    STALE = "STALE"
    EVENT = "event"
    BAD = "BAD"


@dataclass
class KeyStats:
    key: str
    schema: str = "?"
    expected_hz: float | None = None
    stale_after_s: float | None = None
    per_frame: bool = False
    capture_stamp: bool = True
    last_frame: tuple[int, int] | None = None  # (seq, stamp_ns) of the last sample
    total: int = 0
    decode_errors: int = 0
    gaps: GapCounter = field(default_factory=GapCounter)
    last_arrival_s: float = 0.0
    window: collections.deque = field(default_factory=collections.deque)  # (t_s, size, latency_ms)

    def add(self, t_s: float, size: int, latency_ms: float | None) -> None:
        self.total += 1
        self.last_arrival_s = t_s
        self.window.append((t_s, size, latency_ms))

    def trim(self, now_s: float) -> None:
        while self.window and self.window[0][0] < now_s - WINDOW_S:
            self.window.popleft()

    def rate_hz(self, now_s: float, started_s: float) -> float:
        span = min(WINDOW_S, max(now_s - started_s, 1e-3))
        return len(self.window) / span

    def health(self, now_s: float, started_s: float, paced: bool = False) -> str:
        if self.decode_errors and self.total == self.decode_errors:
            return Health.BAD
        if self.expected_hz is None:
            return Health.EVENT
        age = now_s - self.last_arrival_s
        if self.stale_after_s is not None and age > self.stale_after_s:
            return Health.STALE
        if paced and self.per_frame:
            return Health.PACED
        if now_s - started_s >= 2.0 and self.rate_hz(now_s, started_s) < 0.5 * self.expected_hz:
            return Health.SLOW
        return Health.OK


class MonitorState:
    """Thread-safe accumulation of samples and liveliness changes; renders the table."""

    def __init__(self) -> None:
        self.keys: dict[str, KeyStats] = {}
        self.alive: set[str] = set()
        self.started_s = time.monotonic()
        self.last_action_s: dict[str, float] = {}  # robot -> when its last cmd/action came
        self._lock = threading.Lock()

    def on_sample(self, raw: RawSample) -> None:
        now_s = time.monotonic()
        parsed = parse_key(raw.key)
        expected = parsed.topic.message if parsed and parsed.topic else None
        topic = parsed.topic if parsed else None
        msg = None
        schema = codec.schema_of_encoding(raw.encoding) or "?"
        try:
            cap = topic.max_bytes if topic is not None else None
            msg = codec.decode(raw.payload, expected, raw.encoding, cap)
            schema = msg.schema_id()
        except DecodeError:
            pass
        with self._lock:
            ks = self.keys.get(raw.key)
            if ks is None:
                ks = KeyStats(
                    key=raw.key,
                    expected_hz=topic.rate_hz if topic else None,
                    stale_after_s=topic.stale_after_s if topic else None,
                    per_frame=topic.per_frame if topic else False,
                    capture_stamp=topic.capture_stamp if topic else True,
                )
                self.keys[raw.key] = ks
            ks.schema = schema
            ks.gaps.observe(raw.attachment)
            latency_ms = None
            if msg is None:
                ks.decode_errors += 1
            else:
                frame = (msg.seq, msg.stamp_ns)
                if ks.capture_stamp and frame != ks.last_frame:
                    latency_ms = (raw.arrival_ns - msg.stamp_ns) / 1e6
                ks.last_frame = frame
                if topic is not None and topic.name == "cmd/action" and parsed is not None:
                    self.last_action_s[parsed.robot] = now_s
            ks.add(now_s, len(raw.payload), latency_ms)

    def _paced(self, key: str, now_s: float) -> bool:
        parsed = parse_key(key)
        last = self.last_action_s.get(parsed.robot) if parsed else None
        return last is not None and now_s - last <= WINDOW_S

    def on_liveliness(self, key: str, alive: bool) -> None:
        parsed = parse_key(key)
        name = f"{parsed.robot}/{parsed.name.split('/', 1)[-1]}" if parsed else key
        with self._lock:
            (self.alive.add if alive else self.alive.discard)(name)

    def render(self, now_s: float | None = None) -> str:
        now_s = time.monotonic() if now_s is None else now_s
        with self._lock:
            rows = []
            for key in sorted(self.keys):
                ks = self.keys[key]
                ks.trim(now_s)
                sizes = [w[1] for w in ks.window]
                lats = [w[2] for w in ks.window if w[2] is not None]
                rate = ks.rate_hz(now_s, self.started_s)
                expected = "-" if ks.expected_hz is None else f"{ks.expected_hz:g}"
                rows.append(
                    (
                        key,
                        ks.schema,
                        f"{rate:.1f}/{expected}",
                        _fmt_bytes(statistics.fmean(sizes)) if sizes else "-",
                        f"{statistics.median(lats):.1f}" if lats else "-",
                        f"{max(lats):.1f}" if lats else "-",
                        f"{now_s - ks.last_arrival_s:.1f}",
                        str(ks.total),
                        str(ks.gaps.dropped),
                        str(ks.decode_errors),
                        ks.health(now_s, self.started_s, self._paced(key, now_s)),
                    )
                )
            alive = sorted(self.alive)
        header = (
            "key",
            "schema",
            "Hz/expected",
            "size",
            "lat ms",
            "max ms",
            "age s",
            "msgs",
            "transport dropped",
            "bad",
            "health",
        )
        table = _format_table(header, rows) if rows else "(no samples yet)"
        alive_line = "alive: " + (", ".join(alive) if alive else "(no services)")
        return f"{table}\n{alive_line}"


def _fmt_bytes(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n:.1f} GB"


def _format_table(header: tuple[str, ...], rows: list[tuple[str, ...]]) -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True))]
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    return "\n".join(lines)


def run_monitor(
    bus_cfg: BusConfig,
    *,
    key_expr: str = "lrognav/**",
    refresh_s: float = 1.0,
    once_s: float | None = None,
    every_s: float | None = None,
    out=None,
) -> int:
    """Show the table until interrupted; ``once_s`` collects that long, prints once, returns."""
    out = out or sys.stdout
    state = MonitorState()
    interactive = out.isatty() and once_s is None and every_s is None
    with Bus(bus_cfg) as bus:
        bus.subscribe_raw(key_expr, state.on_sample)
        bus.watch_liveliness(alive_pattern("*"), state.on_liveliness)
        try:
            if once_s is not None:
                time.sleep(once_s)
                print(state.render(), file=out, flush=True)
                return 0
            period = every_s or refresh_s
            while True:
                time.sleep(period)
                text = state.render()
                if interactive:
                    out.write(
                        "\x1b[H\x1b[2J"
                        + f"lrognav monitor  {key_expr}  (Ctrl-C to quit)\n\n"
                        + text
                        + "\n"
                    )
                else:
                    out.write(f"--- {time.strftime('%H:%M:%S')} ---\n{text}\n")
                out.flush()
        except KeyboardInterrupt:
            return 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--key-expr", default="lrognav/**", help="keys to watch (default lrognav/**)"
    )
    parser.add_argument("--refresh-s", type=float, default=1.0, help="redraw period on a terminal")
    parser.add_argument(
        "--once", type=float, metavar="S", help="watch S seconds, print one table, exit"
    )
    parser.add_argument(
        "--every", type=float, metavar="S", help="print a table every S seconds (logs)"
    )
    add_bus_arguments(parser)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="lrognav monitor", description=__doc__)
    add_arguments(parser)
    args = parser.parse_args(argv)
    return run_monitor(
        bus_from_args(args),
        key_expr=args.key_expr,
        refresh_s=args.refresh_s,
        once_s=args.once,
        every_s=args.every,
    )


if __name__ == "__main__":
    sys.exit(main())
