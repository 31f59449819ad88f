"""The topic table and configuration loading."""

from __future__ import annotations

import ast
import re
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from lrognav import topics
from lrognav.config import BusConfig, load_config
from lrognav.messages import (
    MESSAGE_TYPES,
    LongTermGoalV1,
    SemanticFrameV1,
    ServiceStats,
    ServiceStatsV1,
    SimReset,
    SimResetReply,
)

ROOT = Path(__file__).resolve().parents[2]


def test_topic_names_are_unique_and_keys_well_formed():
    names = [t.name for t in topics.TOPICS]
    assert len(names) == len(set(names))
    for t in topics.TOPICS:
        assert t.key("r1") == f"lrognav/r1/{t.name}"
        assert topics.parse_key(t.key("r1")).topic is t
        for field_name in t.codecs:
            assert field_name in t.message.model_fields, (t.name, field_name)


def test_every_published_message_type_has_a_topic():
    carried = {t.message for t in topics.TOPICS}
    # stats and sim resets travel on queryables; superseded versions only decode recordings
    assert set(MESSAGE_TYPES) - carried == {
        ServiceStats,
        ServiceStatsV1,
        SimReset,
        SimResetReply,
        LongTermGoalV1,
        SemanticFrameV1,
    }


def test_unknown_topic_lists_the_known_ones():
    with pytest.raises(KeyError, match="sensor/rgbd"):
        topics.topic("sensor/lidar")


@pytest.mark.parametrize("bad", ["a/b", "*", "r 1", "", "$x"])
def test_robot_names_are_one_key_chunk(bad):
    with pytest.raises(ValueError):
        topics.alive_key(bad, "svc")


def test_parse_key_outside_the_space():
    assert topics.parse_key("other/r1/x") is None
    assert topics.parse_key("lrognav/r1/alive/mapper").name == "alive/mapper"


def test_no_module_spells_a_key_except_topics():
    """Keys come from topics.py; other modules may not hard-code 'lrognav/<...>/' strings."""
    roots = {t.name.split("/")[0] for t in topics.TOPICS} | {topics.ALIVE, topics.STATS}
    key_like = re.compile(rf"lrognav/[^/\s]+/({'|'.join(sorted(roots))})(/|$)")
    offenders = []
    for path in [*(ROOT / "shared" / "lrognav").rglob("*.py"), *(ROOT / "services").rglob("*.py")]:
        if path.name == "topics.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            is_text = isinstance(node, ast.Constant) and isinstance(node.value, str)
            if is_text and " " not in node.value and key_like.search(node.value):  # not prose
                offenders.append(f"{path.relative_to(ROOT)}: {node.value!r}")
    assert not offenders, offenders


def test_library_does_not_import_zenoh():
    """DESIGN.md section 3: only transport, tools and the CLI talk to Zenoh."""
    allowed = ("transport", "tools", "cli")
    offenders = []
    lib = ROOT / "shared" / "lrognav"
    for path in lib.rglob("*.py"):
        rel = path.relative_to(lib)
        if rel.parts[0] in allowed:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            if any(
                n == "zenoh" or n.startswith("zenoh.") or n.startswith("lrognav.transport")
                for n in names
            ):
                offenders.append(str(rel))
    assert not offenders, offenders


def test_bus_config_from_env():
    cfg = BusConfig.from_env(
        {
            "LROGNAV_ZENOH_CONNECT": "tcp/10.0.0.2:7447, tcp/10.0.0.3:7447",
            "LROGNAV_ROBOT": "kobuki1",
            "LROGNAV_ZENOH_SHM": "false",
        }
    )
    assert cfg.connect == ("tcp/10.0.0.2:7447", "tcp/10.0.0.3:7447")
    assert cfg.robot == "kobuki1" and not cfg.shared_memory and cfg.mode == "client"
    assert BusConfig.from_env(cfg.to_env()) == cfg


@pytest.mark.parametrize(
    "env",
    [
        {"LROGNAV_ZENOH_MODE": "satellite"},
        {"LROGNAV_ZENOH_CONNECT": "127.0.0.1:7447"},
        {"LROGNAV_ZENOH_CONNECT": ""},
        {"LROGNAV_ROBOT": "a/b"},
        {"LROGNAV_ZENOH_SHM": "maybe"},
        {"LROGNAV_ZENOH_CONFIG": "/nonexistent.json5"},
    ],
)
def test_bad_bus_config_is_a_clear_error(env):
    with pytest.raises(ValueError):
        BusConfig.from_env(env)


@dataclass(frozen=True)
class _Cfg:
    period_s: float = field(default=0.5, metadata={"help": "how often"})
    name: str = "x"
    enabled: bool = True
    sizes: tuple[int, ...] = (1, 2)
    path: Path | None = None


def test_load_config_defaults_env_then_flags():
    cfg, bus = load_config(_Cfg, "demo-svc", [], env={})
    assert cfg == _Cfg() and bus == BusConfig()
    env = {
        "LROGNAV_DEMO_SVC_PERIOD_S": "2.5",
        "LROGNAV_DEMO_SVC_SIZES": "3,4",
        "LROGNAV_ROBOT": "r9",
    }
    cfg, bus = load_config(_Cfg, "demo-svc", ["--enabled", "false", "--period-s", "4"], env=env)
    assert cfg == _Cfg(period_s=4.0, enabled=False, sizes=(3, 4))
    assert bus.robot == "r9"
    cfg, _ = load_config(_Cfg, "demo-svc", ["--path", "/tmp/x"], env={})
    assert cfg.path == Path("/tmp/x")


def test_load_config_errors_name_the_variable():
    with pytest.raises(ValueError, match="LROGNAV_DEMO_SVC_PERIOD_S"):
        load_config(_Cfg, "demo-svc", None, env={"LROGNAV_DEMO_SVC_PERIOD_S": "soon"})
    with pytest.raises(SystemExit):
        load_config(_Cfg, "demo-svc", ["--no-such-flag", "1"], env={})
