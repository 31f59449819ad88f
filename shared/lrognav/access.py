"""Who may publish what: the access-control table of a TLS router, from the topic table.

Consumes :mod:`lrognav.topics`; produces :data:`PUBLISHES` (identity -> topics it may put) and
:func:`access_control`, the ``access_control`` block of a Zenoh 1.x router config
(``deploy/zenoh/router-tls-acl.json5`` is this block with TLS around it; a test keeps the two
equal). An identity is the common name (CN) of the client certificate a process connects with,
one per service (``lrognav certs`` makes them).

The rules, default deny:
- every identity may subscribe to, query the counters of and watch the presence of anything
  under ``lrognav/``, and the router delivers samples, replies and tokens to it;
- an identity may put only the topics listed for it, declare only its own liveliness token and
  stats queryable (the sim also ``sim/reset``), and only the operator may reset the sim;
- **an identity learns of subscribers only on keys it may put** (``declare_subscriber`` egress).
  A refused publisher therefore never sees a match: Zenoh drops a denied put at the router
  silently (a put has no reply), so "no matching subscriber" is the one signal a client gets,
  and ``lrognav pub`` reports it as "refused or unheard" instead of "published 1".

Pure data: nothing here imports Zenoh.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

from lrognav.topics import ALIVE, MAP_KEYFRAME, ROOT, SIM_RESET, STATS, topic

# identity (certificate CN) -> topic names it may put. The planner alone commands the base;
# the ROS 2 bridge's /cmd_vel teleop is deliberately not here: a second commander on cmd/* is
# what the list exists to stop (grant it by adding "cmd/vel" to ros2_bridge, knowingly).
PUBLISHES: Mapping[str, tuple[str, ...]] = MappingProxyType(
    {
        "sim": ("sensor/rgbd", "sensor/odom", "sim/semantic", "task/goal", "episode/status"),
        # The camera plays the sim's judge too (services/camera/README.md).
        "camera": ("sensor/rgbd", "sim/semantic", "task/goal", "episode/status"),
        "kobuki": ("sensor/odom", "sensor/base", "sensor/base_event"),
        "perception": ("perception/semantic",),
        "room_clip": ("perception/room",),
        "mapper": ("map/semantic", "map/delta"),
        "goal_predictor": ("goal/long_term", "goal/potentials"),
        "planner": ("cmd/action", "cmd/vel"),
        "recorder": (),
        "ros2_bridge": ("task/goal",),
        "operator": ("task/goal",),  # `lrognav pub`, evaluation and demo tools
    }
)
# Request/response endpoints: identity -> (queryables it may declare, endpoints it may ask).
# The mapper answers the whole map to a consumer that missed a delta (lrognav.mapping.delta).
QUERYABLES: Mapping[str, tuple[str, ...]] = MappingProxyType(
    {"sim": (SIM_RESET,), "camera": (SIM_RESET,), "mapper": (MAP_KEYFRAME,)}
)
ASKS: Mapping[str, tuple[str, ...]] = MappingProxyType(
    {
        "operator": (SIM_RESET,),
        "goal_predictor": (MAP_KEYFRAME,),
        "planner": (MAP_KEYFRAME,),
    }
)


def any_robot(name: str) -> str:
    """``name`` under every robot (``lrognav/*/<name>``): the ACL is the same for each."""
    return f"{ROOT}/*/{name}"


def may_put(identity: str, topic_name: str) -> bool:
    return topic_name in PUBLISHES.get(identity, ())


def _rule(rid: str, messages: list[str], flow: str, keys: list[str]) -> dict[str, Any]:
    return {
        "id": rid,
        "messages": messages,
        "flows": [flow],
        "permission": "allow",
        "key_exprs": keys,
    }


def access_control() -> dict[str, Any]:
    """The router's ``access_control`` block (JSON-able)."""
    for names in PUBLISHES.values():
        for name in names:
            topic(name)  # an unknown topic here is a bug, not a silent no-op rule
    everything = [f"{ROOT}/**"]
    rules = [
        _rule(
            "observe",
            ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
            "ingress",
            everything,
        ),
        _rule("ask-stats", ["query"], "ingress", [any_robot(f"{STATS}/*")]),
        _rule(
            "deliver",
            ["put", "delete", "reply", "liveliness_token", "query", "declare_queryable"],
            "egress",
            everything,
        ),
    ]
    subjects = []
    policies = [{"id": "everyone", "rules": ["observe", "ask-stats", "deliver"], "subjects": []}]
    for identity in PUBLISHES:
        subjects.append({"id": identity, "cert_common_names": [identity]})
        policies[0]["subjects"].append(identity)
        own = []
        puts = [any_robot(n) for n in PUBLISHES[identity]]
        if puts:
            rules.append(_rule(f"{identity}-put", ["put", "delete"], "ingress", puts))
            # Matching status only for what it may put: a refused put is then visible as
            # "no subscriber" to the publisher (see the module docstring).
            rules.append(_rule(f"{identity}-match", ["declare_subscriber"], "egress", puts))
            own += [f"{identity}-put", f"{identity}-match"]
        queryables = [any_robot(f"{STATS}/{identity}")]
        queryables += [any_robot(q) for q in QUERYABLES.get(identity, ())]
        rules.append(
            _rule(f"{identity}-serve", ["declare_queryable", "reply"], "ingress", queryables)
        )
        rules.append(
            _rule(
                f"{identity}-presence",
                ["liveliness_token"],
                "ingress",
                [any_robot(f"{ALIVE}/{identity}")],
            )
        )
        own += [f"{identity}-serve", f"{identity}-presence"]
        if asks := ASKS.get(identity):
            rules.append(
                _rule(f"{identity}-ask", ["query"], "ingress", [any_robot(a) for a in asks])
            )
            own.append(f"{identity}-ask")
        policies.append({"id": identity, "rules": own, "subjects": [identity]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }
