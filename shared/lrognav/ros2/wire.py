"""rmw_zenoh's wire format: data keys, liveliness tokens, QoS chunks, GIDs and attachments.

Consumes a ROS distribution, a domain id, a node's namespace and name, and topic names and
types; produces the strings and bytes an rmw_zenoh node puts on Zenoh (specs/kobuki_ros.md §C.1,
read from ros2/rmw_zenoh ``liveliness_utils.cpp``, ``attachment_helpers.cpp``, ``qos.cpp``).
This module spells every rmw_zenoh key; it knows nothing of Zenoh itself (the session id comes in
as a string), so the service's transport declares what this module names.

Keys (a different key space from ``lrognav/<robot>/...``, which only ``topics.py`` spells)::

    data:     <domain>/<fq topic without the outer '/'>/<pkg>::msg::dds_::<Type>_/<type hash>
    node:     @ros2_lv/<domain>/<zid>/<node id>/<node id>/NN/<enclave>/<namespace>/<node>
    endpoint: @ros2_lv/<domain>/<zid>/<node id>/<entity id>/MP|MS/<enclave>/<namespace>/<node>/
              <topic>/<dds type>/<type hash>/<qos>

In tokens every name is "mangled" ('/' becomes '%'). Jazzy puts the REP-2016 ``RIHS01_`` hash of
the type in both; Humble has no type hashes and puts ``TypeHashNotSupported``, so the two
distributions never match each other's keys.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Callable
from dataclasses import dataclass, replace
from enum import IntEnum, StrEnum

import xxhash

from lrognav.errors import LrognavError

ADMIN_SPACE = "@ros2_lv"
HUMBLE_TYPE_HASH = "TypeHashNotSupported"
NODE_KIND = "NN"
PUBLISHER_KIND = "MP"
SUBSCRIPTION_KIND = "MS"
MAX_DOMAIN_ID = 232  # ROS 2's limit (REP 2005 / rcl's RCL_DOMAIN_ID_MAX)

# sequence number int64 LE, source timestamp int64 LE (ns since the epoch), then the GID as a
# zenoh-ext byte sequence: a LEB128 length (16 fits one byte) and 16 bytes.
ATTACHMENT_SIZE = 33
_ATTACHMENT = struct.Struct("<qqB16s")
GID_SIZE = 16

_NAME_TOKEN = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


class Distro(StrEnum):
    """The ROS 2 distributions whose rmw_zenoh key forms the bridge speaks."""

    HUMBLE = "humble"
    JAZZY = "jazzy"


# ---- QoS ----------------------------------------------------------------------------------


class Reliability(IntEnum):  # rmw_qos_reliability_policy_e values
    RELIABLE = 1
    BEST_EFFORT = 2


class Durability(IntEnum):  # rmw_qos_durability_policy_e values
    TRANSIENT_LOCAL = 1
    VOLATILE = 2


class History(IntEnum):  # rmw_qos_history_policy_e values
    KEEP_LAST = 1
    KEEP_ALL = 2


@dataclass(frozen=True)
class QoS:
    """The QoS of one endpoint. Deadline, lifespan and liveliness stay at rmw_zenoh's defaults
    (infinite, automatic): nothing the bridge does depends on them."""

    reliability: Reliability = Reliability.RELIABLE
    durability: Durability = Durability.VOLATILE
    history: History = History.KEEP_LAST
    depth: int = 42  # RMW_ZENOH_DEFAULT_HISTORY_DEPTH

    def __post_init__(self) -> None:
        if self.depth < 0:
            raise ValueError(f"QoS depth must be >= 0, got {self.depth}")

    def chunk(self) -> str:
        """The token's QoS chunk ``R:D:H,depth:DLs,DLns:LSs,LSns:LV,LLs,LLns``; a field equal to
        rmw_zenoh's default is left empty (``qos_to_keyexpr``)."""

        def field(value: int, default: int) -> str:
            return "" if value == default else str(int(value))

        d = DEFAULT_QOS
        return (
            f"{field(self.reliability, d.reliability)}:"
            f"{field(self.durability, d.durability)}:"
            f"{field(self.history, d.history)},{field(self.depth, d.depth)}"
            ":,:,:,,"  # deadline, lifespan, liveliness: defaults
        )


DEFAULT_QOS = QoS()
SENSOR_DATA_QOS = QoS(reliability=Reliability.BEST_EFFORT, depth=5)  # rmw_qos_profile_sensor_data
# "Latched": what tf2's static broadcaster and Nav2's map_server offer (reliable, transient local,
# keep-last 1), so a late subscriber gets the last sample from the publisher's cache.
LATCHED_QOS = QoS(durability=Durability.TRANSIENT_LOCAL, depth=1)

_QOS_WORDS: dict[str, Callable[[QoS], QoS]] = {
    "reliable": lambda q: replace(q, reliability=Reliability.RELIABLE),
    "best_effort": lambda q: replace(q, reliability=Reliability.BEST_EFFORT),
    "volatile": lambda q: replace(q, durability=Durability.VOLATILE),
    "transient_local": lambda q: replace(q, durability=Durability.TRANSIENT_LOCAL),
    "keep_last": lambda q: replace(q, history=History.KEEP_LAST),
    "keep_all": lambda q: replace(q, history=History.KEEP_ALL),
    "sensor_data": lambda q: SENSOR_DATA_QOS,
    "latched": lambda q: LATCHED_QOS,
    "default": lambda q: DEFAULT_QOS,
}


def parse_qos(text: str, base: QoS = DEFAULT_QOS) -> QoS:
    """``best_effort/5``, ``sensor_data``, ``reliable/transient_local/1``: words applied left to
    right over ``base``; a number is the depth."""
    qos = base
    for word in (w.strip().lower() for w in text.split("/")):
        if word.isdigit():
            qos = replace(qos, depth=int(word))
        elif word in _QOS_WORDS:
            qos = _QOS_WORDS[word](qos)
        else:
            known = ", ".join([*_QOS_WORDS, "<depth>"])
            raise ValueError(f"unknown QoS word {word!r} in {text!r}; expected one of {known}")
    return qos


def parse_qos_overrides(entries: tuple[str, ...]) -> dict[str, QoS]:
    """``("camera/color/image_raw=sensor_data", "odom=best_effort/10")`` -> {topic: QoS}."""
    out = {}
    for entry in entries:
        topic_name, sep, spec = entry.partition("=")
        if not sep or not topic_name.strip() or not spec.strip():
            raise ValueError(
                f"QoS override {entry!r} must look like TOPIC=WORDS, e.g. odom=best_effort/5"
            )
        out[topic_name.strip().strip("/")] = parse_qos(spec)
    return out


# ---- names --------------------------------------------------------------------------------


def check_namespace(namespace: str) -> str:
    """An absolute ROS namespace: ``/`` or ``/a/b`` (REP 144 tokens, no trailing slash)."""
    if namespace == "/":
        return namespace
    parts = namespace.split("/")
    if not namespace.startswith("/") or not all(_NAME_TOKEN.match(p) for p in parts[1:]):
        raise ValueError(
            f"namespace {namespace!r} must be '/' or '/'-separated names of letters, digits "
            "and '_' starting with '/', e.g. /robot1"
        )
    return namespace


def check_node_name(name: str) -> str:
    if not _NAME_TOKEN.match(name):
        raise ValueError(f"node name {name!r} must be letters, digits and '_' (not first a digit)")
    return name


def check_domain_id(domain_id: int) -> int:
    if not 0 <= domain_id <= MAX_DOMAIN_ID:
        raise ValueError(f"ROS domain id must be in 0..{MAX_DOMAIN_ID}, got {domain_id}")
    return domain_id


def resolve_topic(name: str, namespace: str = "/") -> str:
    """The fully qualified name: an absolute name stays, a relative one joins the namespace."""
    prefix = "" if namespace == "/" else namespace
    full = name if name.startswith("/") else f"{prefix}/{name}"
    parts = full.split("/")[1:]
    if not parts or not all(_NAME_TOKEN.match(p) for p in parts):
        raise ValueError(f"topic name {name!r} (in {namespace!r}) is not a valid ROS name")
    return full


def mangle(name: str) -> str:
    """rmw_zenoh's mangling for token chunks: '/' becomes '%', so ``/`` is ``%``."""
    return name.replace("/", "%")


def dds_type_name(ros_type: str) -> str:
    """``geometry_msgs/msg/Twist`` -> ``geometry_msgs::msg::dds_::Twist_``."""
    parts = ros_type.split("/")
    if len(parts) != 3 or parts[1] not in ("msg", "srv") or not all(parts):
        raise ValueError(f"expected a type like pkg/msg/Type, got {ros_type!r}")
    pkg, kind, name = parts
    return f"{pkg}::{kind}::dds_::{name}_"


# ---- the graph: one node and its endpoints ------------------------------------------------


@dataclass(frozen=True)
class Endpoint:
    """One publisher or subscription, with every string and byte rmw_zenoh derives from it."""

    topic: str  # fully qualified, e.g. /odom
    ros_type: str  # e.g. nav_msgs/msg/Odometry
    type_hash: str
    kind: str  # PUBLISHER_KIND or SUBSCRIPTION_KIND
    qos: QoS
    key: str  # the data key expression
    token: str  # the liveliness token
    gid: bytes  # 16 bytes, the publisher's id in every attachment


@dataclass(frozen=True)
class RosNode:
    """A ROS node as rmw_zenoh advertises it. ``zid`` is the Zenoh session id as Zenoh prints
    it (32 hex digits); ``node_id`` and the entity ids are counters within the session, as
    rmw_zenoh's context hands them out (the node takes the first)."""

    distro: Distro
    domain_id: int
    namespace: str
    name: str
    zid: str
    node_id: int = 0
    enclave: str = "/"

    def __post_init__(self) -> None:
        check_domain_id(self.domain_id)
        check_namespace(self.namespace)
        check_node_name(self.name)
        if not re.fullmatch(r"[0-9a-f]+", self.zid):
            raise ValueError(f"zid {self.zid!r} must be lowercase hex, as Zenoh prints it")

    @property
    def token(self) -> str:
        return (
            f"{ADMIN_SPACE}/{self.domain_id}/{self.zid}/{self.node_id}/{self.node_id}/{NODE_KIND}/"
            f"{mangle(self.enclave)}/{mangle(self.namespace)}/{self.name}"
        )

    def endpoint(
        self, entity_id: int, kind: str, topic_name: str, ros_type: str, type_hash: str, qos: QoS
    ) -> Endpoint:
        """A publisher (``MP``) or subscription (``MS``) of this node on ``topic_name``
        (resolved against the node's namespace). ``type_hash`` is the Jazzy ``RIHS01_`` hash;
        on Humble it is replaced by ``TypeHashNotSupported``."""
        if kind not in (PUBLISHER_KIND, SUBSCRIPTION_KIND):
            raise ValueError(f"kind must be {PUBLISHER_KIND} or {SUBSCRIPTION_KIND}, got {kind!r}")
        if entity_id == self.node_id:
            raise ValueError("an endpoint needs an entity id of its own, not the node's")
        fq = resolve_topic(topic_name, self.namespace)
        hash_part = HUMBLE_TYPE_HASH if self.distro == Distro.HUMBLE else type_hash
        if self.distro == Distro.JAZZY and not re.fullmatch(r"RIHS01_[0-9a-f]{64}", type_hash):
            raise ValueError(f"Jazzy needs a RIHS01 type hash for {ros_type}, got {type_hash!r}")
        dds = dds_type_name(ros_type)
        key = f"{self.domain_id}/{fq.strip('/')}/{dds}/{hash_part}"
        token = (
            f"{ADMIN_SPACE}/{self.domain_id}/{self.zid}/{self.node_id}/{entity_id}/{kind}/"
            f"{mangle(self.enclave)}/{mangle(self.namespace)}/{self.name}/"
            f"{mangle(fq)}/{dds}/{hash_part}/{qos.chunk()}"
        )
        return Endpoint(fq, ros_type, hash_part, kind, qos, key, token, gid_of(token))


def graph_pattern(domain_id: int) -> str:
    """What rmw_zenoh's graph cache watches: every token of a domain."""
    return f"{ADMIN_SPACE}/{check_domain_id(domain_id)}/**"


def gid_of(token: str) -> bytes:
    """rmw_zenoh's GID: XXH3-128 of the token string, stored as low64 then high64, each
    little-endian (so ``ros2 topic info -v`` shows the GID a native node would have)."""
    return xxhash.xxh3_128_intdigest(token.encode()).to_bytes(GID_SIZE, "little")


# ---- attachments --------------------------------------------------------------------------


class AttachmentError(LrognavError, ValueError):
    """A sample's attachment is missing or not rmw_zenoh's 33 bytes."""


@dataclass(frozen=True)
class Attachment:
    """What every rmw_zenoh sample carries beside its CDR payload. A subscriber drops samples
    without one ("Unable to obtain attachment"), so every put needs it."""

    sequence_number: int
    source_timestamp_ns: int
    gid: bytes

    def __post_init__(self) -> None:
        if len(self.gid) != GID_SIZE:
            raise AttachmentError(f"a GID is {GID_SIZE} bytes, got {len(self.gid)}")

    def encode(self) -> bytes:
        return _ATTACHMENT.pack(
            self.sequence_number, self.source_timestamp_ns, GID_SIZE, bytes(self.gid)
        )

    @classmethod
    def decode(cls, data: bytes | None) -> Attachment:
        if data is None:
            raise AttachmentError("the sample has no attachment")
        if len(data) != ATTACHMENT_SIZE:
            raise AttachmentError(
                f"an rmw_zenoh attachment is {ATTACHMENT_SIZE} bytes, got {len(data)}"
            )
        seq, stamp_ns, gid_len, gid = _ATTACHMENT.unpack(data)
        if gid_len != GID_SIZE:
            raise AttachmentError(f"the attachment's GID length byte is {gid_len}, not {GID_SIZE}")
        if seq < 0:
            raise AttachmentError(f"negative sequence number {seq}")
        return cls(seq, stamp_ns, gid)
