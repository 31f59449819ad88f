"""Semantic mapping (no Zenoh): depth + labels + pose -> SemExp's online semantic map.

Consumes metric depth images (0 = no reading), label images in the ``lrognav.categories``
convention and world poses; produces the (20, S, S) allocentric map in ``ONLINE_MAP_CHANNELS``
order and the 17-channel PONI model input built from it.
"""

from lrognav.mapping.mapper import (
    MODEL_INPUT_CHANNELS,
    NUM_MAP_CHANNELS,
    NUM_SEMANTIC_CHANNELS,
    MapperConfig,
    SemanticMapper,
    model_input,
)
from lrognav.mapping.projection import (
    DepthProjector,
    PinholeIntrinsics,
    PointCloud,
    depth_to_points,
    subsample,
)

__all__ = [
    "MODEL_INPUT_CHANNELS",
    "NUM_MAP_CHANNELS",
    "NUM_SEMANTIC_CHANNELS",
    "DepthProjector",
    "MapperConfig",
    "PinholeIntrinsics",
    "PointCloud",
    "SemanticMapper",
    "depth_to_points",
    "model_input",
    "subsample",
]
