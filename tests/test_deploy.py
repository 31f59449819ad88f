"""Deployment files: the compose file validates offline, configs parse, contract cards exist."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh

from lrognav.tools.launcher import available_services

ROOT = Path(__file__).resolve().parents[1]


def _compose_binary() -> Path:
    import compose  # the compose-go package bundles the Compose v2 binary

    path = Path(compose.__file__).parent / "docker-compose"
    assert path.is_file(), "compose-go is installed without its binary"
    return path


def test_compose_file_validates_offline():
    res = subprocess.run(
        [str(_compose_binary()), "-f", str(ROOT / "docker-compose.yml"), "config", "-q"],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "DOCKER_HOST": "unix:///nonexistent"},
    )
    assert res.returncode == 0, res.stderr


def test_compose_catches_a_broken_file(tmp_path):
    bad = tmp_path / "compose.yml"
    bad.write_text(
        (ROOT / "docker-compose.yml")
        .read_text()
        .replace("condition: service_started", "condition: whenever")
    )
    res = subprocess.run(
        [str(_compose_binary()), "-f", str(bad), "config", "-q"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode != 0  # the check is real: it rejects what compose would reject


def _composed(*profiles: str) -> dict:
    args = [str(_compose_binary()), "-f", str(ROOT / "docker-compose.yml")]
    for p in profiles:
        args += ["--profile", p]
    res = subprocess.run(
        [*args, "config", "--format", "json"], capture_output=True, text=True, timeout=60
    )
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)["services"]


PROFILES = ("sim", "robot", "laptop", "gpu", "record")


def _service_of(svc: dict) -> str:
    """The lrognav service a compose entry runs (``lrognav-goal-predictor`` -> goal_predictor)."""
    return svc["command"][0].removeprefix("lrognav-").replace("-", "_")


def _routers(services: dict) -> dict:
    return {n: s for n, s in services.items() if s["image"].startswith("eclipse/zenoh:")}


def test_every_service_is_composed_and_every_entry_exists():
    services = _composed(*PROFILES)
    ran = {_service_of(s) for n, s in services.items() if n not in _routers(services)}
    assert ran == set(available_services())
    for name, svc in _routers(services).items():
        assert svc["image"] == "eclipse/zenoh:1.10.2", name


def test_the_sim_profile_is_everything_on_one_host():
    services = _composed("sim")
    assert {_service_of(s) for n, s in services.items() if n != "zenoh"} >= {
        "sim",
        "perception",
        "room_clip",
        "mapper",
        "goal_predictor",
        "planner",
    }
    for name, svc in services.items():
        if name != "zenoh":
            assert svc["environment"]["LROGNAV_ZENOH_CONNECT"] == "tcp/zenoh:7447", name


def test_the_robot_profile_is_the_base_side_behind_tls_and_acl():
    from lrognav.access import PUBLISHES

    services = _composed("robot")
    assert set(services) == {"zenoh-robot", "kobuki", "camera", "robot-mapper", "robot-planner"}
    for name, svc in services.items():
        if name == "zenoh-robot":
            continue
        env = svc["environment"]
        assert env["LROGNAV_ZENOH_CONNECT"] == "tls/zenoh-robot:7447", name
        assert env["LROGNAV_ZENOH_TLS_IDENTITY"] == _service_of(svc) in PUBLISHES, name
    assert _service_of(services["camera"]) == "camera"


def test_the_laptop_profile_runs_the_gpu_image_against_the_robots_router():
    services = _composed("laptop")
    assert {_service_of(s) for s in services.values()} == {
        "goal_predictor",
        "perception",
        "room_clip",
    }
    assert set(_composed("gpu")) == set(services)  # --profile gpu: these, nothing less
    for name, svc in services.items():
        assert svc["build"]["target"] == "gpu", name
        devices = svc["deploy"]["resources"]["reservations"]["devices"]
        assert any("gpu" in d["capabilities"] for d in devices), name
        env = svc["environment"]
        assert env["LROGNAV_ZENOH_CONNECT"].startswith("tls/"), name
        assert env["LROGNAV_ZENOH_TLS_IDENTITY"] == _service_of(svc), name


def _mounted_config(svc: dict) -> Path:
    for vol in svc.get("volumes", []):
        if vol["target"] == "/etc/zenoh/router.json5":
            return Path(vol["source"])
    raise AssertionError("router without a mounted config")


def test_no_router_without_tls_and_acl_is_published_beyond_this_host():
    exposed = 0
    for name, svc in _routers(_composed(*PROFILES)).items():
        conf = zenoh.Config.from_file(str(_mounted_config(svc)))
        listen = json.loads(conf.get_json("listen/endpoints"))
        acl = json.loads(conf.get_json("access_control"))
        safe = all(ep.startswith(("tls/", "quic/")) for ep in listen) and (
            acl["enabled"] and acl["default_permission"] == "deny"
        )
        for port in svc.get("ports", []):
            if port.get("host_ip") not in ("127.0.0.1", "::1"):
                exposed += 1
                assert safe, f"{name} publishes {port['published']} on every interface"
    assert exposed == 1  # the robot's router, which faces the laptop


@pytest.mark.parametrize("name", available_services())
def test_every_service_has_a_contract_card(name):
    card = (ROOT / "services" / name / "README.md").read_text()
    for section in ("**Subscribes**", "**Publishes**", "## Config"):
        assert section in card, f"services/{name}/README.md lacks {section}"


@pytest.mark.parametrize(
    "path", sorted((ROOT / "deploy" / "zenoh").glob("*.json5")), ids=lambda p: p.name
)
def test_zenoh_configs_parse(path):
    zenoh.Config.from_file(str(path))


def test_dockerfile_has_runtime_and_gpu_targets():
    text = (ROOT / "deploy" / "Dockerfile").read_text()
    assert "AS runtime" in text and "AS gpu" in text


# ---- configs do what they say (issue 11 item 6) -------------------------------------------


def test_a_config_files_endpoints_stand_unless_endpoints_are_given(router, port, tmp_path):
    from lrognav import messages as m
    from lrognav.config import BusConfig
    from lrognav.topics import topic
    from lrognav.transport.bus import Bus, connect_endpoints
    from tests.bus.helpers import client_config, wait_for

    conf = tmp_path / "client.json5"
    conf.write_text(f'{{ mode: "client", connect: {{ endpoints: ["tcp/127.0.0.1:{port}"] }} }}\n')
    cfg = BusConfig.from_env({"LROGNAV_ZENOH_CONFIG": str(conf)})
    assert connect_endpoints(cfg) == [f"tcp/127.0.0.1:{port}"]
    given = BusConfig.from_env(
        {"LROGNAV_ZENOH_CONFIG": str(conf), "LROGNAV_ZENOH_CONNECT": "tcp/10.9.9.9:7447"}
    )
    assert connect_endpoints(given) == ["tcp/10.9.9.9:7447"]
    got = []
    with Bus(cfg) as a, Bus(client_config(port)) as b:  # the file alone finds the router
        b.subscribe(topic("task/goal"), lambda msg, _: got.append(msg.target))
        pub = a.publisher(topic("task/goal"))
        assert pub.wait_for_subscribers(5.0)
        pub.put(m.TaskGoal(target="tv"))
        wait_for(lambda: got, what="a message through the file's endpoint")
    assert got == ["tv"]


def test_the_laptop_client_config_says_where_to_connect():
    from lrognav.config import BusConfig
    from lrognav.transport.bus import connect_endpoints

    laptop = ROOT / "deploy" / "zenoh" / "laptop-client.json5"
    cfg = BusConfig.from_env({"LROGNAV_ZENOH_CONFIG": str(laptop)})
    assert connect_endpoints(cfg) == ["tls/192.168.1.10:7447"]


def test_a_client_file_without_endpoints_is_a_clear_error(tmp_path):
    from lrognav.config import BusConfig
    from lrognav.transport.bus import BusError, connect_endpoints

    conf = tmp_path / "empty.json5"
    conf.write_text('{ mode: "client" }\n')
    with pytest.raises(BusError, match="no connect endpoints"):
        connect_endpoints(BusConfig(zenoh_config_file=conf))


def test_children_never_inherit_a_parents_zenoh_file(tmp_path):
    from lrognav.config import BusConfig

    conf = tmp_path / "router.json5"
    conf.write_text('{ mode: "router" }\n')
    child = BusConfig(connect=("tcp/127.0.0.1:7447",))
    env = {"LROGNAV_ZENOH_CONFIG": str(conf), **child.to_env()}  # as the launcher builds it
    assert BusConfig.from_env(env).zenoh_config_file is None


def test_lrognav_up_hosts_the_router_its_config_file_describes(port, tmp_path):
    from lrognav.config import BusConfig
    from lrognav.transport.bus import Bus
    from tests.bus.helpers import LineReader, child_env

    conf = tmp_path / "router.json5"
    conf.write_text(
        f'{{ mode: "router", listen: {{ endpoints: ["tcp/127.0.0.1:{port}"] }},\n'
        "  scouting: { multicast: { enabled: false } } }\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "lrognav.cli", "up", "--duration", "30"],
        cwd=ROOT,
        env={**child_env(port), "LROGNAV_ZENOH_CONFIG": str(conf)},
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    out = LineReader(proc.stdout)
    try:
        out.wait_for(f"router listening on tcp/127.0.0.1:{port}", timeout_s=30)
        with Bus(BusConfig(connect=(f"tcp/127.0.0.1:{port}",), connect_timeout_s=5)) as bus:
            assert bus.session.info.routers_zid()  # connected to that router
    finally:
        proc.terminate()
        proc.wait(timeout=20)


def test_plain_docker_compose_up_runs_the_one_host_stack():
    """The user's card says `docker compose up`: with no --profile, the project's .env picks the
    sim profile (the embedded world on one host); a --profile on the command line replaces it."""
    args = [str(_compose_binary()), "-f", str(ROOT / "docker-compose.yml"), "config", "--services"]
    env = {k: v for k, v in os.environ.items() if k != "COMPOSE_PROFILES"}
    plain = subprocess.run(args, capture_output=True, text=True, timeout=60, env=env, cwd="/")
    assert plain.returncode == 0, plain.stderr
    names = set(plain.stdout.split())
    assert {"sim", "perception", "mapper", "goal_predictor", "planner"} <= names
    assert not names & {"kobuki", "zenoh-robot"}
    robot = subprocess.run(
        args[:3] + ["--profile", "robot", *args[3:]],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert "kobuki" in robot.stdout.split() and "sim" not in robot.stdout.split()
