"""The topic table's rates, measured, and recordings Foxglove reads, on short real runs.

Two runs under the launcher, each recorded by the recorder service with ``--encoding json``: the
free-running sim, and the robot profile's sources (the Kobuki bridge on a virtual Kobuki and the
camera service rendering where its odometry says). The recording is read with the mcap package's
indexed reader: every channel is json under a jsonschema schema and every message validates
(tests/tools/test_record_replay.py's check). Then each topic's rate, from the recording's arrival
times over a steady window, is held against topics.py: every healthy publisher keeps at least the
table's rate, and none is far above what the table says it sends.
"""

from __future__ import annotations

import io
import threading
import time
from pathlib import Path

from lrognav import codec
from lrognav.config import BusConfig
from lrognav.recording import ReadReport, read_recording
from lrognav.tools.demo import _wait_alive
from lrognav.tools.launcher import Launcher, child_spec
from lrognav.topics import topic
from lrognav.transport.bus import Bus
from tests.bus.helpers import endpoint, wait_for
from tests.tools.test_record_replay import _validate_json_recording

WINDOW_S = 5.0
# The Kobuki streams one feedback packet every 20 ms (shared/specs/kobuki_ros.md, A: "Sensor
# Data Rate: 50Hz"), and the bridge publishes odometry for each, as kobuki_ros does.
KOBUKI_FEEDBACK_HZ = 50.0


def _record_run(port: int, path: Path, names: tuple[str, ...], env: dict[str, str]) -> str:
    """Run ``names`` and a json recorder until WINDOW_S + 2 s after the first frame; returns
    the launcher's output."""
    specs = []
    for name in (*names, "recorder"):
        spec = child_spec(name)
        spec.env.update(env, LROGNAV_RECORDER_PATH=str(path), LROGNAV_RECORDER_ENCODING="json")
        specs.append(spec)
    out = io.StringIO()
    launcher = Launcher(specs, listen=(endpoint(port),), robot="robot0", out=out)
    thread = threading.Thread(target=launcher.run, daemon=True)
    thread.start()
    try:
        with Bus(BusConfig(connect=(endpoint(port),), connect_timeout_s=30)) as bus:
            _wait_alive(bus, "robot0", (*names, "recorder"), 120)
            frames: list[int] = []
            bus.subscribe(topic("sensor/rgbd"), lambda f, _raw: frames.append(f.seq))
            wait_for(lambda: frames, timeout_s=120, what="the first frame")
            time.sleep(WINDOW_S + 2.0)
    finally:
        launcher.stop()
        thread.join(60)
    return out.getvalue()


def _rates(path: Path) -> dict[str, float]:
    """Per topic name, samples per second over WINDOW_S, from 1 s after the first frame."""
    report = ReadReport()
    samples = list(read_recording(path, report=report))
    assert not report.cut_short, report  # the launcher's SIGTERM finished the file
    for s in samples:  # what replay publishes: the payloads the bus carried, valid
        codec.decode(s.payload, None, s.encoding)
    rgbd = topic("sensor/rgbd").key("robot0")
    t0 = min(s.log_time_ns for s in samples if s.key == rgbd) + 1_000_000_000
    t1 = t0 + int(WINDOW_S * 1e9)
    assert max(s.log_time_ns for s in samples) >= t1, "the run ended before the window did"
    counts: dict[str, int] = {}
    for s in samples:
        if t0 <= s.log_time_ns < t1:
            name = s.key.removeprefix("lrognav/robot0/")
            counts[name] = counts.get(name, 0) + 1
    return {name: n / WINDOW_S for name, n in counts.items()}


def _check_table(rates: dict[str, float], sent_hz: dict[str, float]) -> None:
    """Each measured rate: at least the table's (the monitor flags below half of it as slow,
    so a loaded machine gets that margin), at most 30 % above what the source sends."""
    for name, expected_hz in sent_hz.items():
        table_hz = topic(name).rate_hz
        assert table_hz is not None, name
        measured = rates.get(name, 0.0)
        assert measured >= 0.5 * table_hz, f"{name}: {measured:.1f} Hz, table {table_hz:g}"
        assert measured <= 1.3 * expected_hz, f"{name}: {measured:.1f} Hz, sent {expected_hz:g}"
        assert expected_hz >= table_hz, f"{name}: the table promises more than is sent"


def test_free_running_sim_rates_and_its_json_recording(port, tmp_path):
    path = tmp_path / "sim.mcap"
    env = {
        "LROGNAV_SIM_LOCKSTEP": "false",
        "LROGNAV_SIM_WIDTH": "160",
        "LROGNAV_SIM_HEIGHT": "120",
        "LROGNAV_LOG_LEVEL": "WARNING",
    }
    _record_run(port, path, ("sim",), env)
    counts = _validate_json_recording(path)
    assert counts.get("RawPayload", 0) == 0, counts  # real traffic has an exact JSON form
    assert {"RgbdFrame/v1", "Odometry/v1", "EpisodeStatus/v1"} <= set(counts), counts
    rates = _rates(path)
    print("free-running sim, Hz:", {k: round(v, 1) for k, v in sorted(rates.items())})
    sim_hz = 10.0  # SimConfig.rate_hz: one frame, odometry and label image per step
    _check_table(
        rates,
        {"sensor/rgbd": sim_hz, "sensor/odom": sim_hz, "sim/semantic": sim_hz, "episode/status": 1},
    )


def test_robot_profile_rates_and_its_json_recording(port, tmp_path):
    path = tmp_path / "robot.mcap"
    env = {
        "LROGNAV_KOBUKI_DEVICE": "virtual",
        "LROGNAV_CAMERA_SOURCE": "virtual",
        "LROGNAV_CAMERA_WIDTH": "160",
        "LROGNAV_CAMERA_HEIGHT": "120",
        "LROGNAV_LOG_LEVEL": "WARNING",
    }
    _record_run(port, path, ("kobuki", "camera"), env)
    counts = _validate_json_recording(path)
    assert counts.get("RawPayload", 0) == 0, counts
    assert {"RgbdFrame/v1", "Odometry/v1", "BaseState/v1", "EpisodeStatus/v1"} <= set(counts)
    rates = _rates(path)
    print("robot profile, Hz:", {k: round(v, 1) for k, v in sorted(rates.items())})
    _check_table(
        rates,
        {
            "sensor/odom": KOBUKI_FEEDBACK_HZ,
            "sensor/base": 10.0,  # KobukiConfig.base_state_period_s
            "sensor/rgbd": 10.0,  # CameraConfig.rate_hz
            "episode/status": 1.0,
        },
    )
    # The Kobuki's odometry comes at its feedback rate, not the table's floor.
    assert rates["sensor/odom"] >= 0.8 * KOBUKI_FEEDBACK_HZ, rates
    # One base state every 5 feedback packets (10 Hz), not every 6 (8.3 Hz): relative to the
    # packets that came, so a loaded machine's slower virtual Kobuki does not fail it.
    assert rates["sensor/base"] / rates["sensor/odom"] >= 0.19, rates
