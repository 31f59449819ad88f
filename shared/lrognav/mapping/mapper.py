"""SemExp's online semantic map (lrog_spec 2.2 ``Semantic_Mapping``), vectorised numpy.

Consumes, per step, a metric depth image (H, W) float32 (metres along the optical axis, 0 = no
reading), an optional label image (H, W) integer (``lrognav.categories`` convention:
``LABEL_NONE`` 0, ``LABEL_OFFSET + object index`` for the 15 objects, ``LABEL_OTHER`` 16) and the
agent's world pose ``(x_m, y_m, yaw_rad)`` (x east, y north, yaw counter-clockwise from +x).
Produces the allocentric map :attr:`SemanticMapper.map`, (20, S, S) float32 in
``ONLINE_MAP_CHANNELS`` order: obstacle, explored, current location, past locations, 15 objects,
other; and :func:`model_input`, the 17-channel PONI network input built from it.

Map frame: the grid rule of :mod:`lrognav.world.house`: ``map[:, row, col]`` covers the cell
whose centre is ``(origin_x_m + (col + 0.5) * res, origin_y_m + (row + 0.5) * res)``; rows grow
with +y (north), columns with +x (east). The map is aligned with the world axes, not with the
start heading as SemExp's is; PONI's network is trained on randomly rotated maps, so only the
translation matters. :meth:`SemanticMapper.reset` puts the origin so that the start position is
the centre of cell ``(S // 2, S // 2)`` (SemExp's agent starts at 12 m, 12 m = cell 240, 240).

Per step (SemExp's constants in :class:`MapperConfig`):
1. depth -> points in the agent frame (:mod:`lrognav.mapping.projection`);
2. keep points inside the egocentric vision window, vision_range x vision_range cells with the
   agent at the bottom centre (5 m ahead, 2.5 m either side) and inside the height range
   ``[z_min_m, z_max_m)``;
3. rotate and translate the points by the pose straight into allocentric cells and count them per
   cell with ``np.bincount`` over the window's bounding box (nearest cell, not SemExp's trilinear
   splat; see below): all points -> explored, points with height in the obstacle band
   ``[obstacle_low_m, obstacle_max_height_m)`` (:data:`HEIGHT_BANDS_M`) -> obstacle, band points
   with label k + 1 -> object channel k, label 16 -> other;
4. value = clamp(count / threshold, 0, 1) with SemExp's thresholds (1, 1, 5), fused into the map
   by element-wise max;
5. current location: a 5 x 5 stamp at the agent's cell, cleared every step; past locations: the
   same stamp, accumulated.

Differences from SemExp, all deliberate:
- SemExp bins points into an egocentric voxel grid, then rotates the egocentric patch into the
  map with an affine ``grid_sample`` (bilinear), which blurs and shifts edges by up to a cell and
  costs most of its time. Rotating each point into the world grid directly is exact up to the
  cell quantisation itself and needs no map-sized canvas.
- Nearest-cell counting instead of trilinear splatting: each point adds 1 to the one cell that
  contains it. SemExp's splat spreads a point over the 8 neighbouring voxel centres, so its
  counts are smoother and an isolated point can fall below a threshold of 1; with nearest cells a
  single point marks its cell. Height bins are not materialised: SemExp only ever sums its 5 cm
  height bins over two bands (the obstacle band and all 80 bins), so counting the points in each
  band is the same sum.
- The obstacle band is a named profile (``HEIGHT_BANDS_M``): "lrognav" uses SemExp's constants
  as stated in metres, ``[0.25, 0.89)`` m for a 0.88 m camera; "semexp" is what SemExp's code
  computes in effect: it truncates the band to whole bins (``int(89 / 5) - (-8)`` = bin 25,
  exclusive), which with its bin centres at multiples of 5 cm makes the band about
  ``[0.225, 0.825)`` m with soft edges. Effect and the default: ``HEIGHT_BAND_DEFAULT``.
- Depth is metric (metres along the optical axis, 0 = no reading); SemExp stretches Habitat's
  normalised depth to ``50 + 500 d`` centimetres-ish units before projecting. The projection is
  the same after its unit conversion, so only round-off differs; not measured separately (the
  side-by-side run of SemExp's ``Semantic_Mapping`` on our frames, issue 14, had it in place).
- The current/past location stamp is centred on the cell that contains the agent; SemExp's is
  centred on the floored map coordinate of its (off-centre, see the rotation above) pose, which
  can differ by one cell. Not measured separately (same side-by-side run).
- SemExp's rotation of the egocentric patch turns about a point up to 1.4 cells off the agent (a
  SemExp defect); ours rotates each point about the agent exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lrognav.categories import (
    GIBSON_OBJECTS,
    LABEL_OFFSET,
    LABEL_OTHER,
    ONLINE_CATEGORY_OFFSET,
    ONLINE_CURRENT_LOCATION,
    ONLINE_EXPLORED,
    ONLINE_MAP_CHANNELS,
    ONLINE_OBSTACLE,
    ONLINE_PAST_LOCATIONS,
)
from lrognav.mapping.projection import DepthProjector, PinholeIntrinsics

NUM_MAP_CHANNELS = len(ONLINE_MAP_CHANNELS)  # 20
NUM_SEMANTIC_CHANNELS = NUM_MAP_CHANNELS - ONLINE_CATEGORY_OFFSET  # 16: 15 objects + other
MODEL_INPUT_CHANNELS = 2 + len(GIBSON_OBJECTS)  # 17: free, obstacle, 15 objects


# Named obstacle / category height bands: (lowest height, top relative to the camera), metres.
# "lrognav": SemExp's constants as stated, [0.25, camera + 0.01) = [0.25, 0.89) m for the 0.88 m
# camera. "semexp": what SemExp's code computes in effect (whole 5 cm bins, see the module
# docstring), [0.225, camera - 0.055) = [0.225, 0.825) m: 59 % fewer obstacle cells on one
# Gibson floor (bed 115 vs 661 cells, issue 14).
HEIGHT_BANDS_M: dict[str, tuple[float, float]] = {
    "lrognav": (0.25, 0.01),
    "semexp": (0.225, -0.055),
}
# Measured (2026-12-18, FBE with ground-truth labels, 160x120, 500 steps, the first 4 episodes
# of each of the 25 training floors in /work/episodes_v2/gibson_train, 100 episodes, same code):
# "lrognav" SR 89.0 [83.0, 95.0], SPL (SemExp) 61.8 [54.9, 68.5], strict 48.2;
# "semexp"  SR 90.0 [84.0, 95.0], SPL (SemExp) 60.2 [53.3, 66.9], strict 47.1.
# One success apart, intervals overlapping almost entirely: the band is not what separated us
# from SemExp. "lrognav" stays the default for its higher SPL (both forms).
HEIGHT_BAND_DEFAULT = "lrognav"


@dataclass(frozen=True)
class CategoryEvidence:
    """How a learned segmenter's labels become mapped categories: evidence over time.

    Per cell the mapper accumulates, over every frame, the weighted count of obstacle-band points
    that fell in it (``seen``) and, per category, the weighted count of those labelled with it
    (``hits``) and the number of frames that labelled it at all. A category is mapped in a cell
    while ``hits >= min_hits``, ``hits >= min_ratio * seen`` and ``frames >= min_frames``; a cell
    seen again without the label gains ``seen`` and not ``hits``, so it loses the category once
    the ratio falls. A point's weight is 1 up to ``near_m`` and falls linearly to ``far_weight``
    at the sensor's range (far pixels of a small network are the unsure ones); points on a label
    edge (a 4-neighbour pixel has another label: where depth and label disagree) weigh
    ``edge_weight`` times that.
    """

    min_hits: float = 5.0
    min_ratio: float = 0.5
    min_frames: int = 2
    near_m: float = 2.0
    far_weight: float = 0.25
    edge_weight: float = 0.5

    def __post_init__(self) -> None:
        if not (self.min_hits > 0 and 0.0 <= self.min_ratio <= 1.0 and self.min_frames >= 1):
            raise ValueError("min_hits must be > 0, min_ratio in [0, 1], min_frames >= 1")
        if not (self.near_m > 0 and 0 < self.far_weight <= 1 and 0 < self.edge_weight <= 1):
            raise ValueError("near_m must be > 0, far_weight and edge_weight in (0, 1]")


# Named category-mapping profiles. "gt": SemExp's rule (a category is mapped for good once a
# frame puts ``cat_pred_threshold`` labelled points in a cell), right for ground-truth labels,
# which are never wrong. "learned": :class:`CategoryEvidence`, for a segmenter that is.
CATEGORY_PROFILES: dict[str, CategoryEvidence | None] = {
    "gt": None,
    "learned": CategoryEvidence(),
}
# What the stack asks for by default: "auto" is "gt" for the simulator's labels (segmenter
# "gt") and "learned" for any segmenter's. Chosen for RedNet on procedural houses 9600-9749
# (150 FBE episodes, rednet-small stage 3): learned with min_score 0.9 against gt with 0.98,
# SR +10.0 points [4.0, 16.0], SPL +3.0 [0.0, 6.2], false stops 28 -> 10; never on the
# development floors. A bare MapperConfig keeps SemExp's rule ("gt").
CATEGORY_PROFILE_AUTO = "auto"
CATEGORY_PROFILE_NAMES: tuple[str, ...] = (*CATEGORY_PROFILES, CATEGORY_PROFILE_AUTO)
CATEGORY_PROFILE_DEFAULT = CATEGORY_PROFILE_AUTO


def resolve_category_profile(profile: str, segmenter: str) -> str:
    """The :data:`CATEGORY_PROFILES` name that ``profile`` (one of :data:`CATEGORY_PROFILE_NAMES`)
    means for labels from ``segmenter`` (a segmenter backend name; "" when the source is not
    known, which is treated as a segmenter that can be wrong)."""
    if profile not in CATEGORY_PROFILE_NAMES:
        raise ValueError(
            f"category_profile must be one of {', '.join(CATEGORY_PROFILE_NAMES)}, got {profile!r}"
        )
    if profile != CATEGORY_PROFILE_AUTO:
        return profile
    from lrognav.stages import GROUND_TRUTH_SEGMENTERS

    return "gt" if segmenter in GROUND_TRUTH_SEGMENTERS else "learned"


@dataclass(frozen=True)
class MapperConfig:
    """SemExp's mapping constants (lrog_spec 2.2); defaults are the Gibson evaluation values.

    Intrinsics: by default square pixels from the frame size and ``hfov_deg``; give all four of
    ``fx_px, fy_px, cx_px, cy_px`` for a calibrated camera (they then apply to every frame size).
    """

    map_size_cells: int = 480
    resolution_m: float = 0.05
    vision_range_cells: int = 100
    hfov_deg: float = 79.0
    camera_height_m: float = 0.88
    fx_px: float | None = None
    fy_px: float | None = None
    cx_px: float | None = None
    cy_px: float | None = None
    # Deeper pixels are dropped; SemExp's sensor range ends at 5 m (its "> 0.99" rule).
    max_depth_m: float = 5.0
    # SemExp's voxel grid spans 80 height bins of 5 cm from -40 cm; points outside count nowhere.
    z_min_m: float = -0.40
    z_max_m: float = 3.60
    # None: from ``height_band`` (HEIGHT_BANDS_M); a number overrides the profile. Read the
    # band through ``obstacle_low_m`` / ``obstacle_max_height_m``.
    obstacle_min_height_m: float | None = None
    obstacle_above_camera_m: float | None = None
    height_band: str = HEIGHT_BAND_DEFAULT
    map_pred_threshold: float = 1.0
    exp_pred_threshold: float = 1.0
    cat_pred_threshold: float = 5.0
    location_stamp_cells: int = 5
    # A CATEGORY_PROFILES name: how labels become mapped categories ("auto" is resolved before
    # a MapperConfig is made: resolve_category_profile).
    category_profile: str = "gt"

    def __post_init__(self) -> None:
        if self.height_band not in HEIGHT_BANDS_M:
            raise ValueError(
                f"height_band must be one of {', '.join(HEIGHT_BANDS_M)}, got {self.height_band!r}"
            )
        if self.category_profile not in CATEGORY_PROFILES:
            raise ValueError(
                f"category_profile must be one of {', '.join(CATEGORY_PROFILES)}, got "
                f"{self.category_profile!r}"
            )
        for name in ("map_size_cells", "vision_range_cells", "location_stamp_cells"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        for name in (
            "resolution_m",
            "camera_height_m",
            "max_depth_m",
            "map_pred_threshold",
            "exp_pred_threshold",
            "cat_pred_threshold",
        ):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive and finite, got {value!r}")
        if not 0.0 < self.hfov_deg < 180.0:
            raise ValueError(f"hfov_deg must be in (0, 180), got {self.hfov_deg}")
        if not self.z_min_m < self.z_max_m:
            raise ValueError(f"height range [{self.z_min_m}, {self.z_max_m}) m is empty")
        if not self.obstacle_low_m < self.obstacle_max_height_m:
            raise ValueError(
                f"obstacle band [{self.obstacle_low_m}, {self.obstacle_max_height_m}) m is empty"
            )
        given = [v is not None for v in (self.fx_px, self.fy_px, self.cx_px, self.cy_px)]
        if any(given) and not all(given):
            raise ValueError("give all of fx_px, fy_px, cx_px, cy_px or none of them")

    @property
    def obstacle_max_height_m(self) -> float:
        """Top of the obstacle band (exclusive): camera height + 1 cm by default."""
        above = self.obstacle_above_camera_m
        if above is None:
            above = HEIGHT_BANDS_M[self.height_band][1]
        return self.camera_height_m + above

    @property
    def obstacle_low_m(self) -> float:
        """Bottom of the obstacle band (inclusive)."""
        low = self.obstacle_min_height_m
        return HEIGHT_BANDS_M[self.height_band][0] if low is None else low

    @property
    def evidence(self) -> CategoryEvidence | None:
        """The evidence rule of the category profile (None: SemExp's max fusion)."""
        return CATEGORY_PROFILES[self.category_profile]

    @property
    def vision_range_m(self) -> float:
        return self.vision_range_cells * self.resolution_m

    @property
    def map_size_m(self) -> float:
        return self.map_size_cells * self.resolution_m

    def intrinsics(self, width: int, height: int) -> PinholeIntrinsics:
        """Intrinsics for frames of ``width`` x ``height`` pixels."""
        if self.fx_px is None:
            return PinholeIntrinsics.from_hfov(width, height, self.hfov_deg)
        return PinholeIntrinsics(
            int(width),
            int(height),
            float(self.fx_px),
            float(self.fy_px),
            float(self.cx_px),
            float(self.cy_px),
        )


class SemanticMapper:
    """One episode's online semantic map; :meth:`reset` at the start of each episode."""

    def __init__(self, config: MapperConfig | None = None) -> None:
        self.config = config or MapperConfig()
        s = self.config.map_size_cells
        self.map = np.zeros((NUM_MAP_CHANNELS, s, s), np.float32)
        self.origin_x_m = 0.0
        self.origin_y_m = 0.0
        self._pose: tuple[float, float, float] | None = None
        self._stamp: tuple[slice, slice] | None = None
        self._projectors: dict[tuple[int, int], DepthProjector] = {}
        self._evidence: _Evidence | None = None
        if self.config.evidence is not None:
            self._evidence = _Evidence(self.config.evidence, s, self.config.max_depth_m)

    # ---- episode ----------------------------------------------------------------------------
    def reset(self, x_m: float, y_m: float) -> None:
        """Clear the map and centre it on the start position (world metres).

        The start cell is ``(S // 2, S // 2)`` and the start position its centre, so the map
        covers ``S // 2 + 0.5`` cells west/south of the start and ``S - S // 2 - 0.5`` east/north.
        """
        x_m, y_m = _finite(x_m, "x_m"), _finite(y_m, "y_m")
        cfg = self.config
        half = (cfg.map_size_cells // 2 + 0.5) * cfg.resolution_m
        self.origin_x_m = x_m - half
        self.origin_y_m = y_m - half
        self.map.fill(0.0)
        if self._evidence is not None:
            self._evidence.clear()
        self._pose = (x_m, y_m, 0.0)
        self._stamp = None
        self._stamp_location(x_m, y_m)

    @property
    def pose(self) -> tuple[float, float, float]:
        """The last pose given to :meth:`update` (or the reset position with yaw 0)."""
        return self._require_reset()

    # ---- geometry ---------------------------------------------------------------------------
    def world_to_cell(self, x_m: float, y_m: float) -> tuple[int, int]:
        """(row, col) of the map cell containing a world point; may lie outside the map."""
        res = self.config.resolution_m
        return (
            int(np.floor((y_m - self.origin_y_m) / res)),
            int(np.floor((x_m - self.origin_x_m) / res)),
        )

    def cell_to_world(self, row: float, col: float) -> tuple[float, float]:
        """World (x_m, y_m) of a cell centre."""
        res = self.config.resolution_m
        return self.origin_x_m + (col + 0.5) * res, self.origin_y_m + (row + 0.5) * res

    def agent_cell(self) -> tuple[int, int]:
        """(row, col) of the agent's current cell; may lie outside the map if it walked off."""
        x_m, y_m, _ = self._require_reset()
        return self.world_to_cell(x_m, y_m)

    # ---- update -----------------------------------------------------------------------------
    def update(
        self,
        depth_m: np.ndarray,
        labels: np.ndarray | None,
        pose_x_m: float,
        pose_y_m: float,
        pose_yaw_rad: float,
    ) -> np.ndarray:
        """Fuse one frame taken at the given world pose; returns :attr:`map` (not a copy).

        ``labels`` ``None`` updates only the geometric channels. Points that fall outside the
        map are dropped; the location stamps are clipped to it.
        """
        self._require_reset()
        x_m, y_m = _finite(pose_x_m, "pose_x_m"), _finite(pose_y_m, "pose_y_m")
        yaw = _finite(pose_yaw_rad, "pose_yaw_rad")
        depth = np.asarray(depth_m)
        if depth.ndim != 2:
            raise ValueError(f"depth_m must be (H, W), got shape {depth.shape}")
        label_img = None if labels is None else _check_labels(labels, depth.shape)
        projector = self._projector(depth.shape)
        cloud = projector.project(depth)

        cfg = self.config
        pts = cloud.points_m
        fwd, left, z = pts[:, 0], pts[:, 1], pts[:, 2]
        vr_m = np.float32(cfg.vision_range_m)
        keep = (fwd < vr_m) & (np.abs(left) < vr_m / 2) & (z >= cfg.z_min_m) & (z < cfg.z_max_m)
        fwd, left, z = fwd[keep], left[keep], z[keep]

        # Each point goes straight to its allocentric cell: exact up to the cell quantisation,
        # unlike SemExp's bilinear grid_sample of an egocentric canvas (and far cheaper).
        res = cfg.resolution_m
        c, s = np.float32(np.cos(yaw) / res), np.float32(np.sin(yaw) / res)
        col_f = fwd * c - left * s
        col_f += np.float32((x_m - self.origin_x_m) / res)
        row_f = fwd * s + left * c
        row_f += np.float32((y_m - self.origin_y_m) / res)
        col = np.floor(col_f).astype(np.intp)
        row = np.floor(row_f).astype(np.intp)
        size = cfg.map_size_cells
        inside = (row >= 0) & (row < size) & (col >= 0) & (col < size)
        if not inside.all():
            row, col, z, fwd = row[inside], col[inside], z[inside], fwd[inside]
            keep[np.flatnonzero(keep)[~inside]] = False

        boxes: list[tuple[slice, slice]] = []
        if row.size:
            boxes.append(self._fuse(row, col, z, fwd, keep, cloud.pixel_index, label_img))
        self._pose = (x_m, y_m, yaw)
        if self._stamp is not None:
            boxes.append(self._stamp)
        self._stamp_location(x_m, y_m)
        boxes.append(self._stamp)
        self.last_update_box = _union(boxes)
        return self.map

    def _fuse(
        self,
        row: np.ndarray,
        col: np.ndarray,
        z: np.ndarray,
        fwd: np.ndarray,
        keep: np.ndarray,
        pixel_index: np.ndarray,
        label_img: np.ndarray | None,
    ) -> tuple[slice, slice]:
        """Fuse the points into the map; returns the cells it may have changed."""
        cfg = self.config
        # Count over the points' bounding box only: at most ~142 x 142 cells for a 100-cell
        # window at any yaw, however large the map.
        r0, c0 = int(row.min()), int(col.min())
        bh, bw = int(row.max()) - r0 + 1, int(col.max()) - c0 + 1
        n = bh * bw
        local = (row - r0) * bw + (col - c0)
        box = (slice(r0, r0 + bh), slice(c0, c0 + bw))

        explored = np.bincount(local, minlength=n).reshape(bh, bw)
        band = (z >= cfg.obstacle_low_m) & (z < cfg.obstacle_max_height_m)
        band_local = local[band]
        obstacle = np.bincount(band_local, minlength=n).reshape(bh, bw)
        _fuse_counts(self.map[ONLINE_OBSTACLE][box], obstacle, cfg.map_pred_threshold)
        _fuse_counts(self.map[ONLINE_EXPLORED][box], explored, cfg.exp_pred_threshold)

        if label_img is None or band_local.size == 0:
            return box
        pixels = pixel_index[keep][band]
        lab = label_img.ravel()[pixels]
        if self._evidence is not None:
            self._evidence.fuse(
                self.map[ONLINE_CATEGORY_OFFSET:],
                box,
                band_local,
                lab,
                fwd[band],
                pixels,
                label_img,
            )
            return box
        labelled = lab >= LABEL_OFFSET
        if not labelled.any():
            return box
        lab, band_local = lab[labelled], band_local[labelled]
        # Few categories are in view at once: count each present one instead of all 16.
        for value in np.unique(lab):
            counts = np.bincount(band_local[lab == value], minlength=n).reshape(bh, bw)
            channel = ONLINE_CATEGORY_OFFSET + int(value) - LABEL_OFFSET
            _fuse_counts(self.map[channel][box], counts, cfg.cat_pred_threshold)
        return box

    # ---- helpers ----------------------------------------------------------------------------
    last_update_box: tuple[slice, slice] | None = None
    """Rows and columns that the last ``update`` may have changed (every channel); consumers
    that mirror the map (the agent's wire form) copy only this window."""

    def _projector(self, shape: tuple[int, ...]) -> DepthProjector:
        key = (int(shape[0]), int(shape[1]))
        projector = self._projectors.get(key)
        if projector is None:
            cfg = self.config
            intrinsics = cfg.intrinsics(width=key[1], height=key[0])
            projector = DepthProjector(intrinsics, cfg.camera_height_m, cfg.max_depth_m)
            self._projectors[key] = projector
        return projector

    def _stamp_location(self, x_m: float, y_m: float) -> None:
        if self._stamp is not None:
            self.map[(ONLINE_CURRENT_LOCATION, *self._stamp)] = 0.0
        row, col = self.world_to_cell(x_m, y_m)
        k = self.config.location_stamp_cells
        lo = k // 2
        size = self.config.map_size_cells
        rows = slice(min(max(row - lo, 0), size), min(max(row - lo + k, 0), size))
        cols = slice(min(max(col - lo, 0), size), min(max(col - lo + k, 0), size))
        self.map[ONLINE_CURRENT_LOCATION, rows, cols] = 1.0
        self.map[ONLINE_PAST_LOCATIONS, rows, cols] = 1.0
        self._stamp = (rows, cols)

    def _require_reset(self) -> tuple[float, float, float]:
        if self._pose is None:
            raise RuntimeError("SemanticMapper.reset(x_m, y_m) must be called before use")
        return self._pose


class _Evidence:
    """The per-cell sums of :class:`CategoryEvidence` for one episode's map."""

    def __init__(self, rule: CategoryEvidence, size: int, max_depth_m: float) -> None:
        self.rule = rule
        self.max_depth_m = float(max_depth_m)
        self.seen = np.zeros((size, size), np.float32)
        self.hits = np.zeros((NUM_SEMANTIC_CHANNELS, size, size), np.float32)
        self.frames = np.zeros((NUM_SEMANTIC_CHANNELS, size, size), np.uint16)
        # channels with any evidence yet: only these can change when a cell is seen again
        self.touched = np.zeros(NUM_SEMANTIC_CHANNELS, bool)

    def clear(self) -> None:
        self.seen.fill(0.0)
        self.hits.fill(0.0)
        self.frames.fill(0)
        self.touched[:] = False

    def weights(self, fwd_m: np.ndarray, pixels: np.ndarray, label_img: np.ndarray) -> np.ndarray:
        rule = self.rule
        span = max(1e-6, self.max_depth_m - rule.near_m)
        t = np.clip((fwd_m - np.float32(rule.near_m)) / np.float32(span), 0.0, 1.0)
        w = 1.0 - t * np.float32(1.0 - rule.far_weight)
        lab = label_img
        edge = np.zeros(lab.shape, bool)
        edge[1:, :] |= lab[1:, :] != lab[:-1, :]
        edge[:-1, :] |= lab[:-1, :] != lab[1:, :]
        edge[:, 1:] |= lab[:, 1:] != lab[:, :-1]
        edge[:, :-1] |= lab[:, :-1] != lab[:, 1:]
        w[edge.ravel()[pixels]] *= np.float32(rule.edge_weight)
        return w.astype(np.float32)

    def fuse(
        self,
        semantic: np.ndarray,  # (16, S, S) view of the map's category channels
        box: tuple[slice, slice],
        band_local: np.ndarray,
        lab: np.ndarray,
        fwd_m: np.ndarray,
        pixels: np.ndarray,
        label_img: np.ndarray,
    ) -> None:
        rule = self.rule
        bh, bw = box[0].stop - box[0].start, box[1].stop - box[1].start
        n = bh * bw
        w = self.weights(fwd_m, pixels, label_img)
        self.seen[box] += np.bincount(band_local, weights=w, minlength=n).reshape(bh, bw)
        labelled = lab >= LABEL_OFFSET
        for value in np.unique(lab[labelled]):
            sel = lab == value
            counts = np.bincount(band_local[sel], weights=w[sel], minlength=n).reshape(bh, bw)
            k = int(value) - LABEL_OFFSET
            self.hits[k][box] += counts
            self.frames[k][box] += counts > 0
            self.touched[k] = True
        seen = self.seen[box]
        for k in np.flatnonzero(self.touched):
            hits = self.hits[k][box]
            mapped = (
                (hits >= rule.min_hits)
                & (hits >= np.float32(rule.min_ratio) * seen)
                & (self.frames[k][box] >= rule.min_frames)
            )
            semantic[k][box] = mapped


def _fuse_counts(target: np.ndarray, counts: np.ndarray, threshold: float) -> None:
    # Counts are non-negative, so SemExp's clamp to [0, 1] is only the upper bound.
    value = np.minimum(counts.astype(np.float32) / np.float32(threshold), np.float32(1.0))
    np.maximum(target, value, out=target)


def _finite(value: float, name: str) -> float:
    v = float(value)
    if not np.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


def _check_labels(labels: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(labels)
    if arr.shape != shape:
        raise ValueError(f"labels have shape {arr.shape}, expected the depth image's {shape}")
    if not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"labels must be an integer image, got dtype {arr.dtype}")
    if arr.size and (int(arr.min()) < 0 or int(arr.max()) > LABEL_OTHER):
        raise ValueError(
            f"labels must lie in [0, {LABEL_OTHER}] (0 none, object index + {LABEL_OFFSET}, "
            f"{LABEL_OTHER} other), got [{int(arr.min())}, {int(arr.max())}]"
        )
    return arr


def model_input(semantic_map: np.ndarray) -> np.ndarray:
    """PONI's network input from the online map (lrog_spec 2.2, ``model_pf.do_proc``).

    ``semantic_map``: (20, H, W) or (B, 20, H, W) in ``ONLINE_MAP_CHANNELS`` order. Returns
    float32 (17, H, W) or (B, 17, H, W): ch0 free = (obstacle < 0.5) & (explored >= 0.5),
    ch1 obstacle, ch2..16 the 15 object channels (the "other" channel is dropped).
    """
    m = np.asarray(semantic_map)
    if m.ndim not in (3, 4) or m.shape[-3] != NUM_MAP_CHANNELS:
        raise ValueError(
            f"expected a ({NUM_MAP_CHANNELS}, H, W) or (B, {NUM_MAP_CHANNELS}, H, W) map, "
            f"got shape {m.shape}"
        )
    out = np.empty((*m.shape[:-3], MODEL_INPUT_CHANNELS, *m.shape[-2:]), np.float32)
    obstacle = m[..., ONLINE_OBSTACLE, :, :]
    out[..., 0, :, :] = (obstacle < 0.5) & (m[..., ONLINE_EXPLORED, :, :] >= 0.5)
    out[..., 1, :, :] = obstacle
    first = ONLINE_CATEGORY_OFFSET
    out[..., 2:, :, :] = m[..., first : first + len(GIBSON_OBJECTS), :, :]
    return out


def _union(boxes: list[tuple[slice, slice]]) -> tuple[slice, slice]:
    r0 = min(b[0].start for b in boxes)
    r1 = max(b[0].stop for b in boxes)
    c0 = min(b[1].start for b in boxes)
    c1 = max(b[1].stop for b in boxes)
    return slice(r0, r1), slice(c0, c1)
