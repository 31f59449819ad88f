"""Settings of the training-data generator, and the hash that names a dataset built with them.

Consumes nothing; produces :class:`DatasetConfig` (defaults = PONI's Gibson settings, lrog_spec
3.3-3.5) and its :meth:`~DatasetConfig.config_hash`, which keys the per-house distance cache
(together with the house content hash) and every record of a built dataset, so that samples made
with different settings are never mixed.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, fields

# Bumped whenever a change to the generator changes the samples a config produces.
GENERATOR_VERSION = "lrognav.learning/1"
# Distances only depend on these fields; the cache key ignores the others.
_DISTANCE_FIELDS = ("resolution_m", "object_boundary_m")


@dataclass(frozen=True)
class DatasetConfig:
    """How partial-map samples and their labels are made; every length is in metres or cells.

    ``d_max_m``: object-potential cut-off (authors' Gibson code 10 m, paper / MP3D script 5 m).
    ``area_norm_m2``: ``None`` normalises the area potential by half the floor area in the crop
    (PONI Gibson); a number is PONI's constant ``max_unexp_area`` (MP3D 40 m2).
    ``top_k_rooms``: how many LLM rooms per object the extra modalities list.
    ``component_connectivity``: of the unexplored-floor components (area potential) and of the
    object instances (modalities). PONI writes ``cv2.connectedComponentsWithStats(img, 4,
    cv2.CV_32S)``, but in OpenCV's Python binding the second positional argument is the
    ``labels`` output, not ``connectivity``, so PONI's components are OpenCV's default,
    8-connected (the spec, reading the literal 4, says 4-connected); 8 reproduces PONI.
    """

    resolution_m: float = 0.05
    crop_size_cells: int = 480
    visibility_size_m: float = 3.0
    object_boundary_m: float = 1.0
    step_size_cells: int = 5
    stop_distance_m: float = 0.25
    min_reachable_cells: int = 20
    max_start_tries: int = 1000
    max_path_steps: int = 10_000
    d_max_m: float = 10.0
    free_dilation_cells: int = 7
    free_dilation_iters: int = 1
    frontier_dilation_cells: int = 7
    area_top_contours: int = 5
    area_component_dilation_cells: int = 5
    area_norm_m2: float | None = None
    component_connectivity: int = 8
    top_k_rooms: int = 3
    min_object_categories: int = 3

    def __post_init__(self) -> None:
        positive = (
            "resolution_m",
            "crop_size_cells",
            "visibility_size_m",
            "step_size_cells",
            "d_max_m",
            "free_dilation_cells",
            "frontier_dilation_cells",
            "area_component_dilation_cells",
            "max_start_tries",
            "max_path_steps",
        )
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"DatasetConfig.{name} must be a positive number, got {value!r}")
        for name in ("free_dilation_cells", "frontier_dilation_cells"):
            if getattr(self, name) % 2 != 1:
                raise ValueError(
                    f"DatasetConfig.{name} must be odd (a centred max-pool), "
                    f"got {getattr(self, name)}"
                )
        for name in ("object_boundary_m", "stop_distance_m"):
            if getattr(self, name) < 0:
                raise ValueError(f"DatasetConfig.{name} must be >= 0, got {getattr(self, name)}")
        for name in (
            "free_dilation_iters",
            "area_top_contours",
            "top_k_rooms",
            "min_object_categories",
            "min_reachable_cells",
        ):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 0:
                raise ValueError(
                    f"DatasetConfig.{name} must be a non-negative integer, got {value!r}"
                )
        if self.crop_size_cells % 2:
            raise ValueError(
                "crop_size_cells must be even (agent at the centre cell), "
                f"got {self.crop_size_cells}"
            )
        if self.component_connectivity not in (4, 8):
            raise ValueError(
                f"component_connectivity must be 4 or 8, got {self.component_connectivity}"
            )
        if self.area_norm_m2 is not None and not self.area_norm_m2 > 0:
            raise ValueError(f"area_norm_m2 must be positive or None, got {self.area_norm_m2}")

    # ---- derived cell counts ------------------------------------------------------------------
    @property
    def visibility_half_cells(self) -> int:
        """Half side S of the visibility square (PONI: int(3.0 / 0.05 / 2) = 30)."""
        return int(self.visibility_size_m / self.resolution_m / 2.0)

    @property
    def object_boundary_cells(self) -> int:
        """Radius of the disk an object is dilated by before FMM (PONI: 20 cells = 1 m)."""
        return int(self.object_boundary_m / self.resolution_m)

    @property
    def stop_distance_cells(self) -> float:
        return self.stop_distance_m / self.resolution_m

    @property
    def crop_centre_cell(self) -> int:
        """Row = column of the agent in a crop (PONI's crop_map puts the centre at size // 2)."""
        return self.crop_size_cells // 2

    # ---- identity -----------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> DatasetConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown DatasetConfig fields {unknown}; known: {sorted(known)}")
        return cls(**data)

    def config_hash(self) -> str:
        """12 hex digits naming these settings and the generator version."""
        return _hash({"generator": GENERATOR_VERSION, **self.to_dict()})

    def distance_hash(self) -> str:
        """12 hex digits naming the settings the per-house FMM distances depend on."""
        return _hash(
            {"generator": GENERATOR_VERSION, **{k: getattr(self, k) for k in _DISTANCE_FIELDS}}
        )


def _hash(payload: dict) -> str:
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:12]
