"""The one table of key expressions: ``lrognav/<robot>/<topic>``, message types, expected rates.

Consumes nothing; produces :data:`TOPICS` (every pub/sub topic with its message type, expected
rate and wire settings), the key builders for liveliness tokens, stats and query endpoints, and
the parser that turns a key back into (robot, topic). Publishing, monitoring, recording, docs and
tests all read this table; nothing else spells a key.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

from lrognav import messages as m
from lrognav.codec import ArrayCodec

ROOT = "lrognav"
DEFAULT_ROBOT = "robot0"
ALIVE = "alive"
STATS = "stats"

_CHUNK = re.compile(r"^[A-Za-z0-9_\-]+$")


def check_name(value: str, what: str) -> str:
    """A robot or service name must be one plain key chunk (no ``/``, wildcards or ``$``)."""
    if not _CHUNK.match(value):
        raise ValueError(
            f"{what} {value!r} must be letters, digits, '_' or '-' (it becomes one key chunk)"
        )
    return value


_MIB = 1024 * 1024
# A message without arrays is a few hundred bytes; 64 KiB leaves room for long names and lists.
SMALL_MAX_BYTES = 64 * 1024
# Frames up to 1280x720 (RGB-D 6.5 MB; labels 0.9 MB); maps up to 20 x 640 x 640 cells as
# float32 (31 MiB; the default 480 x 480 map is 18 MB as float32, 4.6 MB as uint8).
FRAME_MAX_BYTES = 8 * _MIB
LABELS_MAX_BYTES = 2 * _MIB
MAP_MAX_BYTES = 32 * _MIB
DELTA_MAX_BYTES = 16 * _MIB


@dataclass(frozen=True)
class Topic:
    """One pub/sub topic.

    ``rate_hz``: the rate every healthy publisher keeps at least, measured on a short run of
    each profile (tests/tools/test_measured_rates.py; None for event topics, which are never
    stale). ``codecs``: per array field, the encoding that pays on a typical link (measured in
    ``benchmarks/bus.py``). ``large``: payloads big enough to go through shared memory on one
    host. ``droppable``: a newer sample supersedes an older one, so under congestion the
    publisher may drop rather than block (never for commands and task messages).
    ``per_frame``: one sample per camera frame, so under lock-step (the sim waits for each
    action) its rate is the stack's pace, not a health signal. ``capture_stamp``: ``stamp_ns``
    is when the data was captured, so arrival minus stamp is a latency (``task/goal`` carries
    its episode's first stamp instead, to name the episode). ``max_bytes``: the most a payload
    may hold, on the wire and decoded (all its arrays together); more is refused unallocated
    and counted (``refused`` in ``lrognav stats``), so a small compressed bomb cannot grow a
    subscriber by gigabytes.
    """

    name: str
    message: type[m.Message]
    rate_hz: float | None
    description: str
    codecs: Mapping[str, ArrayCodec] = field(default_factory=dict)
    large: bool = False
    droppable: bool = True
    per_frame: bool = False
    capture_stamp: bool = True
    max_bytes: int = SMALL_MAX_BYTES

    def key(self, robot: str = DEFAULT_ROBOT) -> str:
        return f"{ROOT}/{check_name(robot, 'robot')}/{self.name}"

    @property
    def stale_after_s(self) -> float | None:
        """A topic with no sample for this long is stale (openpilot's 10x-period rule)."""
        return None if self.rate_hz is None else 10.0 / self.rate_hz


_PNG = ArrayCodec("png", level=1)
_ZLIB = ArrayCodec("zlib", level=1)

TOPICS: tuple[Topic, ...] = (
    Topic(
        "sensor/rgbd",
        m.RgbdFrame,
        10.0,
        "RGB-D frame with its capture pose",
        large=True,
        per_frame=True,
        max_bytes=FRAME_MAX_BYTES,
    ),
    # The Kobuki streams a feedback packet every 20 ms and the bridge publishes odometry for
    # each (as kobuki_ros does); the sim, one per frame. The rate is the slower one's.
    Topic(
        "sensor/odom",
        m.Odometry,
        10.0,
        "base odometry pose and velocities (Kobuki: 50 Hz, every feedback packet; sim: per frame)",
        per_frame=True,
    ),
    Topic("sensor/base", m.BaseState, 10.0, "bumpers, cliffs, wheel drops, battery"),
    Topic(
        "sensor/base_event",
        m.BaseEvent,
        None,
        "safety and watchdog stops, link loss",
        droppable=False,
    ),
    Topic(
        "perception/semantic",
        m.SemanticFrame,
        10.0,
        "per-pixel object labels for a frame",
        codecs={"labels": _PNG},
        per_frame=True,
        max_bytes=LABELS_MAX_BYTES,
    ),
    Topic("perception/room", m.RoomBelief, 2.0, "top-k room categories the camera sees"),
    Topic(
        "map/semantic",
        m.SemanticMap,
        10.0,
        "allocentric semantic map (SemExp channels)",
        codecs={"channels": _ZLIB},
        large=True,
        per_frame=True,
        max_bytes=MAP_MAX_BYTES,
    ),
    Topic(
        "map/delta",
        m.SemanticMapDelta,
        10.0,
        "what each frame changed in the semantic map, with periodic keyframes "
        "(the stack's map input; the whole map on map/keyframe)",
        codecs={"values": _ZLIB},
        large=True,
        per_frame=True,
        max_bytes=DELTA_MAX_BYTES,
    ),
    Topic(
        "goal/potentials",
        m.Potentials,
        None,
        "potential maps behind the long-term goal",
        codecs={"values": _ZLIB},
        large=True,
        max_bytes=MAP_MAX_BYTES,
    ),
    Topic("goal/long_term", m.LongTermGoal, None, "long-term goal cell and world position"),
    Topic("cmd/action", m.ActionCommand, None, "discrete action for a frame", droppable=False),
    Topic("cmd/vel", m.VelocityCommand, 10.0, "body velocity command", droppable=False),
    Topic(
        "task/goal",
        m.TaskGoal,
        None,
        "object category to find",
        droppable=False,
        capture_stamp=False,
    ),
    Topic(
        "episode/status",
        m.EpisodeStatus,
        1.0,
        "episode progress and metrics, each second and when the episode starts or ends "
        "(lock-step: after every step too)",
        droppable=False,
    ),
    Topic(
        "sim/semantic",
        m.SemanticFrame,
        10.0,
        "simulator ground-truth labels and true room for a frame (input of the gt backends)",
        codecs={"labels": _PNG},
        per_frame=True,
        max_bytes=LABELS_MAX_BYTES,
    ),
)

# Request/response endpoints (queryables), named here so nothing else spells them.
SIM_RESET = "sim/reset"  # SimReset -> SimResetReply
MAP_KEYFRAME = "map/keyframe"  # (empty) -> SemanticMapDelta keyframe of the mapper's current map

_BY_NAME: Mapping[str, Topic] = MappingProxyType({t.name: t for t in TOPICS})


def topic(name: str) -> Topic:
    """The topic called ``name`` (e.g. ``sensor/rgbd``); a clear error lists the known ones."""
    try:
        return _BY_NAME[name]
    except KeyError:
        known = ", ".join(_BY_NAME)
        raise KeyError(f"unknown topic {name!r}; known topics: {known}") from None


def robot_prefix(robot: str = DEFAULT_ROBOT) -> str:
    return f"{ROOT}/{check_name(robot, 'robot')}"


def all_keys(robot: str = DEFAULT_ROBOT) -> str:
    """Every sample of one robot: ``lrognav/<robot>/**``."""
    return f"{robot_prefix(robot)}/**"


def alive_key(robot: str, service: str) -> str:
    """The liveliness token a running service declares."""
    return f"{robot_prefix(robot)}/{ALIVE}/{check_name(service, 'service')}"


def alive_pattern(robot: str = "*") -> str:
    robot_part = "*" if robot == "*" else check_name(robot, "robot")
    return f"{ROOT}/{robot_part}/{ALIVE}/*"


def stats_key(robot: str, service: str) -> str:
    """The queryable that answers a service's counters (a ServiceStats message)."""
    return f"{robot_prefix(robot)}/{STATS}/{check_name(service, 'service')}"


def stats_pattern(robot: str = "*") -> str:
    robot_part = "*" if robot == "*" else check_name(robot, "robot")
    return f"{ROOT}/{robot_part}/{STATS}/*"


def query_key(robot: str, name: str) -> str:
    """A request/response endpoint, e.g. ``sim/reset``; its owner documents the payloads."""
    return f"{robot_prefix(robot)}/{name}"


@dataclass(frozen=True)
class ParsedKey:
    robot: str
    name: str  # the part after the robot: a topic name, alive/<svc>, stats/<svc>, ...
    topic: Topic | None


def parse_key(key: str) -> ParsedKey | None:
    """Split ``lrognav/<robot>/<rest>``; None for keys outside the lrognav space."""
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        return None
    rest = "/".join(parts[2:])
    return ParsedKey(robot=parts[1], name=rest, topic=_BY_NAME.get(rest))


def format_bytes(n: int) -> str:
    """A cap as the table shows it: ``64 KiB``, ``8 MiB``."""
    for unit, size in (("MiB", _MIB), ("KiB", 1024)):
        if n >= size and n % size == 0:
            return f"{n // size} {unit}"
    return f"{n} B"


def markdown_table(robot: str = "<robot>") -> str:
    """The topic table as Markdown (README and ``lrognav topics --markdown``)."""
    rows = [
        "| key | message | rate (Hz) | wire | cap | what |",
        "|---|---|---|---|---|---|",
    ]
    for t in TOPICS:
        rate = "event" if t.rate_hz is None else f"{t.rate_hz:g}"
        wire = ", ".join(f"{f}: {c.encoding}" for f, c in t.codecs.items()) or "raw"
        if t.large:
            wire += ", shm"
        rows.append(
            f"| `{ROOT}/{robot}/{t.name}` | `{t.message.schema_id()}` | {rate} | {wire} | {format_bytes(t.max_bytes)} | {t.description} |"
        )
    rows.append(
        f"| `{ROOT}/{robot}/{ALIVE}/<service>` | liveliness token | - | - | - | service is up |"
    )
    rows.append(
        f"| `{ROOT}/{robot}/{STATS}/<service>` | queryable -> `{m.ServiceStats.schema_id()}` | - | - | - | service counters |"
    )
    return "\n".join(rows)
