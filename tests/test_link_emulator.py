"""The link emulator delays, throttles, stalls and cuts real TCP connections as its profile says."""

from __future__ import annotations

import asyncio
import time

import pytest

from lrognav.tools.link_emulator import PROFILES, LinkEmulator, LinkProfile


async def _echo_server():
    async def echo(r, w):
        while data := await r.read(65536):
            w.write(data)
            await w.drain()
        w.close()

    server = await asyncio.start_server(echo, "127.0.0.1", 0)
    return server, server.sockets[0].getsockname()[1]


async def _with_relay(profile: LinkProfile, body):
    server, port = await _echo_server()
    emu = LinkEmulator(("127.0.0.1", 0), ("127.0.0.1", port), profile)
    await emu.start()
    relay_port = emu._server.sockets[0].getsockname()[1]
    try:
        return await body(emu, relay_port)
    finally:
        await emu.close()
        server.close()


async def _roundtrip(r, w, payload: bytes) -> float:
    t = time.monotonic()
    w.write(payload)
    await w.drain()
    got = b""
    while len(got) < len(payload):
        chunk = await r.read(65536)
        assert chunk, "connection closed"
        got += chunk
    assert got == payload
    return time.monotonic() - t


def test_delay_and_bandwidth():
    async def body(emu, port):
        r, w = await asyncio.open_connection("127.0.0.1", port)
        rtt = min([await _roundtrip(r, w, b"x") for _ in range(5)])
        big = await _roundtrip(r, w, b"y" * 125_000)  # 1 Mbit at 4 Mbit/s, echoed as it comes
        w.close()
        return rtt, big

    rtt, big = asyncio.run(_with_relay(LinkProfile("t", delay_s=0.05, rate_bps=4e6), body))
    assert 0.095 <= rtt <= 0.25  # two one-way delays of 50 ms
    assert 0.33 <= big <= 1.5  # 0.25 s on the wire (both ways overlap) plus two delays


def test_stall_holds_and_cut_aborts():
    async def body(emu, port):
        r, w = await asyncio.open_connection("127.0.0.1", port)
        emu.stall(0.6)
        held = await _roundtrip(r, w, b"z")
        emu.cut(0.5)
        with pytest.raises((ConnectionError, AssertionError, asyncio.IncompleteReadError)):
            await _roundtrip(r, w, b"after cut")
        r2, w2 = await asyncio.open_connection("127.0.0.1", port)  # refused while down
        assert await r2.read(10) == b""
        await asyncio.sleep(0.6)
        r3, w3 = await asyncio.open_connection("127.0.0.1", port)  # back up
        again = await _roundtrip(r3, w3, b"back")
        w3.close()
        return held, again

    held, again = asyncio.run(_with_relay(PROFILES["direct"], body))
    assert held >= 0.55 and again < 0.5


def test_profiles_are_what_the_issue_asks():
    wifi, bad = PROFILES["wifi"], PROFILES["bad"]
    assert (wifi.delay_s, wifi.jitter_s, wifi.rate_bps) == (0.020, 0.010, 20e6)
    assert (bad.delay_s, bad.rate_bps) == (0.100, 5e6)
    assert [d for _, d in bad.stalls] == [3.0] and len(bad.cuts) == 1
    with pytest.raises(ValueError):
        LinkProfile("x", delay_s=0.01, jitter_s=0.02)
