"""Record to MCAP through the recorder process, replay onto the bus, compare byte for byte."""

from __future__ import annotations

import json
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


def _jsonable(value):
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_jsonable(v) for v in value]
    if isinstance(value, bytes):
        return value.decode("latin-1")
    return value


def test_mcap_schemas_describe_the_payloads_on_the_wire(tmp_path):
    """Every channel's JSON Schema accepts its recorded payloads decoded as plain msgpack (what
    a Foxglove-style tool sees: ``_schema``, arrays as ``__nd__`` maps), and refuses a payload of
    another type."""
    import jsonschema
    import msgpack

    from lrognav.topics import TOPICS

    path = tmp_path / "all.mcap"
    samples = sample_messages()
    with Recorder(path) as rec:
        for t in TOPICS:
            msg = samples[t.message.schema_id()]
            payload = codec.encode(msg, t.codecs)
            rec.write(t.key("r"), payload, codec.encoding_of(t.message), 1)
    checked = 0
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, _channel, message in reader.iter_messages():
            doc = json.loads(schema.data)
            wire = _jsonable(msgpack.unpackb(message.data, raw=False))
            jsonschema.validate(wire, doc)
            other = {**wire, "_schema": "SomethingElse/v9"}
            try:
                jsonschema.validate(other, doc)
            except jsonschema.ValidationError:
                checked += 1
            else:
                raise AssertionError(f"{schema.name}: a foreign _schema passed")
    assert checked == len(TOPICS)


def test_a_killed_recorder_leaves_what_it_had_flushed(router, port, tmp_path):
    path = tmp_path / "killed.mcap"
    rec = subprocess.Popen(
        [sys.executable, "-m", "services.recorder", "--path", str(path), "--flush-every-s", "0.2"],
        env=child_env(port),
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        with Bus(client_config(port)) as bus:
            wait_for(
                lambda: alive_key("robot0", "recorder") in bus.alive(alive_pattern()),
                what="recorder",
            )
            pub = bus.publisher(topic("cmd/vel"))
            assert pub.wait_for_subscribers(5.0)
            for i in range(20):
                pub.put(m.VelocityCommand(seq=i, linear_mps=0.1, angular_radps=0.0))
            time.sleep(1.0)  # several flush periods
            rec.send_signal(signal.SIGKILL)
            rec.wait(timeout=10)
    finally:
        if rec.poll() is None:
            rec.kill()
    seqs = [codec.decode(s.payload).seq for s in read_recording(path)]
    assert seqs == list(range(20))


def test_recording_to_an_unwritable_place_is_one_clear_line(tmp_path):
    # (as root, permission bits stop nothing: these fail for everyone)
    (tmp_path / "a_file").write_text("x")
    for target in (tmp_path / "a_file" / "x.mcap", tmp_path, "/proc/lrognav-test.mcap"):
        res = subprocess.run(
            [sys.executable, "-m", "lrognav.cli", "record", str(target), "--duration", "1"],
            env=child_env(1),  # never reaches the bus
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert res.returncode != 0
        assert "Traceback" not in res.stderr, res.stderr
        assert "cannot record to" in res.stderr
