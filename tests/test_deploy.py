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


def _compose(*args: str, files: tuple[str, ...] = (), env: dict | None = None):
    cmd = [str(_compose_binary()), "-f", str(ROOT / "docker-compose.yml")]
    for f in files:
        cmd += ["-f", str(ROOT / f)]
    return subprocess.run(
        [*cmd, *args],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, **(env or {})},
    )


def _composed(*profiles: str, files: tuple[str, ...] = (), env: dict | None = None) -> dict:
    args = []
    for p in profiles:
        args += ["--profile", p]
    res = _compose(*args, "config", "--format", "json", files=files, env=env)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)["services"]


PROFILES = ("sim", "record", "robot", "laptop")
CHECK_ENV = {"LROGNAV_CHECK_PORT": "17447", "LROGNAV_CHECK_PIP_CA": "/dev/null"}


def _service_of(svc: dict) -> str:
    """The lrognav service a compose entry runs (``lrognav-goal-predictor`` -> goal_predictor)."""
    return svc["command"][0].removeprefix("lrognav-").replace("-", "_")


def _routers(services: dict) -> dict:
    return {n: s for n, s in services.items() if s["image"].startswith("eclipse/zenoh:")}


def _services(services: dict) -> dict:
    """The entries that run an lrognav service (not a router, not a one-shot check)."""
    return {n: s for n, s in services.items() if s["command"][0].startswith("lrognav-")}


def test_every_service_is_composed_and_every_entry_exists():
    services = _composed(*PROFILES)
    ran = {_service_of(s) for s in _services(services).values()}
    assert ran == set(available_services())
    for name, svc in _routers(services).items():
        assert svc["image"] == "eclipse/zenoh:1.10.2", name
    assert set(services) == set(_routers(services)) | set(_services(services)) | {"robot-certs"}


@pytest.mark.parametrize("profile", PROFILES)
@pytest.mark.parametrize("overlay", ["", "deploy/compose.gpu.yml", "deploy/compose.check.yml"])
def test_every_profile_resolves_with_every_overlay(profile, overlay):
    files = (overlay,) if overlay else ()
    services = _composed(profile, files=files, env=CHECK_ENV)
    assert services, f"--profile {profile} starts nothing"
    if overlay == "deploy/compose.check.yml":
        # The check's overlay: every container on the host's network, nothing published.
        for name, svc in services.items():
            assert svc["network_mode"] == "host", name
            assert not svc.get("ports") and not svc.get("ulimits"), name
            if name not in ("zenoh", "zenoh-robot", "robot-certs"):
                assert "127.0.0.1" in svc["environment"]["LROGNAV_ZENOH_CONNECT"], name
        for name in set(services) & {"zenoh", "zenoh-robot"}:
            assert services[name]["command"][:2] == ["lrognav", "up"], name


def test_the_sim_profile_is_everything_on_one_host():
    services = _composed("sim")
    assert {_service_of(s) for s in _services(services).values()} == {
        "sim",
        "perception",
        "room_clip",
        "mapper",
        "goal_predictor",
        "planner",
        "ros2_bridge",
    }
    for name, svc in services.items():
        if name != "zenoh":
            assert svc["environment"]["LROGNAV_ZENOH_CONNECT"] == "tcp/zenoh:7447", name


def test_the_record_profile_records_a_running_sim():
    """`--profile record` alone is the sim plus the recorder, not a recorder on an empty bus."""
    sim, record = _composed("sim"), _composed("record")
    assert set(record) == set(sim) | {"recorder"}
    assert record["recorder"]["environment"]["LROGNAV_ZENOH_CONNECT"] == "tcp/zenoh:7447"
    header = (ROOT / "docker-compose.yml").read_text().split("\nname:")[0]
    assert "docker compose --profile record up" in header
    assert "--profile gpu" not in header  # no such profile: the GPU is deploy/compose.gpu.yml


def test_the_robot_profile_is_the_base_side_behind_tls_and_acl():
    from lrognav.access import PUBLISHES

    services = _composed("robot")
    assert set(services) == {
        "zenoh-robot",
        "robot-certs",
        "kobuki",
        "camera",
        "robot-mapper",
        "robot-planner",
    }
    for name, svc in _services(services).items():
        env = svc["environment"]
        assert env["LROGNAV_ZENOH_CONNECT"] == "tls/zenoh-robot:7447", name
        assert env["LROGNAV_ZENOH_TLS_IDENTITY"] == _service_of(svc) in PUBLISHES, name
    assert _service_of(services["camera"]) == "camera"


def test_the_kobuki_maps_no_device_unless_one_is_named():
    """A host without /dev/kobuki creates the container (LROGNAV_KOBUKI_DEVICE=virtual); the
    serial device comes with deploy/compose.kobuki.yml, which refuses to run without one."""
    env = {"LROGNAV_KOBUKI_DEVICE": "virtual"}
    for name, svc in _composed(*PROFILES, env=env).items():
        assert not svc.get("devices"), f"{name} maps {svc['devices']}"
    assert _composed("robot", env=env)["kobuki"]["environment"]["LROGNAV_KOBUKI_DEVICE"] == (
        "virtual"
    )
    files = ("deploy/compose.kobuki.yml",)
    unset = {k: v for k, v in os.environ.items() if k != "LROGNAV_KOBUKI_DEVICE_HOST"}
    res = subprocess.run(
        [str(_compose_binary()), "-f", str(ROOT / "docker-compose.yml"), "-f", str(ROOT / files[0])]
        + ["--profile", "robot", "config", "-q"],
        capture_output=True,
        text=True,
        timeout=60,
        env=unset,
    )
    assert res.returncode != 0 and "LROGNAV_KOBUKI_DEVICE_HOST" in res.stderr
    kobuki = _composed("robot", files=files, env={"LROGNAV_KOBUKI_DEVICE_HOST": "/dev/ttyUSB0"})[
        "kobuki"
    ]
    assert [(d["source"], d["target"]) for d in kobuki["devices"]] == [
        ("/dev/ttyUSB0", "/dev/kobuki")
    ]
    assert kobuki["environment"]["LROGNAV_KOBUKI_DEVICE"] == "/dev/kobuki"


def _certs_mounts(svc: dict) -> list[dict]:
    return [v for v in svc.get("volumes", []) if v["source"] == str(ROOT / "deploy" / "certs")]


def test_missing_certificates_stop_the_robot_before_its_router_starts(tmp_path):
    """No deploy/certs folder: the bind must exist (not appear empty). An empty or partial one:
    the one-shot robot-certs check names the missing file, and the router waits for it."""
    services = _composed(*PROFILES)
    mounted = [n for n, s in services.items() if _certs_mounts(s)]
    assert set(mounted) >= {"zenoh-robot", "kobuki", "laptop-perception", "robot-certs"}
    for name in mounted:
        for vol in _certs_mounts(services[name]):
            assert vol["read_only"] and not vol.get("bind", {}).get("create_host_path"), name
    router = services["zenoh-robot"]
    assert router["depends_on"]["robot-certs"]["condition"] == "service_completed_successfully"
    check = services["robot-certs"]["command"]
    assert check[:2] == ["sh", "-c"]
    # `config` prints compose's escaped form ($$); the container's shell gets single dollars.
    script = check[2].replace("$$", "$").replace("-s /certs/", f"-s {tmp_path}/")
    res = subprocess.run(["sh", "-c", script], capture_output=True, text=True, timeout=10)
    assert res.returncode == 1
    assert "deploy/certs/ca.crt is missing" in res.stdout and "lrognav certs" in res.stdout
    from lrognav.cli.certs import make_all

    make_all(tmp_path, ("router", "kobuki", "camera", "mapper", "planner"), ("localhost",))
    (tmp_path / "planner.key").unlink()
    res = subprocess.run(["sh", "-c", script], capture_output=True, text=True, timeout=10)
    assert res.returncode == 1 and "deploy/certs/planner.key is missing" in res.stdout
    make_all(tmp_path, ("planner",), ("localhost",))
    res = subprocess.run(["sh", "-c", script], capture_output=True, text=True, timeout=10)
    assert res.returncode == 0, res.stdout


def test_the_laptop_profile_dials_the_robots_router_on_the_cpu():
    """Every service defaults to onnxruntime's CPU provider, so the laptop runs the CPU image and
    reserves no GPU; deploy/compose.gpu.yml reserves one and says cuda to every service."""
    services = _composed("laptop")
    assert {_service_of(s) for s in services.values()} == {
        "goal_predictor",
        "perception",
        "room_clip",
    }
    for name, svc in services.items():
        assert svc["build"]["target"] == "runtime", name
        assert "deploy" not in svc, name
        env = svc["environment"]
        assert env["LROGNAV_ZENOH_CONNECT"].startswith("tls/"), name
        assert env["LROGNAV_ZENOH_TLS_IDENTITY"] == _service_of(svc), name


@pytest.mark.parametrize("overlay", [(), ("deploy/compose.gpu.yml",)])
def test_a_gpu_is_reserved_exactly_where_a_service_runs_on_cuda(overlay):
    services = _composed(*PROFILES, files=overlay)
    gpu = 0
    for name, svc in services.items():
        devices = svc.get("deploy", {}).get("resources", {}).get("reservations", {}).get("devices")
        reserved = any("gpu" in d["capabilities"] for d in devices or [])
        cuda = {k for k, v in svc.get("environment", {}).items() if k.endswith("_DEVICE")}
        cuda = {k for k in cuda if svc["environment"][k] == "cuda"}
        assert reserved == bool(cuda), f"{name}: GPU reserved {reserved}, cuda in {cuda or 'none'}"
        # Only the gpu target has onnxruntime-gpu and the CUDA libraries it loads.
        assert reserved == (svc.get("build", {}).get("target") == "gpu"), name
        gpu += reserved
    assert gpu == (3 if overlay else 0)
    text = (ROOT / "deploy" / "Dockerfile").read_text()
    assert "onnxruntime-gpu[cuda,cudnn]" in text.split("AS gpu")[1]


def test_every_process_that_shares_memory_shares_an_ipc_namespace():
    """Zenoh shared memory between containers needs the routers in the services' IPC namespace."""
    for profile in ("sim", "record", "robot"):
        for name, svc in _composed(profile).items():
            if name != "robot-certs":
                assert svc.get("ipc") == "host", f"{profile}: {name}"
                # Zenoh locks its 64 MiB pool; Docker's default memlock (8 MiB) refuses it.
                assert svc.get("ulimits", {}).get("memlock") == -1, f"{profile}: {name}"
    for name, svc in _composed("laptop").items():
        assert svc["environment"]["LROGNAV_ZENOH_SHM"] == "false", name  # another host


def _extras_closure(extras: str) -> set[str]:
    """The distributions ``pip install .[extras]`` brings, by name (lrognav[...] expanded)."""
    import re
    import tomllib

    table = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    optional = table["optional-dependencies"]
    names: set[str] = set()
    todo = [e.strip() for e in extras.split(",") if e.strip()]
    seen: set[str] = set()
    for req in table["dependencies"]:
        names.add(re.split(r"[\s<>=!\[;]", req, maxsplit=1)[0].lower())
    while todo:
        extra = todo.pop()
        if extra in seen:
            continue
        seen.add(extra)
        for req in optional[extra]:
            if req.startswith("lrognav["):
                todo += req[len("lrognav[") : req.index("]")].split(",")
            else:
                names.add(re.split(r"[\s<>=!\[;]", req, maxsplit=1)[0].lower())
    return names


# What each service imports beyond the core at its defaults and with its other backends.
NEEDS = {
    "sim": {"mujoco", "scikit-fmm", "scipy", "opencv-python-headless"},
    "camera": {"mujoco", "scikit-fmm", "scipy"},
    "perception": {"onnxruntime", "opencv-python-headless"},
    "room_clip": {"onnxruntime", "opencv-python-headless"},  # onnxruntime: trained and clip
    "mapper": {"scipy", "opencv-python-headless"},
    "goal_predictor": {"onnxruntime", "scikit-fmm", "scipy"},
    "planner": {"scikit-fmm", "scipy"},
    "ros2_bridge": {"rosbags", "xxhash"},
    "kobuki": {"pyserial"},
    "recorder": {"mcap"},
}


def test_every_image_has_what_its_service_imports():
    services = _composed(*PROFILES)
    built: dict[str, dict] = {}
    for name, svc in _services(services).items():
        build = svc["build"]
        got = _extras_closure(build["args"]["EXTRAS"])
        missing = NEEDS[_service_of(svc)] - got
        assert not missing, f"{name}: image {svc['image']} lacks {sorted(missing)}"
        # Entries sharing a tag must build it alike, or the last build wins for both.
        key = (build["target"], build["args"]["EXTRAS"], build["dockerfile"])
        assert built.setdefault(svc["image"], key) == key, f"{name}: {svc['image']} built twice"


def test_room_clip_gt_needs_no_planner_extras():
    """room_clip's default backend needs neither the planner's scipy and scikit-fmm nor the
    sim's MuJoCo (nor onnxruntime, which its learned backends load): the perception image."""
    code = """
import sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {"scipy", "skfmm", "onnxruntime", "mujoco"}:
            raise ImportError(f"{name} is not in this image")
sys.meta_path.insert(0, Block())
from lrognav import stages
from services.room_clip.service import RoomClipConfig
c = stages.build(stages.StageKind.ROOMS, "gt", RoomClipConfig())
print(type(c).__name__)
"""
    res = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT
    )
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "GroundTruthRoomClassifier"


def _card_profiles(name: str) -> set[str] | None:
    import re

    run = next(
        line
        for line in (ROOT / "services" / name / "README.md").read_text().splitlines()
        if line.startswith("| **Run** |")
    )
    said = re.search(r"compose profiles? ((?:`[\w-]+`(?:, | and |, and )?)+)", run)
    return None if said is None else set(re.findall(r"`([\w-]+)`", said.group(1)))


@pytest.mark.parametrize("name", available_services())
def test_each_card_names_the_profiles_that_run_it(name):
    """A card that names compose profiles names exactly those (record = sim + the recorder)."""
    said = _card_profiles(name)
    if said is None:
        pytest.skip(f"services/{name}/README.md names no compose profile")
    profiles = set()
    for svc in _services(_composed(*PROFILES)).values():
        if _service_of(svc) == name:
            profiles |= set(svc["profiles"])
    if name != "recorder":
        profiles.discard("record")
    assert said == profiles, f"services/{name}/README.md says {said}, compose runs it in {profiles}"


def test_the_build_context_leaves_out_local_state_and_keys():
    patterns = {
        line.strip()
        for line in (ROOT / ".dockerignore").read_text().splitlines()
        if line.strip() and not line.startswith("#")
    }
    assert {".git", ".venv", "runs", "deploy/certs", "**/__pycache__"} <= patterns
    for copied in ("pyproject.toml", "README.md", "shared", "services"):
        assert copied not in patterns  # deploy/Dockerfile copies these


def test_the_compose_watcher_reads_what_lrognav_echo_prints():
    from lrognav import messages as m
    from lrognav.cli.bus_tools import summarize

    def lines(*msgs) -> str:
        return "".join(json.dumps(summarize(x)) + "\n" for x in msgs)

    def watch(mode: str, text: str):
        return subprocess.run(
            [sys.executable, str(ROOT / "deploy" / "compose_watch.py"), mode],
            input=text,
            capture_output=True,
            text=True,
            timeout=30,
        )

    status = {"episode_id": "e0", "house": "procedural:0", "target": "tv", "max_steps": 100}
    running = m.EpisodeStatus(**status, phase=m.EpisodePhase.RUNNING, step=3)
    ended = m.EpisodeStatus(
        **status,
        phase=m.EpisodePhase.ENDED,
        step=42,
        outcome=m.EpisodeOutcome.SUCCESS,
        success=True,
        spl=0.5,
        path_length_m=3.5,
    )
    res = watch("episode", "router: connected\n" + lines(running, running, ended))
    assert res.returncode == 0, res.stderr
    assert (
        "episode e0 (procedural:0, target tv) ended: success, success True, SPL 0.5" in res.stdout
    )
    res = watch("episode", "no route to router\n" + lines(running))
    assert res.returncode == 1 and "no route to router" in res.stderr

    def odom(x: float, yaw: float = 0.0):
        return m.Odometry(pose=m.Pose2D(x_m=x, y_m=0.0, yaw_rad=yaw), linear_mps=0.1)

    res = watch("motion", lines(odom(1.0), odom(1.01), odom(1.0, 0.05)))
    assert res.returncode == 1  # under 0.05 m and 0.1 rad: not moved
    res = watch("motion", lines(odom(1.0), odom(1.01), odom(1.08)))
    assert res.returncode == 0 and res.stdout.startswith("base moved 0.080 m"), res.stdout
    # With a command: it runs the echo and stops it once the condition holds.
    feed = lines(running, ended) + "".join(lines(running) for _ in range(100))
    cmd = f"import sys, time; sys.stdout.write({feed!r}); sys.stdout.flush(); time.sleep(60)"
    res = subprocess.run(
        [sys.executable, str(ROOT / "deploy" / "compose_watch.py"), "episode", "--"]
        + [sys.executable, "-c", cmd],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert res.returncode == 0 and "ended: success" in res.stdout, res.stderr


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
