"""A Zenoh router hosted in a Python process (replaces ``zenohd`` for single-machine runs).

Consumes listen endpoints and, optionally, a Zenoh JSON5 router config (``LROGNAV_ZENOH_CONFIG``,
e.g. ``deploy/zenoh/router-tls-acl.json5``: TLS, access control, adminspace); produces a
router-mode session that routes pub/sub, queries, liveliness and shared memory between clients
and peers (no zenohd plugins). The file's listen endpoints stand unless endpoints are given;
with neither, the router listens on :data:`~lrognav.config.DEFAULT_ROUTER_ENDPOINT` (loopback),
never on Zenoh's own default of every interface.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

from lrognav.config import DEFAULT_ROUTER_ENDPOINT, BusConfig
from lrognav.topics import DEFAULT_ROBOT
from lrognav.transport.bus import Bus, listen_endpoints


def router_config_file(env: Mapping[str, str] | None = None) -> Path | None:
    """The router config named by ``LROGNAV_ZENOH_CONFIG`` (None when unset or empty)."""
    value = (os.environ if env is None else env).get("LROGNAV_ZENOH_CONFIG", "")
    return Path(value) if value else None


def router_config(
    listen: tuple[str, ...] | None = None,
    connect: tuple[str, ...] = (),
    robot: str = DEFAULT_ROBOT,
    config_file: Path | None = None,
) -> BusConfig:
    """The router's bus config; ``listen=None`` takes the file's endpoints, else the default."""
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
    return cfg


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
