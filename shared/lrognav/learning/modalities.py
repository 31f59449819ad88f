"""The extra inputs the paper's network reads besides the map, from the partial map only.

Consumes a crop's **partial** object and room maps (bit-packed ``(H, W) uint32`` codes, or
``(C, H, W) bool`` planes through :func:`extra_modalities`) and an O2R score matrix (objects x
rooms); produces :class:`Modalities`:

- per object category (15): whether an instance is mapped, and the distance (m) and direction
  from the agent (the crop centre) to the nearest mapped instance
  (:func:`lrognav.inference.inputs.nearest_instances`, the run time's too). Instances are the
  connected components of the category's partial-map channel (8-connected, as PONI's
  ``dirs``/``locs`` call really computes; ``DatasetConfig.component_connectivity``) and
  "nearest" is by centroid;
  direction = ``atan2(d_row, d_col)`` in the crop frame (counter-clockwise from the crop's +x
  axis in the house's right-handed frame), in (-pi, pi], and its 8-way bin
  ``round(direction / 45 deg) mod 8`` (PONI's bins have no wrap-around, lrog_spec 9.9). Absent:
  distance ``-1``, direction ``0``, bin ``8``.
- the room at the agent: the partial room map's room at the crop centre; if that cell has none,
  the most common room within ``AGENT_ROOM_WINDOW_M`` of it (ties: lower index); ``-1`` if none.
  The centre is a waypoint, so it and that window are always visible: this is the complete room
  map's room at the agent, as the paper trains, without anything from outside the partial map.
- the ``k`` rooms with the highest O2R score for every object (ties: lower room index), the LLM
  prior, and their scores (:func:`lrognav.inference.inputs.top_k_rooms`).

Why only the partial map: the released code computes ``dirs``/``locs`` from the complete map
(lrog_spec 9.9), which leaks the answer into the input; the tests change the complete map outside
the visible area and check that nothing here changes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lrognav.categories import GIBSON_ROOMS, ROOM_CHANNEL_OFFSET
from lrognav.inference.inputs import nearest_instances, pack_channels, top_k_rooms
from lrognav.inference.rooms import NO_ROOM

AGENT_ROOM_WINDOW_M = 0.5


@dataclass(frozen=True, eq=False)
class Modalities:
    """Extra inputs of one sample (see the module doc); arrays indexed by object 0..14."""

    nearest_present: np.ndarray  # (15,) bool
    nearest_distance_m: np.ndarray  # (15,) float32, ABSENT_DISTANCE_M if absent
    nearest_direction_rad: np.ndarray  # (15,) float32, 0 if absent
    nearest_direction_bin: np.ndarray  # (15,) int8, ABSENT_DIRECTION_BIN if absent
    agent_room: int  # room index 0..18, -1 if none
    top_rooms: np.ndarray  # (15, k) int16 room indices, best first
    top_room_scores: np.ndarray  # (15, k) float32

    def equals(self, other: Modalities) -> bool:
        return self.agent_room == other.agent_room and all(
            np.array_equal(getattr(self, name), getattr(other, name))
            for name in (
                "nearest_present",
                "nearest_distance_m",
                "nearest_direction_rad",
                "nearest_direction_bin",
                "top_rooms",
                "top_room_scores",
            )
        )


def agent_room(input_room_code: np.ndarray, centre: tuple[int, int], resolution_m: float) -> int:
    """The room at the crop centre in a partial room-map code (see the module doc)."""
    code = np.asarray(input_room_code, dtype=np.uint32)
    r, c = centre
    half = int(round(AGENT_ROOM_WINDOW_M / resolution_m))
    here = int(code[r, c]) >> ROOM_CHANNEL_OFFSET
    if here:
        return (here & -here).bit_length() - 1  # lowest set bit; rooms are exclusive anyway
    window = code[max(r - half, 0) : r + half + 1, max(c - half, 0) : c + half + 1]
    window = window >> np.uint32(ROOM_CHANNEL_OFFSET)
    counts = np.array(
        [int(((window >> np.uint32(k)) & np.uint32(1)).sum()) for k in range(len(GIBSON_ROOMS))]
    )
    if counts.max() == 0:
        return NO_ROOM
    return int(np.argmax(counts))


def modalities_from_codes(
    input_object_code: np.ndarray,
    input_room_code: np.ndarray,
    o2r_score: np.ndarray,
    top_k: int,
    resolution_m: float,
    connectivity: int = 8,
) -> Modalities:
    """:class:`Modalities` of a crop from its partial object and room codes (agent at centre)."""
    h, w = np.asarray(input_object_code).shape
    centre = (h // 2, w // 2)
    present, distance, direction, bins = nearest_instances(
        input_object_code, centre, resolution_m, connectivity
    )
    rooms, scores = top_k_rooms(o2r_score, top_k)
    return Modalities(
        nearest_present=present,
        nearest_distance_m=distance,
        nearest_direction_rad=direction,
        nearest_direction_bin=bins,
        agent_room=agent_room(input_room_code, centre, resolution_m),
        top_rooms=rooms,
        top_room_scores=scores,
    )


def extra_modalities(
    input_objects: np.ndarray,
    input_rooms: np.ndarray,
    o2r_score: np.ndarray,
    top_k: int = 3,
    resolution_m: float = 0.05,
    connectivity: int = 8,
) -> Modalities:
    """:class:`Modalities` from ``(17, H, W)`` / ``(21, H, W)`` bool partial maps."""
    return modalities_from_codes(
        pack_channels(input_objects),
        pack_channels(input_rooms),
        o2r_score,
        top_k,
        resolution_m,
        connectivity,
    )
