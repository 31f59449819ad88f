"""A Zenoh router hosted in a Python process (replaces ``zenohd`` for single-machine runs).

Consumes listen endpoints and, optionally, a Zenoh JSON5 router config (``LROGNAV_ZENOH_CONFIG``,
e.g. ``deploy/zenoh/router-tls-acl.json5``: TLS, access control, adminspace); produces a
router-mode session that routes pub/sub, queries, liveliness and shared memory between clients
and peers (no zenohd plugins). The file's listen endpoints stand unless endpoints are given;
with neither, the router listens on :data:`~lrognav.config.DEFAULT_ROUTER_ENDPOINT` (loopback),
never on Zenoh's own default of every interface.

A router this module configures itself (no file) that listens on loopback only opens its admin
space read-only, so any plain Zenoh session on the host can see the sessions, subscribers,
publishers and liveliness tokens (``get("@/**")``) without our tools; listening beyond loopback
it stays off (it would show the robot's whole graph to the network), and a file decides for
itself (``deploy/zenoh/router.json5`` opens it).
"""

from __future__ import annotations

import ipaddress
import os
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path

from lrognav.config import DEFAULT_ROUTER_ENDPOINT, BusConfig
from lrognav.topics import DEFAULT_ROBOT
from lrognav.transport.bus import Bus, listen_endpoints


def router_config_file(env: Mapping[str, str] | None = None) -> Path | None:
    """The router config named by ``LROGNAV_ZENOH_CONFIG`` (None when unset or empty)."""
    value = (os.environ if env is None else env).get("LROGNAV_ZENOH_CONFIG", "")
    return Path(value) if value else None


def is_loopback(endpoint: str) -> bool:
    """Whether a Zenoh endpoint (``tcp/127.0.0.1:7447``, ``tcp/[::1]:0``) is this host's only."""
    proto, _, addr = endpoint.partition("/")
    addr = addr.split("?", 1)[0].split("#", 1)[0]
    if proto.startswith("unixsock"):
        return True
    host = addr.rsplit(":", 1)[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a name: it may resolve anywhere


def _with_admin_space(cfg: BusConfig) -> BusConfig:
    on = cfg.zenoh_config_file is None and bool(cfg.listen) and all(map(is_loopback, cfg.listen))
    return replace(cfg, admin_space=on)


def router_config(
    listen: tuple[str, ...] | None = None,
    connect: tuple[str, ...] = (),
    robot: str = DEFAULT_ROBOT,
    config_file: Path | None = None,
) -> BusConfig:
    """The router's bus config; ``listen=None`` takes the file's endpoints, else the default.
    Without a file and on loopback only, its admin space is readable (see the module's text)."""
    cfg = BusConfig(
        mode="router",
        listen=tuple(listen or ()),
        connect=connect,
        robot=robot,
        zenoh_config_file=config_file,
    )
    if not cfg.listen and (config_file is None or not listen_endpoints(cfg)):
        cfg = BusConfig(
            mode="router",
            listen=(DEFAULT_ROUTER_ENDPOINT,),
            connect=connect,
            robot=robot,
            zenoh_config_file=config_file,
        )
    return _with_admin_space(cfg)


def effective_listen(
    listen: tuple[str, ...] | None = None, config_file: Path | None = None
) -> tuple[str, ...]:
    """Where :func:`host_router` will listen for these arguments."""
    return tuple(listen_endpoints(router_config(listen, config_file=config_file)))


def host_router(
    listen: tuple[str, ...] | None = None,
    connect: tuple[str, ...] = (),
    robot: str = DEFAULT_ROBOT,
    config_file: Path | None = None,
    *,
    env: Mapping[str, str] | None = None,
) -> Bus:
    """Open the router; close it (or use ``with``) to stop routing.

    ``config_file`` defaults to ``$LROGNAV_ZENOH_CONFIG``, so ``lrognav up`` hosts the router a
    deploy file describes.
    """
    if config_file is None:
        config_file = router_config_file(env)
    return Bus(router_config(listen, connect, robot, config_file))
