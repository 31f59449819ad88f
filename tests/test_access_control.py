"""Access control, proven: a TLS + ACL router from the deploy config, with certificates made by
``lrognav certs`` (openssl), lets only the planner's identity put ``cmd/*``; nobody else's put
reaches a subscriber, and ``lrognav pub`` says a refused put was not delivered.

Real parts only: openssl certificates, the router as ``lrognav up`` in its own process, clients
with mutual TLS.
"""

from __future__ import annotations

import ast
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from lrognav import messages as m
from lrognav.access import PUBLISHES, access_control
from lrognav.config import BusConfig
from lrognav.topics import (
    MAP_KEYFRAME,
    SIM_RESET,
    alive_key,
    alive_pattern,
    query_key,
    stats_key,
    topic,
)
from lrognav.transport.bus import Bus, BusError
from tests.bus.helpers import ROOT, LineReader, child_env, wait_for
from tests.conftest import free_port

DEPLOY_ACL = ROOT / "deploy" / "zenoh" / "router-tls-acl.json5"

needs_openssl = pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl not on PATH")


def _no_nulls(value):
    if isinstance(value, dict):
        return {k: _no_nulls(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_no_nulls(v) for v in value]
    return value


def test_the_deploy_acl_is_the_table_in_lrognav_access():
    got = json.loads(zenoh.Config.from_file(str(DEPLOY_ACL)).get_json("access_control"))
    assert _no_nulls(got) == access_control(), (
        "deploy/zenoh/router-tls-acl.json5 drifted from lrognav.access; regenerate its "
        "access_control block from lrognav.access.access_control()"
    )


def _published_topics(service_py: Path) -> set[str]:
    """Topic names a service passes to ``.publisher(topic("..."))``."""
    names = set()
    for node in ast.walk(ast.parse(service_py.read_text())):
        if (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and node.func.attr == "publisher"
            and node.args
            and isinstance(node.args[0], ast.Call)
            and getattr(node.args[0].func, "id", "") == "topic"
        ):
            names.add(node.args[0].args[0].value)
    return names


# Publishers the ACL refuses on purpose (lrognav/access.py says why).
_REFUSED_ON_PURPOSE = {("ros2_bridge", "cmd/vel")}


def test_every_service_has_an_identity_that_allows_what_it_publishes():
    seen = 0
    for path in sorted((ROOT / "services").glob("*/service.py")):
        name = path.parent.name
        assert name in PUBLISHES, f"services/{name} has no identity in lrognav.access.PUBLISHES"
        for t in _published_topics(path):
            if (name, t) not in _REFUSED_ON_PURPOSE:
                assert t in PUBLISHES[name], f"{name} publishes {t}, which the ACL refuses"
                seen += 1
    assert seen >= 10  # the scan found the services' publishers (it is not vacuous)
    planner = _published_topics(ROOT / "services" / "planner" / "service.py")
    assert {"cmd/action", "cmd/vel"} <= planner
    commanders = {i for i, names in PUBLISHES.items() if any(n.startswith("cmd/") for n in names)}
    assert commanders == {"planner"}


# ---- the live router ----------------------------------------------------------------------


def _certs(tmp: Path, identities: list[str]) -> Path:
    out = tmp / "certs"
    args = [sys.executable, "-m", "lrognav.cli", "certs", str(out)]
    for ident in identities:
        args += ["--identity", ident]
    args += ["--router-host", "localhost", "--router-host", "127.0.0.1"]
    res = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    return out


@pytest.fixture(scope="module")
def acl_router(tmp_path_factory):
    """``lrognav up`` hosting the deploy TLS + ACL router (its certificate paths pointed at
    certificates made here), listening on tls/127.0.0.1:<port>. One for the module: making the
    certificates and starting and stopping the router took 12-15 s per test, and the router
    keeps no state between them (each test's sessions close with it)."""
    tmp_path = tmp_path_factory.mktemp("acl")
    port = free_port()
    identities = [*PUBLISHES, "router", "intruder"]
    certs = _certs(tmp_path, identities)
    conf = tmp_path / "router.json5"
    conf.write_text(DEPLOY_ACL.read_text().replace("/etc/zenoh/certs", str(certs)))
    env = {**child_env(port), "LROGNAV_ZENOH_CONFIG": str(conf)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "lrognav.cli", "up", "--listen", f"tls/127.0.0.1:{port}"],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    out = LineReader(proc.stdout)
    try:
        out.wait_for("router listening on", timeout_s=30)
        yield certs, port
    finally:
        proc.terminate()
        proc.wait(timeout=20)


def _as(certs: Path, identity: str, port: int, **kw) -> BusConfig:
    return BusConfig(
        connect=(f"tls/localhost:{port}",),
        tls_dir=certs,
        tls_identity=identity,
        connect_timeout_s=kw.pop("connect_timeout_s", 10.0),
        **kw,
    )


@needs_openssl
def test_only_the_planner_commands_the_base(acl_router):
    certs, port = acl_router
    got: list[tuple[str, str]] = []
    cmd_vel, cmd_action, task = topic("cmd/vel"), topic("cmd/action"), topic("task/goal")
    with Bus(_as(certs, "kobuki", port)) as base:
        for t in (cmd_vel, cmd_action, task):
            base.subscribe(t, lambda msg, raw: got.append((raw.key.rsplit("/", 1)[-1], msg.seq)))
        # Every identity but the planner (and a stranger with a certificate from the same CA)
        # tries both command topics; each uses its own seq so a leak names its sender.
        others = [i for i in PUBLISHES if i != "planner"] + ["intruder"]
        for n, ident in enumerate(others, start=100):
            with Bus(_as(certs, ident, port)) as bus:
                for t, msg in (
                    (cmd_vel, m.VelocityCommand(seq=n, linear_mps=0.3, angular_radps=0.0)),
                    (cmd_action, m.ActionCommand(seq=n, action=m.DiscreteAction.MOVE_FORWARD)),
                ):
                    pub = bus.publisher(t)
                    # It never learns of the subscriber: the ACL hides matches on refused keys.
                    assert not pub.wait_for_subscribers(0.3), ident
                    pub.put(msg)
                time.sleep(0.2)
        with Bus(_as(certs, "planner", port)) as planner:
            for t, msg in (
                (cmd_vel, m.VelocityCommand(seq=1, linear_mps=0.2, angular_radps=0.0)),
                (cmd_action, m.ActionCommand(seq=1, action=m.DiscreteAction.TURN_LEFT)),
            ):
                pub = planner.publisher(t)
                assert pub.wait_for_subscribers(5.0)
                pub.put(msg)
            wait_for(lambda: len(got) >= 2, what="the planner's commands")
        with Bus(_as(certs, "operator", port)) as op:  # a permitted non-command put
            pub = op.publisher(task)
            assert pub.wait_for_subscribers(5.0)
            pub.put(m.TaskGoal(seq=7, target="bed"))
            wait_for(lambda: ("goal", 7) in got, what="the operator's task")
        time.sleep(0.5)  # a late leak would land here
    assert sorted(got) == [("action", 1), ("goal", 7), ("vel", 1)], got


@needs_openssl
def test_a_certificate_from_another_ca_cannot_connect(acl_router, tmp_path):
    _, port = acl_router
    other = tmp_path / "other-ca"
    res = subprocess.run(
        [sys.executable, "-m", "lrognav.cli", "certs", str(other), "--identity", "planner"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0, res.stderr
    with pytest.raises(BusError, match="cannot open a Zenoh client session"):
        Bus(_as(other, "planner", port, connect_timeout_s=1.0))


def _pub(certs: Path, identity: str, port: int, *args: str) -> subprocess.CompletedProcess:
    env = {
        **child_env(port),
        "LROGNAV_ZENOH_CONNECT": f"tls/localhost:{port}",
        "LROGNAV_ZENOH_TLS_DIR": str(certs),
        "LROGNAV_ZENOH_TLS_IDENTITY": identity,
    }
    return subprocess.run(
        [sys.executable, "-m", "lrognav.cli", "pub", *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )


@needs_openssl
def test_lrognav_pub_reports_a_refused_put(acl_router):
    certs, port = acl_router
    got = []
    with Bus(_as(certs, "kobuki", port)) as base:
        base.subscribe(topic("cmd/vel"), lambda msg, raw: got.append(msg.seq))
        vel = '{"linear_mps": 0.5, "angular_radps": 0.0, "seq": 666}'
        res = _pub(certs, "intruder", port, "cmd/vel", vel, "--wait-s", "1")
        assert res.returncode == 1, res.stderr
        assert "not delivered: 1 VelocityCommand/v1" in res.stderr
        assert "access control" in res.stderr and "published" not in res.stderr
        res = _pub(certs, "planner", port, "cmd/vel", vel.replace("666", "5"), "--wait-s", "5")
        assert res.returncode == 0, res.stderr
        assert "published 1 VelocityCommand/v1" in res.stderr
        wait_for(lambda: got, what="the planner's put")
        time.sleep(0.3)
    assert got == [5]


def test_deploy_readme_says_who_may_publish_what():
    """deploy/README.md (cited by the configs and `lrognav pub`) carries the table as it is."""
    import re

    text = (ROOT / "deploy" / "README.md").read_text()
    rows = {}
    for line in text.splitlines():
        if match := re.match(r"\| `(\w+)` \| (.*?) \|", line):
            rows[match.group(1)] = set(re.findall(r"`([a-z_]+/[a-z_]+)`", match.group(2)))
    for identity, names in PUBLISHES.items():
        assert rows.get(identity) == set(names), f"deploy/README.md row for {identity}"


@needs_openssl
def test_lrognav_up_connects_each_service_with_its_own_certificate(tmp_path, port):
    """``lrognav up --tls-dir``: behind the TLS + ACL router, the perception service it starts
    connects as ``perception`` (its token and its puts pass the router's list); without its own
    certificate it could not connect to a TLS-only router at all."""
    certs = _certs(tmp_path, [*PUBLISHES, "router"])
    conf = tmp_path / "router.json5"
    conf.write_text(DEPLOY_ACL.read_text().replace("/etc/zenoh/certs", str(certs)))
    env = {**child_env(port), "LROGNAV_ZENOH_CONFIG": str(conf), "LROGNAV_PERCEPTION_BACKEND": "gt"}
    args = ["up", "--listen", f"tls/localhost:{port}", "--tls-dir", str(certs), "perception"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "lrognav.cli", *args],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    out = LineReader(proc.stdout)
    got: list[int] = []
    try:
        out.wait_for("router listening on", timeout_s=30)
        with Bus(_as(certs, "mapper", port)) as mapper, Bus(_as(certs, "sim", port)) as sim:
            wait_for(
                lambda: alive_key("robot0", "perception") in mapper.alive(alive_pattern()),
                timeout_s=90,
                what="perception up behind TLS",
            )
            mapper.subscribe(topic("perception/semantic"), lambda msg, _raw: got.append(msg.seq))
            pub = sim.publisher(topic("sim/semantic"))
            assert pub.wait_for_subscribers(30.0)
            labels = np.zeros((12, 16), np.uint8)
            for seq in range(3):
                pub.put(m.SemanticFrame(seq=seq, labels=labels, backend="sim"))
                time.sleep(0.1)
            wait_for(lambda: got, timeout_s=30, what="perception's labels through the ACL")
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    assert got and set(got) <= {0, 1, 2}, out.text()


def test_lrognav_up_tls_dir_without_a_services_certificate_is_one_line(tmp_path):
    res = subprocess.run(
        [sys.executable, "-m", "lrognav.cli", "up", "--tls-dir", str(tmp_path), "perception"],
        cwd=ROOT, env=child_env(1), capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert res.returncode != 0
    assert "TLS file" in res.stderr and "lrognav certs" in res.stderr
    assert "Traceback" not in res.stderr


# ---- queries and presence under the ACL ---------------------------------------------------


def _recording(asked: list[str]):
    """Queryable handlers that note who was asked (replies on one key are consolidated into
    one, so the answers alone would not show a spoofer that was asked too)."""

    def handler(name: str):
        def on(_payload, _params):
            asked.append(name)
            return name.encode(), "text/plain"

        return on

    return handler


def _answers(bus: Bus, key: str) -> set[bytes]:
    """The answers ``key`` gets, once the first one came (and half a second for the rest)."""
    replies: list = []
    wait_for(
        lambda: replies.extend(bus.get(key, timeout_s=1.0)) or replies,
        timeout_s=15,
        what=f"an answer on {key}",
    )
    time.sleep(0.5)
    replies += bus.get(key, timeout_s=1.0)
    return {r[1] for r in replies}


@needs_openssl
def test_only_the_operator_may_reset_the_sim_and_only_sim_or_camera_may_serve_it(acl_router):
    """``sim/reset`` starts an episode (and moves the sim's agent): only the operator may ask,
    only the sim and the camera may answer. A stranger's queryable on it (a spoofed judge) is
    never asked, and no other identity's question reaches the real one."""
    certs, port = acl_router
    key = query_key("robot0", SIM_RESET)
    asked: list[str] = []
    judge = _recording(asked)
    with (
        Bus(_as(certs, "camera", port)) as camera,
        Bus(_as(certs, "intruder", port)) as intruder,
        Bus(_as(certs, "planner", port)) as planner,
    ):
        # Spoofers first, so by the time the real one is found they had every chance.
        spoof = [
            intruder.queryable(key, judge("intruder")),
            planner.queryable(key, judge("planner")),
        ]
        real = camera.queryable(key, judge("camera"))
        with Bus(_as(certs, "operator", port)) as op:
            assert _answers(op, key) == {b"camera"}  # never a spoofer's answer
        assert set(asked) == {"camera"}
        n = len(asked)
        for ident in ("planner", "mapper", "sim", "intruder"):
            with Bus(_as(certs, ident, port)) as other:
                assert other.get(key, timeout_s=1.0) == [], ident  # refused at the router
        assert len(asked) == n  # the real judge never heard their questions
        for q in (*spoof, real):
            q.undeclare()


@needs_openssl
def test_a_spoofed_stats_or_keyframe_queryable_is_never_asked(acl_router):
    """An identity may serve only its own ``stats/<name>`` (and the mapper ``map/keyframe``): a
    planner answering as the sim's stats, or a stranger answering ``map/keyframe``, is not
    reached, so the launcher's hang probe and a map consumer hear only the real service."""
    certs, port = acl_router
    stats_sim = stats_key("robot0", "sim")
    keyframe = query_key("robot0", MAP_KEYFRAME)
    asked: list[str] = []
    serve = _recording(asked)
    with (
        Bus(_as(certs, "planner", port)) as planner,
        Bus(_as(certs, "intruder", port)) as intruder,
        Bus(_as(certs, "sim", port)) as sim,
        Bus(_as(certs, "mapper", port)) as mapper,
    ):
        spoof = [
            planner.queryable(stats_sim, serve("planner as sim")),
            intruder.queryable(stats_sim, serve("intruder as sim")),
            intruder.queryable(keyframe, serve("intruder as mapper")),
            planner.queryable(keyframe, serve("planner as mapper")),
        ]
        real = [
            sim.queryable(stats_sim, serve("sim")),
            mapper.queryable(keyframe, serve("mapper")),
        ]
        with Bus(_as(certs, "goal_predictor", port)) as asker:
            assert _answers(asker, stats_sim) == {b"sim"}
            assert _answers(asker, keyframe) == {b"mapper"}
        assert set(asked) == {"sim", "mapper"}  # no spoofer was ever asked
        for q in (*spoof, *real):
            q.undeclare()


@needs_openssl
def test_a_spoofed_liveliness_token_is_not_seen(acl_router):
    """Presence is what the launcher and the demo wait for: an identity declares only its own
    ``alive/<name>``. A planner (or a stranger) claiming to be the sim is not seen; the
    planner's own token is."""
    certs, port = acl_router
    with (
        Bus(_as(certs, "planner", port)) as planner,
        Bus(_as(certs, "intruder", port)) as intruder,
        Bus(_as(certs, "operator", port)) as op,
    ):
        events: list[tuple[str, bool]] = []
        op.watch_liveliness(alive_pattern(), lambda key, up: events.append((key, up)))
        spoofed = [
            planner.declare_token(alive_key("robot0", "sim")),
            intruder.declare_token(alive_key("robot0", "sim")),
            intruder.declare_token(alive_key("robot0", "intruder")),
        ]
        own = planner.declare_token(alive_key("robot0", "planner"))
        wait_for(
            lambda: alive_key("robot0", "planner") in op.alive(alive_pattern()),
            timeout_s=15,
            what="the planner's own token",
        )
        time.sleep(0.5)
        assert op.alive(alive_pattern()) == [alive_key("robot0", "planner")]
        assert {k for k, up in events if up} == {alive_key("robot0", "planner")}
        for t in (*spoofed, own):
            t.undeclare()
