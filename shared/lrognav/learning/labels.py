"""Frontier labels of a partial-map crop: object, area and O2R potentials (lrog_spec 3.5).

Consumes a crop's partial (input) map and complete map, as bit-packed ``(H, W) uint32`` codes
(bit k = channel k, :func:`~lrognav.inference.inputs.pack_channels`) or as ``(C, H, W) bool``
planes (:func:`frontier_labels`), the FMM distances to every object channel in metres and the
room category per cell; produces the frontier cells, the label support (the dilated frontier
mask) and the three potentials, plus PONI's two masks.

As PONI's ``SemanticMapPrecomputedDataset.get_masks_and_labels`` (srama2512/PONI @ 30682c2):
- free = input floor, max-pooled 7 x 7 once; explored = any input channel | free; unknown = not
  explored; frontier = free cell with an unknown 4-neighbour, cells beyond the crop count as
  known (zero padding). Frontier mask ``F7`` = frontier max-pooled 7 x 7.
- ``pf_mask`` = any(complete map) & F7 (frontier scaling 1, non-visible and visible 0) and
  ``loss_mask`` = any(complete map), which the trainer replicates over channels.
- Object potential per channel: ``clip((d_max - d) / d_max, 0, 1) * pf_mask``.
- Area potential: connected components of complete floor & not explored-in-input (the raw
  input, not the dilated free map), 8-connected as PONI's call really computes (see
  ``DatasetConfig.component_connectivity``; the spec says 4); the ``area_top_contours`` (5)
  longest external contours of the frontier map (``cv2.findContours``, every boundary pixel
  kept); a component adds its area to a contour when the component dilated 5 x 5 touches a
  contour pixel; score = clip(sum / A_norm, 0, 1) with A_norm = half the complete floor area in
  the crop (or the configured constant); painted on the contour pixels in length order (longest
  first, so a shorter contour wins a shared pixel as in PONI), then max-pooled 7 x 7. **The
  component area is counted before the 5 x 5 dilation**, as PONI's code does (``comp_area`` is
  taken before ``cv2.dilate``); the spec text says "after", which the code does not do. A test
  checks this function against PONI's loop, transcribed, on generated samples.
- O2R potential (LROG): for object m, the O2R score of the complete room map's room at the cell,
  kept where the floor channel's object potential is > 0, zero where the cell has no room.

Every potential is zero outside the support ``F7``, so a sample stores values at support cells
only. The area potential's max-pool uses the frontier dilation size, as in PONI where both are 7.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from lrognav.categories import FLOOR_CHANNEL, GIBSON_OBJECTS
from lrognav.inference.inputs import pack_channels
from lrognav.inference.rooms import NO_ROOM
from lrognav.learning.config import DatasetConfig

_EPS = 1e-10
_FLOOR_BIT = np.uint32(1 << FLOOR_CHANNEL)


def max_pool(mask: np.ndarray, size: int, iterations: int = 1) -> np.ndarray:
    """``size x size`` max-pool with stride 1 and zero padding (bool or float, same dtype out)."""
    if iterations <= 0 or size <= 1:
        return mask
    kernel = np.ones((size, size), np.uint8)
    if mask.dtype == bool:
        return cv2.dilate(mask.view(np.uint8), kernel, iterations=iterations).view(bool)
    # cv2 pads a dilation with -inf, so an edge cell only sees cells inside the map, exactly
    # like a zero-padded max-pool of a non-negative map.
    return cv2.dilate(mask, kernel, iterations=iterations)


def frontiers(input_floor: np.ndarray, input_any: np.ndarray, config: DatasetConfig) -> np.ndarray:
    """PONI's frontier cells ``(H, W) bool`` on a partial map (see the module doc)."""
    free = max_pool(
        np.ascontiguousarray(input_floor, dtype=bool),
        config.free_dilation_cells,
        config.free_dilation_iters,
    )
    unknown = ~(input_any | free)
    near = np.zeros_like(unknown)
    near[:-1, :] |= unknown[1:, :]
    near[1:, :] |= unknown[:-1, :]
    near[:, :-1] |= unknown[:, 1:]
    near[:, 1:] |= unknown[:, :-1]
    return free & near


def object_potential(distance_m: np.ndarray, d_max_m: float) -> np.ndarray:
    """``clip((d_max - d) / d_max, 0, 1)`` as float32 (``inf`` distances give 0)."""
    d = np.asarray(distance_m, dtype=np.float32)
    return np.clip((np.float32(d_max_m) - d) / np.float32(d_max_m), 0.0, 1.0).astype(np.float32)


def area_potential(
    frontier: np.ndarray,
    complete_floor: np.ndarray,
    input_any: np.ndarray,
    config: DatasetConfig,
) -> np.ndarray:
    """PONI's unexplored-area potential ``(H, W) float32`` (see the module doc)."""
    res2 = config.resolution_m**2
    contours, _ = cv2.findContours(
        frontier.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE
    )
    out = np.zeros(frontier.shape, np.float32)
    if not contours:
        return out
    # sorted() is stable, so equal lengths keep findContours' order, as PONI's sort does.
    kept = sorted((c[:, 0, :] for c in contours), key=len, reverse=True)[: config.area_top_contours]
    unexplored_floor = (complete_floor & ~input_any).astype(np.uint8)
    n, comp, stats, _ = cv2.connectedComponentsWithStats(
        unexplored_floor, connectivity=config.component_connectivity, ltype=cv2.CV_32S
    )
    areas_m2 = stats[:, cv2.CC_STAT_AREA].astype(np.float64) * res2
    areas_m2[0] = 0.0
    # A component dilated k x k touches contour pixel p iff it has a cell in p's k x k window.
    half = config.area_component_dilation_cells // 2
    h, w = frontier.shape
    padded = np.pad(comp, half)
    offsets = np.arange(-half, half + 1)
    if config.area_norm_m2 is None:
        norm_m2 = float(complete_floor.sum()) * res2 / 2.0
    else:
        norm_m2 = float(config.area_norm_m2)
    scores = []
    for contour in kept:
        xs, ys = contour[:, 0], contour[:, 1]
        window = padded[
            ys[:, None, None] + half + offsets[None, :, None],
            xs[:, None, None] + half + offsets[None, None, :],
        ]
        touched = np.unique(window)
        total = float(areas_m2[touched[touched > 0]].sum()) if n > 1 else 0.0
        scores.append(np.float32(np.clip(total / (norm_m2 + _EPS), 0.0, 1.0)))
    for score, contour in zip(scores, kept, strict=True):
        out[contour[:, 1], contour[:, 0]] = score
    return max_pool(out, config.frontier_dilation_cells)


def o2r_potential(
    room_index: np.ndarray, floor_potential: np.ndarray, o2r_score: np.ndarray
) -> np.ndarray:
    """``(M, ...) float32``: O2R score of each cell's room for each object, where floor PF > 0."""
    room_index = np.asarray(room_index)
    score = np.asarray(o2r_score, dtype=np.float32)
    table = np.concatenate([score, np.zeros((score.shape[0], 1), np.float32)], axis=1)
    # NO_ROOM (-1) indexes the appended zero column.
    values = table[:, np.where(room_index == NO_ROOM, score.shape[1], room_index)]
    return np.where(np.asarray(floor_potential) > 0, values, np.float32(0.0)).astype(np.float32)


@dataclass(frozen=True)
class FrontierGeometry:
    """Frontier cells, the label support ``F7`` and the masks of one crop (all ``(H, W) bool``)."""

    frontier: np.ndarray
    support: np.ndarray
    pf_mask: np.ndarray
    loss_mask: np.ndarray
    area_pf: np.ndarray  # (H, W) float32, zero outside the support


def frontier_geometry(
    input_code: np.ndarray, complete_code: np.ndarray, config: DatasetConfig
) -> FrontierGeometry:
    """Frontiers, support, masks and area potential from bit-packed object-map codes."""
    input_any = input_code != 0
    input_floor = (input_code & _FLOOR_BIT) != 0
    complete_any = complete_code != 0
    complete_floor = (complete_code & _FLOOR_BIT) != 0
    frontier = frontiers(input_floor, input_any, config)
    support = max_pool(frontier, config.frontier_dilation_cells)
    area = area_potential(frontier, complete_floor, input_any, config)
    return FrontierGeometry(
        frontier=frontier,
        support=support,
        pf_mask=support & complete_any,
        loss_mask=complete_any,
        area_pf=area,
    )


@dataclass(frozen=True)
class Labels:
    """Dense labels of one crop: potentials and masks as the trainer reads them.

    ``object_pf`` ``(17, H, W)`` in [0, 1]; ``area_pf`` ``(1, H, W)`` in [0, 1]; ``o2r_pf``
    ``(17, H, W)`` with channels 0-1 = object PF floor/wall and 2-16 the O2R maps in [-1, 1]
    (LROG's room label tensor); ``pf_mask`` / ``loss_mask`` / ``frontier`` / ``support`` ``(H, W)``.
    """

    object_pf: np.ndarray
    area_pf: np.ndarray
    o2r_pf: np.ndarray
    frontier: np.ndarray
    support: np.ndarray
    pf_mask: np.ndarray
    loss_mask: np.ndarray


def frontier_labels(
    input_objects: np.ndarray,
    complete_objects: np.ndarray,
    distances_m: np.ndarray,
    room_index: np.ndarray,
    o2r_score: np.ndarray,
    config: DatasetConfig,
) -> Labels:
    """Dense labels from ``(17, H, W)`` partial and complete maps, distances (m) and rooms.

    The sampler computes the same values at support cells only (:func:`frontier_geometry` plus
    :func:`object_potential` / :func:`o2r_potential` on the gathered cells).
    """
    geometry = frontier_geometry(
        pack_channels(input_objects), pack_channels(complete_objects), config
    )
    object_pf = object_potential(distances_m, config.d_max_m) * geometry.pf_mask
    o2r = o2r_potential(room_index, object_pf[FLOOR_CHANNEL], o2r_score)
    if o2r.shape[0] != len(GIBSON_OBJECTS):
        raise ValueError(f"o2r_score must have {len(GIBSON_OBJECTS)} rows, got {o2r.shape[0]}")
    return Labels(
        object_pf=object_pf.astype(np.float32),
        area_pf=geometry.area_pf[None],
        o2r_pf=np.concatenate([object_pf[:2], o2r], axis=0),
        frontier=geometry.frontier,
        support=geometry.support,
        pf_mask=geometry.pf_mask,
        loss_mask=geometry.loss_mask,
    )
