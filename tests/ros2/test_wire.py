"""Golden tests of rmw_zenoh's wire format (specs/kobuki_ros.md §C.1): data keys, liveliness
tokens, QoS chunks, GIDs and attachments, for every bridge topic and both distributions.

The expected strings are written out here by hand from the spec's templates and worked examples,
not built with the code under test; the type hashes are the published RIHS01 values (the spec's
table, and the same values that ``ros2 topic info -v`` prints on Jazzy).
"""

from __future__ import annotations

import struct

import pytest
import xxhash
import zenoh
import zenoh.ext as zext

from lrognav.ros2 import bridge
from lrognav.ros2.convert import RosCodec
from lrognav.ros2.wire import (
    Attachment,
    AttachmentError,
    Distro,
    QoS,
    Reliability,
    RosNode,
    gid_of,
    graph_pattern,
    parse_qos,
    parse_qos_overrides,
    resolve_topic,
)

ZID = "5d8a1e7b0c3f4a2e9b6d1c0f8e7a6b5c"

HASH = {
    "nav_msgs/msg/Odometry": "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
    "tf2_msgs/msg/TFMessage": "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
    "sensor_msgs/msg/Image": "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47",
    "sensor_msgs/msg/CameraInfo": "RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275",
    "nav_msgs/msg/OccupancyGrid": "RIHS01_8d348150c12913a31ee0ec170fbf25089e4745d17035792a1ba94d6f0bc0cfc7",
    "geometry_msgs/msg/PoseStamped": "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
    "std_msgs/msg/String": "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    "geometry_msgs/msg/Twist": "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
}

# (relative topic, DDS type, hash key, kind, entity id) in the bridge's table order.
GOLDEN = [
    ("odom", "nav_msgs::msg::dds_::Odometry_", "nav_msgs/msg/Odometry", "MP", 1),
    ("tf", "tf2_msgs::msg::dds_::TFMessage_", "tf2_msgs/msg/TFMessage", "MP", 2),
    ("camera/color/image_raw", "sensor_msgs::msg::dds_::Image_", "sensor_msgs/msg/Image", "MP", 3),
    ("camera/depth/image_raw", "sensor_msgs::msg::dds_::Image_", "sensor_msgs/msg/Image", "MP", 4),
    (
        "camera/color/camera_info",
        "sensor_msgs::msg::dds_::CameraInfo_",
        "sensor_msgs/msg/CameraInfo",
        "MP",
        5,
    ),
    ("lrognav/map", "nav_msgs::msg::dds_::OccupancyGrid_", "nav_msgs/msg/OccupancyGrid", "MP", 6),
    (
        "lrognav/goal",
        "geometry_msgs::msg::dds_::PoseStamped_",
        "geometry_msgs/msg/PoseStamped",
        "MP",
        7,
    ),
    ("lrognav/status", "std_msgs::msg::dds_::String_", "std_msgs/msg/String", "MP", 8),
    ("cmd_vel", "geometry_msgs::msg::dds_::Twist_", "geometry_msgs/msg/Twist", "MS", 9),
    ("lrognav/target", "std_msgs::msg::dds_::String_", "std_msgs/msg/String", "MS", 10),
    ("tf_static", "tf2_msgs::msg::dds_::TFMessage_", "tf2_msgs/msg/TFMessage", "MP", 11),
]
LATCHED = {"lrognav/map", "tf_static"}  # transient local, keep-last 1: chunk ":1:,1:,:,:,,"


def _chunk(name: str) -> str:
    return ":1:,1:,:,:,," if name in LATCHED else "::,:,:,:,,"


def test_the_golden_table_is_the_bridge_table():
    assert [(t.name, t.ros_type, t.kind) for t in bridge.TOPICS] == [
        (name, ros_type, kind) for name, _, ros_type, kind, _ in GOLDEN
    ]


@pytest.mark.parametrize("distro", list(Distro))
def test_rosbags_type_hashes_are_the_published_ones(distro):
    codec = RosCodec(distro)
    for ros_type, expected in HASH.items():
        assert codec.type_hash(ros_type) == expected, ros_type


@pytest.mark.parametrize("row", GOLDEN, ids=[g[0] for g in GOLDEN])
def test_jazzy_keys_and_tokens_at_the_root_namespace(row):
    name, dds, ros_type, kind, entity = row
    node = RosNode(Distro.JAZZY, 0, "/", "lrognav_bridge", ZID)
    ep = bridge.endpoints(node, RosCodec(Distro.JAZZY))[name]
    h = HASH[ros_type]
    assert ep.key == f"0/{name}/{dds}/{h}"
    mangled = "%" + name.replace("/", "%")
    assert ep.token == (
        f"@ros2_lv/0/{ZID}/0/{entity}/{kind}/%/%/lrognav_bridge/{mangled}/{dds}/{h}/{_chunk(name)}"
    )
    assert node.token == f"@ros2_lv/0/{ZID}/0/0/NN/%/%/lrognav_bridge"


@pytest.mark.parametrize("row", GOLDEN, ids=[g[0] for g in GOLDEN])
def test_humble_keys_and_tokens_in_a_namespace_and_domain(row):
    name, dds, _, kind, entity = row
    node = RosNode(Distro.HUMBLE, 7, "/robot1", "lrognav_bridge", ZID)
    ep = bridge.endpoints(node, RosCodec(Distro.HUMBLE))[name]
    assert ep.key == f"7/robot1/{name}/{dds}/TypeHashNotSupported"
    mangled = "%robot1%" + name.replace("/", "%")
    assert ep.token == (
        f"@ros2_lv/7/{ZID}/0/{entity}/{kind}/%/%robot1/lrognav_bridge/{mangled}/{dds}"
        f"/TypeHashNotSupported/{_chunk(name)}"
    )
    assert node.token == f"@ros2_lv/7/{ZID}/0/0/NN/%/%robot1/lrognav_bridge"


def test_spec_worked_examples():
    node = RosNode(Distro.JAZZY, 0, "/", "teleop", ZID)
    twist = node.endpoint(
        1,
        "MS",
        "/cmd_vel",
        "geometry_msgs/msg/Twist",
        HASH["geometry_msgs/msg/Twist"],
        QoS(depth=10),
    )
    assert twist.key == (
        "0/cmd_vel/geometry_msgs::msg::dds_::Twist_/"
        "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"
    )
    assert twist.token.endswith(
        "/%/%/teleop/%cmd_vel/geometry_msgs::msg::dds_::Twist_/"
        + HASH["geometry_msgs/msg/Twist"]
        + "/::,10:,:,:,,"
    )
    # An absolute name ignores the namespace; a relative one joins it.
    assert resolve_topic("/odom", "/robot1") == "/odom"
    assert resolve_topic("odom", "/robot1") == "/robot1/odom"
    assert graph_pattern(0) == "@ros2_lv/0/**"


@pytest.mark.parametrize(
    ("qos", "chunk"),
    [
        (QoS(), "::,:,:,:,,"),  # rmw_zenoh's defaults: every field empty
        (QoS(depth=10), "::,10:,:,:,,"),  # rclcpp QoS(10)
        (QoS(depth=50), "::,50:,:,:,,"),  # kobuki odom
        (parse_qos("sensor_data"), "2::,5:,:,:,,"),
        (parse_qos("transient_local/1"), ":1:,1:,:,:,,"),  # latched
        (parse_qos("best_effort/keep_all"), "2::2,:,:,:,,"),
    ],
)
def test_qos_chunks(qos, chunk):
    assert qos.chunk() == chunk


def test_qos_words_and_overrides():
    assert parse_qos("best_effort/10") == QoS(reliability=Reliability.BEST_EFFORT, depth=10)
    assert parse_qos_overrides(("/odom=best_effort", "camera/color/image_raw=sensor_data")) == {
        "odom": QoS(reliability=Reliability.BEST_EFFORT),
        "camera/color/image_raw": parse_qos("sensor_data"),
    }
    with pytest.raises(ValueError, match="unknown QoS word"):
        parse_qos("fast")
    with pytest.raises(ValueError, match="TOPIC=WORDS"):
        parse_qos_overrides(("odom",))
    node = RosNode(Distro.JAZZY, 0, "/", "n", ZID)
    with pytest.raises(ValueError, match="unknown topic"):
        bridge.endpoints(node, RosCodec(), {"odometry": QoS()})
    ep = bridge.endpoints(node, RosCodec(), {"odom": QoS(depth=50)})["odom"]
    assert ep.token.endswith("/::,50:,:,:,,")


@pytest.mark.parametrize(
    "bad",
    [
        dict(domain_id=233),
        dict(namespace="robot1"),
        dict(namespace="/robot1/"),
        dict(name="lrognav-bridge"),
        dict(zid="ZID"),
    ],
)
def test_bad_node_settings_are_refused(bad):
    kw = dict(distro=Distro.JAZZY, domain_id=0, namespace="/", name="n", zid=ZID) | bad
    with pytest.raises(ValueError):
        RosNode(**kw)


def test_gid_is_xxh3_128_of_the_token_low_half_first():
    token = f"@ros2_lv/0/{ZID}/0/1/MP/%/%/lrognav_bridge/%odom/x/y/::,:,:,:,,"
    digest = xxhash.xxh3_128(token.encode()).digest()  # canonical: high64 then low64, big-endian
    low, high = digest[8:], digest[:8]
    assert gid_of(token) == low[::-1] + high[::-1]
    node = RosNode(Distro.JAZZY, 0, "/", "lrognav_bridge", ZID)
    eps = bridge.endpoints(node, RosCodec()).values()
    assert len({ep.gid for ep in eps}) == len(GOLDEN)  # one GID per endpoint
    assert all(ep.gid == gid_of(ep.token) for ep in eps)


def test_attachment_is_zenoh_ext_serialisation_of_seq_stamp_gid():
    gid = bytes(range(0xA0, 0xB0))
    ours = Attachment(7, 1_700_000_000_123_456_789, gid).encode()
    theirs = zext.z_serialize(
        (zext.Int64(7), zext.Int64(1_700_000_000_123_456_789), gid)
    ).to_bytes()
    assert ours == theirs
    assert len(ours) == 33
    assert ours[:8] == (7).to_bytes(8, "little")
    assert ours[16] == 0x10
    assert ours[17:] == gid
    assert Attachment.decode(theirs) == Attachment(7, 1_700_000_000_123_456_789, gid)


@pytest.mark.parametrize(
    "bad",
    [
        None,
        b"",
        b"sequence_number=1",
        bytes(32),
        bytes(34),
        struct.pack("<qqB16s", 1, 0, 15, bytes(16)),  # wrong GID length byte
        struct.pack("<qqB16s", -1, 0, 16, bytes(16)),
        # the pre-release int32 form a plain Python list would give
        zext.z_serialize([1, 2, *range(16)]).to_bytes(),
    ],
)
def test_bad_attachments_are_refused(bad):
    with pytest.raises(AttachmentError):
        Attachment.decode(bad)


@pytest.mark.parametrize("distro", list(Distro))
def test_tokens_parse_the_way_rmw_zenohs_graph_cache_reads_them(distro):
    """``Entity::make(keyexpr)``: split on '/', no empty part, 9 parts for a node and 13 for an
    endpoint, the QoS chunk splits into 6 ':' fields with 2, 2, 2 and 3 ',' components."""
    node = RosNode(distro, 0, "/robot1", "lrognav_bridge", ZID)
    parts = node.token.split("/")
    assert len(parts) == 9 and all(parts)
    for ep in bridge.endpoints(node, RosCodec(distro)).values():
        parts = ep.token.split("/")
        assert len(parts) == 13 and all(parts), ep.token
        assert parts[:6] == ["@ros2_lv", "0", ZID, "0", parts[4], ep.kind]
        assert parts[9].replace("%", "/") == ep.topic
        fields = parts[12].split(":")
        assert [len(f.split(",")) for f in fields] == [1, 1, 2, 2, 2, 3]
        zenoh.KeyExpr(ep.token)  # a valid key expression (no '//', '*' or '$')
        zenoh.KeyExpr(ep.key)


def test_humble_and_jazzy_keys_never_meet():
    humble = bridge.endpoints(RosNode(Distro.HUMBLE, 0, "/", "n", ZID), RosCodec(Distro.HUMBLE))
    jazzy = bridge.endpoints(RosNode(Distro.JAZZY, 0, "/", "n", ZID), RosCodec(Distro.JAZZY))
    for name in humble:
        assert not zenoh.KeyExpr(humble[name].key).intersects(zenoh.KeyExpr(jazzy[name].key))
