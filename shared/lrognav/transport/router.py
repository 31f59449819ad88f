"""A Zenoh router hosted in a Python process (replaces ``zenohd`` for single-machine runs).

Consumes listen endpoints; produces a router-mode session that routes pub/sub, queries,
liveliness and shared memory between clients and peers (no zenohd plugins).
"""

from __future__ import annotations

from lrognav.config import DEFAULT_ROUTER_ENDPOINT, BusConfig
from lrognav.topics import DEFAULT_ROBOT
from lrognav.transport.bus import Bus


def router_config(
    listen: tuple[str, ...] = (DEFAULT_ROUTER_ENDPOINT,),
    connect: tuple[str, ...] = (),
    robot: str = DEFAULT_ROBOT,
) -> BusConfig:
    return BusConfig(mode="router", listen=listen, connect=connect, robot=robot)


def host_router(
    listen: tuple[str, ...] = (DEFAULT_ROUTER_ENDPOINT,),
    connect: tuple[str, ...] = (),
    robot: str = DEFAULT_ROBOT,
) -> Bus:
    """Open the router; close it (or use ``with``) to stop routing."""
    return Bus(router_config(listen, connect, robot))
