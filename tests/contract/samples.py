"""One fixed, fully populated instance of every message type (for golden bytes and round trips)."""

from __future__ import annotations

import numpy as np

from lrognav import messages as m

STAMP_NS = 1_765_000_000_123_456_789


def _rng() -> np.random.Generator:
    return np.random.default_rng(7)


def sample_messages() -> dict[str, m.Message]:
    rng = _rng()
    pose = m.Pose2D(x_m=1.25, y_m=-0.5, yaw_rad=0.7853981633974483)
    rgb = rng.integers(0, 256, (6, 8, 3), dtype=np.uint8)
    depth = rng.uniform(0.5, 5.0, (6, 8)).astype(np.float32)
    depth[0, 0] = 0.0
    labels = rng.integers(0, 17, (6, 8), dtype=np.uint8)
    channels = (rng.uniform(0, 1, (4, 5, 7)) > 0.6).astype(np.float32)
    values = rng.uniform(0, 1, (3, 5, 7)).astype(np.float32)
    out: list[m.Message] = [
        m.RgbdFrame(
            stamp_ns=STAMP_NS,
            seq=3,
            rgb=rgb,
            depth_m=depth,
            hfov_rad=1.3788101090755203,
            camera_height_m=0.88,
            pose=pose,
            intrinsics=m.CameraIntrinsics(fx_px=4.8, fy_px=4.8, cx_px=3.5, cy_px=2.5),
        ),
        m.Odometry(stamp_ns=STAMP_NS, seq=4, pose=pose, linear_mps=0.2, angular_radps=-0.1),
        m.BaseState(
            stamp_ns=STAMP_NS,
            seq=5,
            bumper_center=True,
            cliff_left=True,
            battery_v=15.8,
            battery_percent=87.5,
            charging=False,
            motion_inhibited=True,
        ),
        m.BaseEvent(
            stamp_ns=STAMP_NS,
            seq=7,
            kind=m.BaseEventKind.BUMPER_PRESSED,
            stopped_base=True,
            detail="centre",
        ),
        m.SemanticFrameV1(stamp_ns=STAMP_NS, seq=3, labels=labels, backend="gt"),
        m.SemanticFrame(stamp_ns=STAMP_NS, seq=3, labels=labels, backend="sim", truth_room=4),
        m.RoomBelief(
            stamp_ns=STAMP_NS,
            seq=3,
            rooms=(
                m.RoomScore(room="bedroom", probability=0.7),
                m.RoomScore(room="corridor", probability=0.2),
                m.RoomScore(room="bathroom", probability=0.1),
            ),
            backend="gt",
        ),
        m.SemanticMap(
            stamp_ns=STAMP_NS,
            seq=3,
            channels=channels,
            channel_names=("obstacle", "explored", "current_location", "past_locations"),
            resolution_m=0.05,
            origin_x_m=-12.0,
            origin_y_m=-12.0,
            agent_pose=pose,
            agent_row=2,
            agent_col=3,
        ),
        m.SemanticMapDelta(
            stamp_ns=STAMP_NS,
            seq=3,
            map_stamp_ns=STAMP_NS - 3_000_000,
            update=3,
            keyframe=False,
            map_shape=(4, 5, 7),
            channel_names=("obstacle", "explored", "current_location", "past_locations"),
            row0=1,
            col0=2,
            changed=(1, 3),
            values=np.arange(12, dtype=np.uint8).reshape(2, 2, 3) * 20,
            resolution_m=0.05,
            origin_x_m=-12.0,
            origin_y_m=-12.0,
            agent_pose=pose,
            agent_row=2,
            agent_col=3,
        ),
        m.Potentials(
            stamp_ns=STAMP_NS,
            seq=3,
            target="bed",
            values=values,
            names=("object", "area", "o2r"),
            resolution_m=0.05,
            origin_x_m=-12.0,
            origin_y_m=-12.0,
        ),
        m.LongTermGoalV1(
            stamp_ns=STAMP_NS,
            seq=3,
            row=10,
            col=20,
            x_m=-11.0,
            y_m=-11.5,
            source=m.GoalSource.FRONTIER,
            target="bed",
        ),
        m.LongTermGoal(
            stamp_ns=STAMP_NS,
            seq=3,
            row=10,
            col=20,
            x_m=-11.0,
            y_m=-11.5,
            source=m.GoalSource.FRONTIER,
            target="bed",
            method="lrognav",
            fallback_reason="no such file",
        ),
        m.ActionCommand(stamp_ns=STAMP_NS, seq=3, action=m.DiscreteAction.TURN_LEFT),
        m.VelocityCommand(stamp_ns=STAMP_NS, seq=6, linear_mps=0.25, angular_radps=0.5),
        m.TaskGoal(stamp_ns=STAMP_NS, seq=0, target="bed", episode_id="ep-1"),
        m.EpisodeStatus(
            stamp_ns=STAMP_NS,
            seq=12,
            episode_id="ep-1",
            house="procedural:3",
            target="bed",
            phase=m.EpisodePhase.ENDED,
            step=12,
            max_steps=500,
            path_length_m=2.5,
            distance_to_goal_m=0.0,
            outcome=m.EpisodeOutcome.SUCCESS,
            success=True,
            spl=0.8,
            dts_m=0.0,
        ),
        m.SimReset(
            stamp_ns=STAMP_NS, seq=0, house="procedural:3", episode_index=2, target="tv", seed=9
        ),
        m.SimResetReply(
            stamp_ns=STAMP_NS,
            seq=0,
            episode_id="procedural:3/2",
            house="procedural:3",
            target="tv",
            start_pose=pose,
            geodesic_distance_m=4.5,
            max_steps=500,
        ),
        m.ServiceStatsV1(
            stamp_ns=STAMP_NS,
            seq=0,
            service="mapper",
            pid=1234,
            uptime_s=12.5,
            topics=(
                m.TopicCountersV1(
                    key="lrognav/robot0/sensor/rgbd",
                    direction=m.Direction.IN,
                    messages=10,
                    bytes=1000,
                    dropped=1,
                    decode_errors=2,
                    handler_errors=0,
                    handler_time_mean_ms=1.5,
                    handler_time_max_ms=3.0,
                ),
            ),
        ),
        m.ServiceStats(
            stamp_ns=STAMP_NS,
            seq=0,
            service="mapper",
            pid=1234,
            uptime_s=12.5,
            topics=(
                m.TopicCounters(
                    key="lrognav/robot0/sensor/rgbd",
                    direction=m.Direction.IN,
                    messages=10,
                    bytes=1000,
                    dropped=1,
                    decode_errors=2,
                    handler_errors=0,
                    handler_time_mean_ms=1.5,
                    handler_time_max_ms=3.0,
                    handled=4,
                    refused=3,
                    transport_dropped=5,
                ),
                m.TopicCounters(
                    key="lrognav/robot0/map/delta", direction=m.Direction.OUT, messages=7
                ),
            ),
        ),
    ]
    return {msg.schema_id(): msg for msg in out}


def assert_messages_equal(a: m.Message, b: m.Message) -> None:
    assert type(a) is type(b)
    for name, va in a.__dict__.items():
        vb = b.__dict__[name]
        if isinstance(va, np.ndarray):
            assert va.dtype == vb.dtype and va.shape == vb.shape, name
            assert np.array_equal(va, vb), name
        else:
            assert va == vb, name
