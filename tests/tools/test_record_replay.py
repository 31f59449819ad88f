"""Record to MCAP through the recorder process, replay onto the bus, compare byte for byte."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

from mcap.reader import make_reader

from lrognav import codec
from lrognav import messages as m
from lrognav.recording import Recorder, read_recording, summarize
from lrognav.tools.replay import replay
from lrognav.topics import alive_key, alive_pattern, topic
from lrognav.transport.bus import Bus
from tests.bus.helpers import ROOT, child_env, client_config, wait_for
from tests.contract.samples import sample_messages


def test_recorder_service_then_replay_reproduces_the_stream(router, port, tmp_path):
    path = tmp_path / "run.mcap"
    rec = subprocess.Popen(
        [sys.executable, "-m", "services.recorder", "--path", str(path)],
        env=child_env(port),
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    samples = sample_messages()
    sent: list[tuple[str, bytes]] = []
    with Bus(client_config(port)) as bus:
        wait_for(
            lambda: alive_key("robot0", "recorder") in bus.alive(alive_pattern()), what="recorder"
        )
        pubs = {
            t.name: bus.publisher(t)
            for t in (topic("sensor/odom"), topic("cmd/action"), topic("perception/semantic"))
        }
        for p in pubs.values():
            assert p.wait_for_subscribers(5.0)
        msgs = [
            ("sensor/odom", samples["Odometry/v1"]),
            ("cmd/action", samples["ActionCommand/v1"]),
            ("perception/semantic", samples["SemanticFrame/v1"]),
        ]
        for i in range(30):
            name, msg = msgs[i % 3]
            payload = codec.encode(msg.model_copy(update={"seq": i}), pubs[name].codecs)
            pubs[name].put_bytes(payload)
            sent.append((topic(name).key("robot0"), payload))
            time.sleep(0.01)
        time.sleep(0.3)
        rec.send_signal(signal.SIGTERM)
        assert rec.wait(timeout=10) == 0

    recorded = list(read_recording(path))
    assert [(s.key, s.payload) for s in recorded] == sent
    summary = summarize(path)
    assert summary["lrognav/robot0/cmd/action"]["schema"] == "ActionCommand/v1"
    with open(path, "rb") as f:
        reader = make_reader(f)
        channel = next(iter(reader.get_summary().channels.values()))
        assert channel.message_encoding == "msgpack"
        schema = reader.get_summary().schemas[channel.schema_id]
        assert schema.encoding == "jsonschema" and b'"properties"' in schema.data

    # Replay under another robot name at original timing, and check what a subscriber gets.
    got: list[tuple[str, bytes]] = []
    with Bus(client_config(port, robot="replayed")) as bus:
        bus.subscribe_raw("lrognav/replayed/**", lambda raw: got.append((raw.key, raw.payload)))
        result = replay(str(path), client_config(port), robot="replayed", bus=bus)
        wait_for(lambda: len(got) == len(sent), what="replayed samples")
    assert [p for _, p in got] == [p for _, p in sent]
    assert all(k.startswith("lrognav/replayed/") for k, _ in got)
    span = recorded[-1].log_time_ns - recorded[0].log_time_ns
    assert result.duration_s >= 0.8 * span / 1e9  # original timing, not flat out


def test_recording_keeps_undecodable_payloads_and_reading_a_bad_file_fails_clearly(tmp_path):
    path = tmp_path / "x.mcap"
    with Recorder(path) as rec:
        rec.write("lrognav/r/cmd/vel", b"\x00garbage", "application/msgpack;VelocityCommand/v1", 1)
        rec.write("lrognav/r/other", b"text", "text/plain", 2)
    assert [s.payload for s in read_recording(path)] == [b"\x00garbage", b"text"]
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    try:
        list(read_recording(bad))
    except ValueError as exc:
        assert "not a readable MCAP" in str(exc)
    else:
        raise AssertionError("a corrupt recording must not read as empty")


def test_replay_fast_flag(router, port, tmp_path):
    path = tmp_path / "slow.mcap"
    payload = codec.encode(m.VelocityCommand(linear_mps=0.0, angular_radps=0.0))
    with Recorder(path) as rec:
        for i in range(5):
            rec.write(
                "lrognav/robot0/cmd/vel",
                payload,
                codec.encoding_of(m.VelocityCommand),
                i * 500_000_000,
            )
    got = []
    with Bus(client_config(port)) as bus:
        bus.subscribe_raw("lrognav/robot0/cmd/vel", lambda raw: got.append(raw))
        t0 = time.monotonic()
        replay(str(path), client_config(port), fast=True, bus=bus)
        wait_for(lambda: len(got) == 5, what="fast replay")
        assert time.monotonic() - t0 < 1.5  # the recording spans 2 s
