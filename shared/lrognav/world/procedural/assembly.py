"""Assembly of a procedural house: one attempt per sub-seed, the first valid one is the house."""

from __future__ import annotations

import numpy as np

from lrognav.world.furniture_stats import FurnitureStats
from lrognav.world.house import NO_INSTANCE, House, Room
from lrognav.world.procedural.canvas import RoomState
from lrognav.world.procedural.config import GenerationError, ProceduralConfig
from lrognav.world.procedural.floor_plan import FloorPlan, floor_plan
from lrognav.world.procedural.free_space import is_connected_for_agent
from lrognav.world.procedural.furnishing import Furnisher, furnish
from lrognav.world.procedural.layout import room_rects, transform
from lrognav.world.procedural.objects import object_layers
from lrognav.world.procedural.programme import sample_programme

GENERATOR = "lrognav.world.procedural/1"


def _attempt(
    seed: int,
    attempt: int,
    cfg: ProceduralConfig,
    stats: FurnitureStats,
    target_navigable_m2: float | None,
) -> House | None:
    rng = np.random.default_rng(np.random.SeedSequence([seed, attempt]))
    target = _target_m2(rng, cfg, target_navigable_m2)
    # Walls and floor-standing furniture take about a fifth of the gross floor (measured).
    gross = target / 0.82
    specs = sample_programme(rng, stats, gross, cfg)
    rooms = transform(room_rects(rng, specs, cfg), int(rng.integers(8)))
    if not cfg.min_rooms <= len(rooms) <= cfg.max_rooms:
        return None
    plan = floor_plan(rng, rooms, cfg)
    if plan is None:
        return None
    states = _room_states(plan)
    fur = Furnisher(rng, stats, cfg, plan.shape, plan.keepout & plan.footprint)
    if cfg.furniture:
        furnish(fur, states, stats, cfg)
    house = _house(seed, attempt, target, cfg, stats, plan, fur)
    if not cfg.min_navigable_m2 <= house.navigable_area_m2 <= cfg.max_navigable_m2:
        return None
    if not is_connected_for_agent(house, cfg.agent_radius_m):
        return None
    return house


def _target_m2(
    rng: np.random.Generator, cfg: ProceduralConfig, target_navigable_m2: float | None
) -> float:
    """The navigable area this attempt aims at: drawn log-normal, or the caller's, clipped."""
    if target_navigable_m2 is None:
        target = float(np.exp(rng.normal(np.log(cfg.median_navigable_m2), cfg.sigma_log_navigable)))
    else:
        target = float(target_navigable_m2)
    return float(np.clip(target, cfg.min_navigable_m2 * 1.1, cfg.max_navigable_m2 * 0.9))


def _room_states(plan: FloorPlan) -> list[RoomState]:
    half = plan.half_wall
    states = []
    for i, (s, rects) in enumerate(plan.rooms):
        # Furniture goes in the main rect; an L-shaped room's wing stays open floor.
        r0, r1, c0, c1 = rects[0]
        inner = (r0 + half, r1 - half, c0 + half, c1 - half)
        states.append(RoomState(i, s.category, inner))
    return states


def _house(
    seed: int,
    attempt: int,
    target: float,
    cfg: ProceduralConfig,
    stats: FurnitureStats,
    plan: FloorPlan,
    fur: Furnisher,
) -> House:
    res = cfg.resolution_m
    h, w = plan.shape
    footprint, wall = plan.footprint, plan.wall
    obstacle = wall | fur.blocked
    navigable = footprint & ~obstacle
    room_map = np.where(footprint & ~wall, plan.label, NO_INSTANCE).astype(np.int32)
    object_map, objects = object_layers(fur.placed, (h, w))
    house_rooms = tuple(Room(i, s.category) for i, (s, _) in enumerate(plan.rooms))
    x0 = -round(w / 2) * res
    y0 = -round(h / 2) * res
    return House(
        name=f"procedural-{seed}",
        resolution_m=res,
        origin_x_m=x0,
        origin_y_m=y0,
        navigable=navigable,
        obstacle=obstacle,
        room_map=room_map,
        rooms=house_rooms,
        object_map=object_map,
        objects=objects,
        wall_height_m=cfg.wall_height_m,
        source="procedural",
        meta={
            "generator": GENERATOR,
            "seed": seed,
            "attempt": attempt,
            "target_navigable_m2": round(target, 2),
            "stats_date": stats.provenance.get("date"),
            "fixtures": fur.fixtures,
            "doors": [[d.a, d.b, *d.rows, *d.cols, int(d.opening)] for d in plan.doors],
        },
    )


def generate_house(
    seed: int,
    config: ProceduralConfig | None = None,
    stats: FurnitureStats | None = None,
    *,
    target_navigable_m2: float | None = None,
) -> House:
    """The procedural house of ``seed`` (a non-negative integer); same seed, same house.

    ``target_navigable_m2`` overrides the drawn size (the result lands near it, not on it).
    Raises :class:`GenerationError` when no attempt meets the constraints.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    cfg = config or ProceduralConfig()
    stats = stats or _default_stats()
    for attempt in range(cfg.max_attempts):
        house = _attempt(int(seed), attempt, cfg, stats, target_navigable_m2)
        if house is not None:
            return house
    raise GenerationError(
        f"seed {seed}: no house met the constraints in {cfg.max_attempts} attempts "
        f"({cfg.min_navigable_m2}-{cfg.max_navigable_m2} m2, {cfg.min_rooms}-{cfg.max_rooms} rooms)"
    )


_STATS_CACHE: list[FurnitureStats] = []


def _default_stats() -> FurnitureStats:
    if not _STATS_CACHE:
        _STATS_CACHE.append(FurnitureStats.load())
    return _STATS_CACHE[0]
