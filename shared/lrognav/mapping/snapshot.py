"""The semantic map as every stage downstream of the mapper sees it, in process and on the wire.

Consumes the mapper's float map (or a received ``SemanticMap``); produces :class:`MapSnapshot`.
The map travels as uint8 (value x 255; SemExp's channels only take the values k/5 and 0/1 with
the default thresholds, all exact in uint8) and every stage downstream of the mapper, in process
too, reads the dequantised map, so both ways see bit-identical inputs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from lrognav import messages as m
from lrognav.categories import ONLINE_MAP_CHANNELS

MAP_SCALE = 255.0


class GridPose(NamedTuple):
    """A pose in map cells: float row, col (cell k spans [k, k+1)) and yaw (rad, CCW from +x)."""

    row: float
    col: float
    yaw_rad: float


def quantize_map(channels: np.ndarray) -> np.ndarray:
    """float [0, 1] map -> uint8, as the mapper publishes it."""
    return np.rint(np.clip(channels, 0.0, 1.0) * MAP_SCALE).astype(np.uint8)


def dequantize_map(channels: np.ndarray) -> np.ndarray:
    """uint8 map as received -> the float32 map every downstream stage reads."""
    if channels.dtype != np.uint8:
        raise ValueError(f"a wire map is uint8, got {channels.dtype}")
    return channels.astype(np.float32) / np.float32(MAP_SCALE)


@dataclass(frozen=True)
class MapSnapshot:
    """The semantic map after one frame, as downstream stages see it."""

    seq: int
    channels_u8: np.ndarray  # (20, H, W) uint8, the wire form
    resolution_m: float
    origin_x_m: float
    origin_y_m: float
    pose: m.Pose2D  # the agent's (odometry) pose in the world frame
    # The dequantised map; computed from channels_u8 unless the producer already has it.
    channels: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.channels is None:
            object.__setattr__(self, "channels", dequantize_map(self.channels_u8))

    @property
    def agent_row_f(self) -> float:
        """Fractional cell coordinates; ``int()`` gives the agent's cell."""
        return (self.pose.y_m - self.origin_y_m) / self.resolution_m

    @property
    def agent_col_f(self) -> float:
        return (self.pose.x_m - self.origin_x_m) / self.resolution_m

    def grid_pose(self) -> GridPose:
        """The agent's pose in map cells (fractional row, col; yaw)."""
        return GridPose(self.agent_row_f, self.agent_col_f, self.pose.yaw_rad)

    def to_message(self, stamp_ns: int) -> m.SemanticMap:
        return m.SemanticMap(
            stamp_ns=stamp_ns,
            seq=self.seq,
            channels=self.channels_u8,
            channel_names=ONLINE_MAP_CHANNELS,
            resolution_m=self.resolution_m,
            origin_x_m=self.origin_x_m,
            origin_y_m=self.origin_y_m,
            agent_pose=self.pose,
            agent_row=int(math.floor(self.agent_row_f)),
            agent_col=int(math.floor(self.agent_col_f)),
        )

    @classmethod
    def from_message(cls, msg: m.SemanticMap, only: tuple[int, ...] | None = None) -> MapSnapshot:
        """The snapshot of a received map. ``only``: dequantise just these channels and leave
        the others zero (a stage that reads three channels need not pay for twenty: 18 MB of
        float32 per frame at 480 x 480)."""
        if msg.channels.dtype != np.uint8:
            raise ValueError(
                f"map seq {msg.seq}: channels must be uint8 (value x 255), got {msg.channels.dtype}"
            )
        if tuple(msg.channel_names) != ONLINE_MAP_CHANNELS:
            raise ValueError(f"map seq {msg.seq}: channels are not the SemExp layout")
        channels = None
        if only is not None:
            channels = np.zeros(msg.channels.shape, np.float32)  # calloc: untouched pages are free
            for c in only:
                channels[c] = dequantize_map(msg.channels[c])
        return cls(
            seq=msg.seq,
            channels_u8=msg.channels,
            resolution_m=msg.resolution_m,
            origin_x_m=msg.origin_x_m,
            origin_y_m=msg.origin_y_m,
            pose=msg.agent_pose,
            channels=channels,
        )
