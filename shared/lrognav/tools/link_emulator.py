"""A link emulator: an asyncio TCP relay that makes a loopback or veth hop behave like Wi-Fi.

Consumes a listen address, a target address and a :class:`LinkProfile`; produces a relay that
forwards every accepted connection to the target, each direction with its own one-way delay
(plus uniform jitter, FIFO: TCP never reorders), a bandwidth limit (a byte takes
``8 / rate_bps`` seconds to leave, so a burst queues behind the ones before it) and, on command,
a stall (nothing moves either way for ``s`` seconds; the sockets stay open, so Zenoh's lease
rides it out) or a cut (every connection aborted, and new ones refused for ``down_s``). It exists
because this kernel has no ``netem`` qdisc.

Commands come on stdin, one per line, so a driver can time them to an episode: ``stall 3``,
``cut 1`` (down for 1 s), ``quit``. Each is answered on stdout with a JSON line carrying
``time.time_ns()`` of when it took effect (the same clock every process on this host reads).

    python -m lrognav.tools.link_emulator --listen 127.0.0.1:17447 --target 10.77.0.1:7447 \\
        --profile wifi
"""

from __future__ import annotations

import argparse
import asyncio
import json
import random
import sys
import time
from dataclasses import dataclass, field

CHUNK_BYTES = 16 * 1024
QUEUE_CHUNKS = 64  # about 1 MB in flight per direction before the sender feels backpressure


@dataclass(frozen=True)
class LinkProfile:
    """One-way delay (s) +/- uniform jitter (s), rate (bit/s, None = unlimited) and the outage
    schedule a driver plays: ``stalls`` as (start, duration) and ``cuts`` as (start, down
    time), seconds from the start of the measured run."""

    name: str
    delay_s: float = 0.0
    jitter_s: float = 0.0
    rate_bps: float | None = None
    stalls: tuple[tuple[float, float], ...] = field(default_factory=tuple)
    cuts: tuple[tuple[float, float], ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if self.delay_s < 0 or self.jitter_s < 0 or self.jitter_s > self.delay_s:
            raise ValueError("need 0 <= jitter_s <= delay_s")
        if self.rate_bps is not None and self.rate_bps <= 0:
            raise ValueError("rate_bps must be positive (or None for unlimited)")


PROFILES: dict[str, LinkProfile] = {
    "direct": LinkProfile("direct"),
    "wifi": LinkProfile("wifi", delay_s=0.020, jitter_s=0.010, rate_bps=20e6),
    "bad": LinkProfile(
        "bad", delay_s=0.100, rate_bps=5e6, stalls=((8.0, 3.0),), cuts=((20.0, 1.0),)
    ),
}


class LinkEmulator:
    """The relay; ``await start()``, then ``stall()`` / ``cut()`` as the schedule says."""

    def __init__(
        self, listen: tuple[str, int], target: tuple[str, int], profile: LinkProfile, seed=0
    ) -> None:
        self.listen = listen
        self.target = target
        self.profile = profile
        self._rng = random.Random(seed)
        self._writers: set[asyncio.StreamWriter] = set()
        self._resume = asyncio.Event()
        self._resume.set()
        self._down_until = 0.0
        self._server: asyncio.base_events.Server | None = None
        self.connections = 0
        self.bytes = 0

    async def start(self) -> None:
        self._server = await asyncio.start_server(self._accept, *self.listen)

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
        self.cut(0.0)

    def stall(self, duration_s: float) -> None:
        """Hold every byte in both directions for ``duration_s`` (sockets stay open)."""
        self._resume.clear()
        asyncio.get_running_loop().call_later(duration_s, self._resume.set)

    def cut(self, down_s: float) -> None:
        """Abort every connection now; refuse new ones for ``down_s``."""
        self._down_until = time.monotonic() + down_s
        for w in list(self._writers):
            w.transport.abort()
        self._writers.clear()

    async def _accept(self, client_r: asyncio.StreamReader, client_w: asyncio.StreamWriter):
        if time.monotonic() < self._down_until:
            client_w.transport.abort()
            return
        try:
            server_r, server_w = await asyncio.open_connection(*self.target)
        except OSError:
            client_w.transport.abort()
            return
        self.connections += 1
        self._writers |= {client_w, server_w}
        pipes = [
            asyncio.create_task(self._pipe(client_r, server_w)),
            asyncio.create_task(self._pipe(server_r, client_w)),
        ]
        try:
            await asyncio.wait(pipes, return_when=asyncio.FIRST_COMPLETED)
        except asyncio.CancelledError:
            pass  # the relay is shutting down
        finally:
            for t in pipes:
                t.cancel()
            for w in (client_w, server_w):
                self._writers.discard(w)
                w.transport.abort()

    async def _pipe(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        queue: asyncio.Queue[tuple[float, bytes] | None] = asyncio.Queue(QUEUE_CHUNKS)
        sender = asyncio.create_task(self._send(queue, writer))
        p = self.profile
        wire_free = 0.0  # when the emulated wire has sent everything queued so far
        last_release = 0.0
        try:
            while True:
                data = await reader.read(CHUNK_BYTES)
                if not data:
                    break
                now = time.monotonic()
                if p.rate_bps is not None:
                    wire_free = max(now, wire_free) + len(data) * 8 / p.rate_bps
                else:
                    wire_free = now
                jitter = self._rng.uniform(-p.jitter_s, p.jitter_s) if p.jitter_s else 0.0
                last_release = max(last_release, wire_free + p.delay_s + jitter)
                await queue.put((last_release, data))
        finally:
            await queue.put(None)
            await sender

    async def _send(self, queue: asyncio.Queue, writer: asyncio.StreamWriter) -> None:
        while (item := await queue.get()) is not None:
            release, data = item
            if (wait := release - time.monotonic()) > 0:
                await asyncio.sleep(wait)
            await self._resume.wait()
            try:
                writer.write(data)
                await writer.drain()
            except (ConnectionError, OSError):
                return
            self.bytes += len(data)


def _addr(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise argparse.ArgumentTypeError(f"{text!r}: expected HOST:PORT")
    return host, int(port)


def _say(event: str, **fields) -> None:
    print(json.dumps({"event": event, "time_ns": time.time_ns(), **fields}), flush=True)


async def _serve(args: argparse.Namespace) -> None:
    profile = PROFILES[args.profile]
    emu = LinkEmulator(args.listen, args.target, profile, seed=args.seed)
    await emu.start()
    _say("listening", profile=profile.name)
    loop = asyncio.get_running_loop()
    reader = asyncio.StreamReader()
    await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), sys.stdin)
    while line := (await reader.readline()).decode().strip():
        cmd, _, arg = line.partition(" ")
        try:
            value = float(arg) if arg else 0.0
        except ValueError:
            _say("error", line=line)
            continue
        if cmd == "stall":
            emu.stall(value)
            _say("stall", duration_s=value)
        elif cmd == "cut":
            emu.cut(value)
            _say("cut", down_s=value)
        elif cmd == "quit":
            break
        else:
            _say("error", line=line)
    await emu.close()
    _say("closed", connections=emu.connections, bytes=emu.bytes)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="link_emulator", description=__doc__.split("\n\n")[0])
    p.add_argument("--listen", type=_addr, required=True, metavar="HOST:PORT")
    p.add_argument("--target", type=_addr, required=True, metavar="HOST:PORT")
    p.add_argument("--profile", choices=sorted(PROFILES), default="wifi")
    p.add_argument("--seed", type=int, default=0, help="jitter seed")
    args = p.parse_args(argv)
    asyncio.run(_serve(args))
    return 0


if __name__ == "__main__":
    sys.exit(main())
