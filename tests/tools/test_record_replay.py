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
from lrognav.recording import (
    ReadReport,
    Recorder,
    json_to_payload,
    payload_to_json,
    read_recording,
    summarize,
)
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
    report = ReadReport()
    summary = summarize(path, report)
    assert summary["lrognav/robot0/cmd/action"]["schema"] == "ActionCommand/v1"
    # SIGTERM finished the file: its summary says what the recorder wrote and dropped.
    assert not report.cut_short and report.recorder["messages"] == "30"
    assert report.lost == 0 and report.recorder["dropped"] == "0"
    with open(path, "rb") as f:
        reader = make_reader(f)  # the standard indexed reader
        assert reader.get_summary().statistics.message_count == 30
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
    report = ReadReport()
    seqs = [codec.decode(s.payload).seq for s in read_recording(path, report=report)]
    assert seqs == list(range(20))
    assert report.cut_short and report.messages == 20
    with open(path, "rb") as f:  # what a killed writer leaves: no summary for indexed readers
        try:
            make_reader(f).get_summary()
        except Exception:
            pass
        else:
            raise AssertionError("a killed recording read as finished")
    # Both CLI ways in say how much was recovered of a file cut short.
    for extra in (["--list"], ["--fast"]):
        res = subprocess.run(
            [sys.executable, "-m", "lrognav.cli", "replay", str(path), *extra],
            env=child_env(port),
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert res.returncode == 0, res.stderr
        assert "recovered 20 messages of a file cut short" in res.stderr, res.stderr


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


def _no_constant(name: str) -> None:
    raise AssertionError(f"{name} in JSON")


def test_the_json_form_turns_back_into_the_exact_payload_or_is_refused():
    import msgpack
    import numpy as np

    from lrognav.topics import TOPICS

    samples = sample_messages()
    for t in TOPICS:
        payload = codec.encode(samples[t.message.schema_id()], t.codecs)
        data = payload_to_json(payload, t.message.schema_id())
        assert data is not None, t.name
        json.loads(data, parse_constant=_no_constant)  # strict JSON: no NaN, no Infinity
        assert json_to_payload(data) == payload, t.name
    odom = samples["Odometry/v1"]
    assert payload_to_json(codec.encode(odom), "VelocityCommand/v1") is None  # another schema
    nan = codec.encode(odom.model_copy(update={"linear_mps": float("nan")}))
    assert payload_to_json(nan) is None  # JSON has no NaN
    single = msgpack.packb({"_schema": "Odometry/v1", "x": np.float32(0.5).item()})
    assert payload_to_json(single) is not None  # a float64, as our encoder writes it
    float32 = b"\x82\xa7_schema\xabOdometry/v1\xa1x\xca\x3f\x00\x00\x00"
    assert msgpack.unpackb(float32)["x"] == 0.5
    assert payload_to_json(float32) is None  # float32: JSON would come back as float64
    assert payload_to_json(b"\xc1 not msgpack") is None
    assert payload_to_json(msgpack.packb({"_schema": "X/v1", "b": b"\x00"})) is None  # bin


def _validate_json_recording(path) -> dict[str, int]:
    """Every channel json with a jsonschema schema, every message valid under it (as Foxglove
    reads the file); returns messages per schema name."""
    import jsonschema

    counts: dict[str, int] = {}
    validators: dict[int, jsonschema.protocols.Validator] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.channels
        for channel in summary.channels.values():
            assert channel.message_encoding == "json", channel.topic
            assert channel.schema_id != 0, channel.topic
            schema = summary.schemas[channel.schema_id]
            assert schema.encoding == "jsonschema", channel.topic
            doc = json.loads(schema.data)
            assert doc["type"] == "object", schema.name  # what Foxglove requires of a root
            jsonschema.validators.validator_for(doc).check_schema(doc)
            validators[channel.schema_id] = jsonschema.validators.validator_for(doc)(doc)
        for schema, _channel, message in reader.iter_messages():
            validators[schema.id].validate(json.loads(message.data))
            counts[schema.name] = counts.get(schema.name, 0) + 1
    return counts


def test_a_json_recording_validates_and_reads_back_byte_for_byte(tmp_path):
    from lrognav.topics import TOPICS

    path = tmp_path / "all.mcap"
    samples = sample_messages()
    written = []
    with Recorder(path, encoding="json") as rec:
        for i, t in enumerate(TOPICS):
            payload = codec.encode(samples[t.message.schema_id()], t.codecs)
            written.append((t.key("r"), payload, codec.encoding_of(t.message), i))
        odom = samples["Odometry/v1"].model_copy(update={"linear_mps": float("inf")})
        written += [
            ("lrognav/r/cmd/vel", b"\x00garbage", codec.encoding_of(m.VelocityCommand), 90),
            ("lrognav/r/other", b"text", "text/plain", 91),
            ("lrognav/r/sensor/odom", codec.encode(odom), codec.encoding_of(m.Odometry), 92),
        ]
        for key, payload, encoding, t_ns in written:
            rec.write(key, payload, encoding, t_ns)
    counts = _validate_json_recording(path)
    assert counts.pop("RawPayload") == 3  # garbage, text, infinity: byte for byte, base64
    assert sum(counts.values()) == len(TOPICS)
    back = [(s.key, s.payload, s.encoding, s.log_time_ns) for s in read_recording(path)]
    assert back == written


def test_the_recorder_queue_is_bounded_in_bytes_and_its_drops_are_counted(router, port, tmp_path):
    """A burst of 2 MB frames faster than the recorder writes them (json: base64, checked):
    at most ``queue_bytes`` wait, and every frame is in the file or counted, in the recorder's
    stats and in the file's summary (dropped from the queue, or left in it at the stop)."""
    import numpy as np

    from lrognav.transport.service import fetch_stats

    path = tmp_path / "burst.mcap"
    rec = subprocess.Popen(
        [sys.executable, "-m", "services.recorder", "--path", str(path), "--encoding", "json"]
        + ["--queue-bytes", "3000000"],
        env=child_env(port),
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    rng = np.random.default_rng(0)
    frame = sample_messages()["RgbdFrame/v1"].model_copy(
        update={
            "rgb": rng.integers(0, 256, (480, 640, 3), dtype=np.uint8),
            "depth_m": rng.uniform(0.5, 5.0, (480, 640)).astype(np.float32),
        }
    )
    n = 40
    try:
        with Bus(client_config(port)) as bus:
            wait_for(
                lambda: alive_key("robot0", "recorder") in bus.alive(alive_pattern()),
                timeout_s=30,
                what="recorder",
            )
            pub = bus.raw_publisher(
                topic("sensor/rgbd").key("robot0"), codec.encoding_of(m.RgbdFrame), large=True
            )
            assert pub.wait_for_subscribers(5.0)
            for i in range(n):
                pub.put_bytes(codec.encode(frame.model_copy(update={"seq": i})))
            stats: list = []

            def received_all() -> bool:
                stats[:] = fetch_stats(bus, "robot0", "recorder")
                return bool(stats) and stats[0].topics[0].messages == n

            wait_for(received_all, timeout_s=30, what="the recorder to receive the burst")
            dropped = stats[0].topics[0].dropped
            assert 0 < dropped < n
            time.sleep(1.0)  # what still waits is written or counted at the stop
            rec.send_signal(signal.SIGTERM)
            assert rec.wait(timeout=30) == 0
    finally:
        if rec.poll() is None:
            rec.kill()
    report = ReadReport()
    seqs = [codec.decode(s.payload).seq for s in read_recording(path, report=report)]
    assert not report.cut_short
    assert int(report.recorder["dropped"]) == dropped  # the queue's, as in its stats
    assert len(seqs) + report.lost == n  # lost: the queue's drops + the unwritten
    assert seqs == sorted(set(seqs)) and seqs[-1] == n - 1  # the oldest go, the newest stays
