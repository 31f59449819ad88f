"""The mapping stage: what the mapper service runs per frame, and what the in-process agent runs.

Consumes :class:`~lrognav.stages.Frame` s (depth, odometry pose, camera) and their label images;
produces a :class:`~lrognav.mapping.snapshot.MapSnapshot` per frame, its uint8 wire form kept up
to date where the frame changed the map. :func:`mapper_config_for` derives the mapper's settings
from the camera the same way in process and in the service, so both build bit-identical maps.
No Zenoh here.
"""

from __future__ import annotations

import math

import numpy as np

from lrognav import messages as m
from lrognav.mapping.mapper import (
    CATEGORY_PROFILE_DEFAULT,
    HEIGHT_BAND_DEFAULT,
    MapperConfig,
    SemanticMapper,
    resolve_category_profile,
)
from lrognav.mapping.snapshot import MapSnapshot, dequantize_map, quantize_map
from lrognav.stages import Frame


class MappingStage:
    """The mapper plus its wire form, kept up to date only where the last frame changed it
    (quantising the whole 20 x 480 x 480 map each step would cost more than mapping)."""

    def __init__(self, config: MapperConfig | None = None) -> None:
        self.mapper = SemanticMapper(config)
        shape = self.mapper.map.shape
        self._u8 = np.zeros(shape, np.uint8)
        self._f32 = np.zeros(shape, np.float32)

    @property
    def config(self) -> MapperConfig:
        return self.mapper.config

    def reset(self, pose: m.Pose2D) -> None:
        self.mapper.reset(pose.x_m, pose.y_m)
        for a in (self._u8, self._f32):
            a.setflags(write=True)
        self._u8[:] = quantize_map(self.mapper.map)
        self._f32[:] = dequantize_map(self._u8)

    def run(self, frame: Frame, labels: np.ndarray | None) -> MapSnapshot:
        if frame.depth_m is None or frame.pose is None:
            raise ValueError(f"frame {frame.seq}: the mapper needs depth and a pose")
        pose = frame.pose
        channels = self.mapper.update(frame.depth_m, labels, pose.x_m, pose.y_m, pose.yaw_rad)
        rows, cols = self.mapper.last_update_box or (slice(None), slice(None))
        for a in (self._u8, self._f32):
            a.setflags(write=True)
        self._u8[:, rows, cols] = quantize_map(channels[:, rows, cols])
        self._f32[:, rows, cols] = dequantize_map(self._u8[:, rows, cols])
        # Consumers get read-only views: the next frame updates these arrays in place.
        for a in (self._u8, self._f32):
            a.setflags(write=False)
        return MapSnapshot(
            seq=frame.seq,
            channels_u8=self._u8,
            resolution_m=self.mapper.config.resolution_m,
            origin_x_m=self.mapper.origin_x_m,
            origin_y_m=self.mapper.origin_y_m,
            pose=pose,
            channels=self._f32,
        )


def mapper_config_for(
    hfov_rad: float,
    camera_height_m: float,
    map_size_cells: int = 480,
    intrinsics: m.CameraIntrinsics | None = None,
    height_band: str = HEIGHT_BAND_DEFAULT,
    category_profile: str = CATEGORY_PROFILE_DEFAULT,
    segmenter: str = "gt",
) -> MapperConfig:
    """The mapper's settings for a camera, derived the same way in process and in the service
    (the same float operations, so both build bit-identical maps); ``category_profile`` "auto"
    becomes the profile for labels from ``segmenter`` (:func:`resolve_category_profile`)."""
    kwargs = {}
    if intrinsics is not None:
        kwargs = {
            "fx_px": intrinsics.fx_px,
            "fy_px": intrinsics.fy_px,
            "cx_px": intrinsics.cx_px,
            "cy_px": intrinsics.cy_px,
        }
    return MapperConfig(
        map_size_cells=map_size_cells,
        hfov_deg=math.degrees(hfov_rad),
        camera_height_m=camera_height_m,
        height_band=height_band,
        category_profile=resolve_category_profile(category_profile, segmenter),
        **kwargs,
    )


def mapper_config_for_frame(
    frame: Frame,
    map_size_cells: int = 480,
    height_band: str = HEIGHT_BAND_DEFAULT,
    category_profile: str = CATEGORY_PROFILE_DEFAULT,
    segmenter: str = "gt",
) -> MapperConfig:
    """The mapper's settings for the camera that took ``frame``, for labels from ``segmenter``."""
    if frame.hfov_rad is None or frame.camera_height_m is None:
        raise ValueError(f"frame {frame.seq}: the mapper needs the camera's hfov and height")
    return mapper_config_for(
        frame.hfov_rad,
        frame.camera_height_m,
        map_size_cells,
        frame.intrinsics,
        height_band,
        category_profile,
        segmenter,
    )
