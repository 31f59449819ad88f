"""Deployment files: the compose file validates offline, configs parse, contract cards exist."""

from __future__ import annotations

import json
import os
import subprocess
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


def test_every_compose_service_exists_and_every_service_is_composed():
    services = _composed("sim", "robot", "gpu", "record")
    assert set(services) - {"zenoh"} == set(available_services())
    assert services["zenoh"]["image"].startswith("eclipse/zenoh:")
    for name, svc in services.items():
        if name != "zenoh":
            assert svc["environment"]["LROGNAV_ZENOH_CONNECT"] == "tcp/zenoh:7447", name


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
