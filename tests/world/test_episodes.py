"""SemExp episode files: the Habitat -> world conversion, the loader, and the sampler."""

from __future__ import annotations

import gzip
import json
import math
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from lrognav.categories import GOAL_CATEGORIES
from lrognav.world.body import DiscFootprint
from lrognav.world.episodes import (
    Episode,
    EpisodeFormatError,
    SamplerConfig,
    check_episode,
    episodes_filename,
    habitat_position,
    habitat_rotation_from_yaw,
    load_episodes,
    sample_episodes,
    world_xy_from_habitat,
    write_episodes,
    yaw_from_habitat_rotation,
)
from lrognav.world.house import House, ObjectInstance
from lrognav.world.metrics import UnreachableGoalError, goal_distance_field

RES = 0.05
S45 = math.sin(math.radians(45))


def quat_about_y(theta_deg: float) -> list[float]:
    t = math.radians(theta_deg)
    return [0.0, math.sin(t / 2), 0.0, math.cos(t / 2)]


# ---- conversion ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("rotation", "yaw_deg", "looks_along"),
    [
        ([0.0, 0.0, 0.0, 1.0], 180.0, "-z_h = world -x"),
        ([0.0, -S45, 0.0, S45], 90.0, "+x_h = world +y"),
        ([0.0, S45, 0.0, S45], -90.0, "-x_h = world -y"),
        ([0.0, 1.0, 0.0, 0.0], 0.0, "+z_h = world +x"),
        (quat_about_y(-150.0), 30.0, "30 deg north of east"),
        ([0.0, -2 * S45, 0.0, 2 * S45], 90.0, "not normalised"),
        ([0.0, S45, 0.0, -S45], 90.0, "-q is the same rotation"),
    ],
)
def test_yaw_from_habitat_rotation(rotation: list[float], yaw_deg: float, looks_along: str) -> None:
    yaw = yaw_from_habitat_rotation(rotation)
    assert abs(math.remainder(math.degrees(yaw) - yaw_deg, 360.0)) < 1e-9, looks_along


def test_rotation_round_trip() -> None:
    for yaw_deg in np.linspace(-180, 179, 37):
        q = habitat_rotation_from_yaw(math.radians(yaw_deg))
        assert q[3] >= 0 and q[0] == q[2] == 0.0
        assert math.degrees(yaw_from_habitat_rotation(q)) == pytest.approx(yaw_deg, abs=1e-9)


def test_tilted_rotation_is_refused() -> None:
    tilt = [math.sin(math.radians(40)), 0.0, 0.0, math.cos(math.radians(40))]  # 80 deg about x
    with pytest.raises(EpisodeFormatError, match="vertical"):
        yaw_from_habitat_rotation(tilt)
    with pytest.raises(EpisodeFormatError, match="zero"):
        yaw_from_habitat_rotation([0, 0, 0, 0])


def test_position_conversion_matches_the_semexp_cell_rule() -> None:
    # SemExp: row = int((x_h - origin_cm[1] / 100) * 20), col = int((z_h - origin_cm[0] / 100) * 20)
    origin_cm = (-1234, 567)
    house = make_house(
        np.ones((300, 300), bool), {}, origin=(origin_cm[0] / 100, origin_cm[1] / 100)
    )
    rng = np.random.default_rng(0)
    for _ in range(50):
        x_h = origin_cm[1] / 100 + rng.uniform(0, 14.9)
        z_h = origin_cm[0] / 100 + rng.uniform(0, 14.9)
        x, y = world_xy_from_habitat([x_h, 0.13, z_h])
        assert house.world_to_cell(x, y) == (
            int((x_h - origin_cm[1] / 100) * 20),
            int((z_h - origin_cm[0] / 100) * 20),
        )
        assert habitat_position(x, y, 0.13) == pytest.approx([x_h, 0.13, z_h])


# ---- loading ---------------------------------------------------------------------------------

HAND_WRITTEN = {
    "episodes": [
        {
            "episode_id": 0,
            "scene_id": "gibson_semantic/Allensville.glb",
            "start_position": [1.5, 0.05, -2.25],
            "start_rotation": [0.0, -S45, 0.0, S45],
            "object_category": "bed",
            "object_id": 3,
            "floor_id": 0,
            "info": {"geodesic_distance": 4.2},
        },
        {
            "episode_id": 1,
            "scene_id": "gibson_semantic/Allensville.glb",
            "start_position": [0.0, 0.05, 3.0],
            "start_rotation": [0.0, 0.0, 0.0, 1.0],
            "object_category": "tv",
            "object_id": 5,
            "floor_id": 0,
        },
    ]
}


def write_json_gz(path: Path, payload: object) -> Path:
    with gzip.open(path, "wt", encoding="utf-8") as fh:
        json.dump(payload, fh)
    return path


def test_load_a_hand_written_file(tmp_path: Path) -> None:
    eps = load_episodes(write_json_gz(tmp_path / "Allensville_episodes.json.gz", HAND_WRITTEN))
    assert [e.episode_id for e in eps] == [0, 1]
    e = eps[0]
    assert e.house_name == "Allensville"
    assert (e.start.x_m, e.start.y_m) == pytest.approx((-2.25, 1.5))
    assert math.degrees(e.start.yaw_rad) == pytest.approx(90.0)
    assert e.goal_category == e.object_category == "bed" and e.object_id == 3
    assert e.info == {"geodesic_distance": 4.2}
    assert math.degrees(eps[1].start.yaw_rad) == pytest.approx(-180.0)
    # Written back, the records are the same.
    again = write_episodes(tmp_path / "again.json.gz", eps)
    with gzip.open(again, "rt") as fh:
        assert json.load(fh) == HAND_WRITTEN


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"object_id": 2}, "does not match"),
        ({"object_category": "oven", "object_id": 7}, "not one of"),
        ({"start_position": [1.0, 2.0]}, r"\[x, y, z\]"),
        ({"start_rotation": None}, "start_rotation"),
    ],
)
def test_malformed_records_are_refused(tmp_path: Path, change: dict, message: str) -> None:
    record = dict(HAND_WRITTEN["episodes"][0], **change)
    path = write_json_gz(tmp_path / "x.json.gz", {"episodes": [record]})
    with pytest.raises(EpisodeFormatError, match=message):
        load_episodes(path)


def test_malformed_files_are_refused(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        load_episodes(tmp_path / "missing.json.gz")
    (tmp_path / "bad.json.gz").write_bytes(b"not gzip")
    with pytest.raises(EpisodeFormatError, match="gzip"):
        load_episodes(tmp_path / "bad.json.gz")
    with pytest.raises(EpisodeFormatError, match="top level"):
        load_episodes(write_json_gz(tmp_path / "list.json.gz", [1, 2]))
    whole = write_json_gz(tmp_path / "whole.json.gz", HAND_WRITTEN).read_bytes()
    (tmp_path / "cut.json.gz").write_bytes(whole[: len(whole) // 2])  # a copy cut short
    with pytest.raises(EpisodeFormatError, match="not a \\(gzip\\) JSON episode file"):
        load_episodes(tmp_path / "cut.json.gz")
    record = {k: v for k, v in HAND_WRITTEN["episodes"][0].items() if k != "scene_id"}
    with pytest.raises(EpisodeFormatError, match="missing scene_id"):
        load_episodes(write_json_gz(tmp_path / "m.json.gz", {"episodes": [record]}))


def test_episodes_filename() -> None:
    assert episodes_filename("Allensville") == "Allensville_episodes.json.gz"
    assert episodes_filename("procedural:7") == "procedural_7_episodes.json.gz"


# ---- sampling --------------------------------------------------------------------------------


def make_house(
    navigable: np.ndarray,
    objects: dict[str, list[tuple[slice, slice]]],
    origin: tuple[float, float] = (0.0, 0.0),
    name: str = "episodes-test",
) -> House:
    """A house whose object boxes are obstacles; several boxes per category allowed."""
    object_map = np.full(navigable.shape, -1, np.int32)
    instances = []
    for category, boxes in objects.items():
        for box in boxes:
            object_map[box] = len(instances)
            instances.append(ObjectInstance(len(instances), category, 0.0, 0.8))
    nav = navigable & (object_map < 0)
    return House(
        name=name,
        resolution_m=RES,
        origin_x_m=origin[0],
        origin_y_m=origin[1],
        navigable=nav,
        obstacle=~nav,
        room_map=np.full(navigable.shape, -1, np.int32),
        rooms=(),
        object_map=object_map,
        objects=tuple(instances),
        meta={"floor_height_m": 0.1},
    )


@pytest.fixture(scope="module")
def two_rooms() -> House:
    """Two rooms joined by a 0.8 m door; chair, couch, bed, tv; a toilet in a sealed closet.

    The closet is more than 1 m from the east room, so the toilet's goal region (which reaches
    through walls, as SemExp's does) does not leak into it.
    """
    nav = np.zeros((80, 200), bool)
    nav[0:80, 0:80] = True  # west room
    nav[0:80, 90:160] = True  # east room
    nav[36:52, 80:90] = True  # door
    nav[0:20, 185:200] = True  # closet, sealed off from the east room by columns 160-184
    objects = {
        "chair": [(slice(5, 12), slice(5, 12)), (slice(60, 66), slice(100, 106))],
        "couch": [(slice(70, 78), slice(20, 50))],
        "bed": [(slice(10, 40), slice(120, 150))],
        "tv": [(slice(40, 44), slice(0, 2))],
        "toilet": [(slice(2, 8), slice(192, 196))],
    }
    return make_house(nav, objects, origin=(-3.0, 1.0))


def test_sampler_constraints(two_rooms: House) -> None:
    cfg = SamplerConfig(min_geodesic_m=1.5)
    eps = sample_episodes(two_rooms, 40, seed=5, config=cfg)
    assert len(eps) == 40
    counts = Counter(e.goal_category for e in eps)
    # The toilet's closet cannot be entered; potted plant is absent: four usable categories.
    assert set(counts) == {"chair", "couch", "bed", "tv"}
    assert max(counts.values()) - min(counts.values()) <= 1
    fp = DiscFootprint.from_house(two_rooms)
    for e in eps:
        check_episode(two_rooms, e)
        assert fp.is_valid(e.start.x_m, e.start.y_m)
        d = goal_distance_field(two_rooms, e.goal_category).at(e.start.x_m, e.start.y_m)
        assert 1.5 <= d < math.inf
        assert e.info["geodesic_distance"] == pytest.approx(d, abs=1e-4)
        assert e.scene_id == "procedural/episodes-test.glb" and e.house_name == "episodes-test"
        assert e.start_position[1] == 0.1
        assert yaw_from_habitat_rotation(e.start_rotation) == pytest.approx(e.start.yaw_rad)
        assert world_xy_from_habitat(e.start_position) == pytest.approx((e.start.x_m, e.start.y_m))


def test_sampler_is_deterministic_per_seed(two_rooms: House) -> None:
    a = sample_episodes(two_rooms, 12, seed=1)
    b = sample_episodes(two_rooms, 12, seed=1)
    c = sample_episodes(two_rooms, 12, seed=2)
    assert a == b
    assert [e.start for e in a] != [e.start for e in c]


def test_sampled_file_round_trips(two_rooms: House, tmp_path: Path) -> None:
    eps = sample_episodes(two_rooms, 10, seed=3)
    path = write_episodes(tmp_path / episodes_filename(two_rooms.name), eps)
    loaded = load_episodes(path)
    assert [e.to_semexp() for e in loaded] == [e.to_semexp() for e in eps]
    for a, b in zip(loaded, eps, strict=True):
        assert a.start.x_m == pytest.approx(b.start.x_m)
        assert a.start.y_m == pytest.approx(b.start.y_m)
        assert a.start.yaw_rad == pytest.approx(b.start.yaw_rad)


def test_sampler_refuses_a_house_without_reachable_goals(two_rooms: House) -> None:
    with pytest.raises(UnreachableGoalError, match="none of"):
        sample_episodes(two_rooms, 3, config=SamplerConfig(categories=("toilet", "potted plant")))
    with pytest.raises(UnreachableGoalError):
        sample_episodes(
            two_rooms, 3, config=SamplerConfig(min_geodesic_m=50.0, max_geodesic_m=60.0)
        )
    with pytest.raises(ValueError, match="positive"):
        sample_episodes(two_rooms, 0)


def test_check_episode_flags_a_start_off_the_valid_set(two_rooms: House) -> None:
    e = sample_episodes(two_rooms, 1, seed=0)[0]
    wall_x, wall_y = two_rooms.cell_to_world(10, 80)  # inside the wall west of the closet row
    bad = Episode(
        **{**e.__dict__, "start": e.start.model_copy(update={"x_m": wall_x, "y_m": wall_y})}
    )
    with pytest.raises(ValueError, match="not a valid position"):
        check_episode(two_rooms, bad)


GIBSON_MAPS = "gibson_semexp_v1.1/train/train_info.pbz2"


@pytest.mark.shared_data
def test_sample_20_episodes_on_a_gibson_floor(data_dir: Path, tmp_path: Path) -> None:
    from lrognav.world.gibson import load_gibson_house

    house = load_gibson_house("Allensville", data_dir / GIBSON_MAPS)
    eps = sample_episodes(house, 20, seed=0)
    assert len(eps) == 20
    present = {c for c in GOAL_CATEGORIES if house.category_mask(c).any()}
    counts = Counter(e.goal_category for e in eps)
    assert set(counts) <= present
    assert max(counts.values()) - min(counts.values()) <= 1
    for e in eps:
        check_episode(house, e)
        assert goal_distance_field(house, e.goal_category).at(e.start.x_m, e.start.y_m) >= 1.0
    path = write_episodes(tmp_path / episodes_filename(house.name), eps)
    assert path.name == "Allensville_episodes.json.gz"
    loaded = load_episodes(path)
    assert [e.to_semexp() for e in loaded] == [e.to_semexp() for e in eps]
    assert {e.scene_id for e in loaded} == {"gibson_semantic/Allensville.glb"}
    # The Habitat positions written land on SemExp's cells of the same floor.
    origin_cm = house.meta["origin_cm"]
    for e in loaded:
        x_h, _, z_h = e.start_position
        row = int((x_h - origin_cm[1] / 100) * 20)
        col = int((z_h - origin_cm[0] / 100) * 20)
        assert house.world_to_cell(e.start.x_m, e.start.y_m) == (row, col)
        assert house.navigable[row, col]


# ---- command line ----------------------------------------------------------------------------


def test_cli_sample_and_show(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from lrognav.cli import main

    args = ["episodes", "sample", "--house", "procedural:1", "--n", "12", "--out", str(tmp_path)]
    assert main([*args, "--seed", "4"]) == 0
    path = tmp_path / "procedural-1_episodes.json.gz"
    assert f"wrote 12 episodes of house procedural-1 to {path}" in capsys.readouterr().out
    eps = load_episodes(path)
    assert len(eps) == 12 and {e.house_name for e in eps} == {"procedural-1"}
    counts = Counter(e.goal_category for e in eps)
    assert max(counts.values()) - min(counts.values()) <= 1

    assert main(["episodes", "show", str(path), "--limit", "3"]) == 0
    out = capsys.readouterr().out
    assert "12 episodes" in out and "procedural-1 (12)" in out and "9 more" in out
    assert main(["episodes", "show", str(path), "--json"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 12 and json.loads(lines[0])["start_pose"]["x_m"] == eps[0].start.x_m

    assert main(["episodes", "show", str(tmp_path / "none.json.gz")]) == 2
    assert "not found" in capsys.readouterr().err
    assert main([*args, "--min-geodesic-m", "500", "--max-geodesic-m", "600"]) == 2
    assert "none of" in capsys.readouterr().err


def test_houses_do_not_all_drop_the_same_category() -> None:
    """n = 5 of 6 categories per house: which one is left out must vary from house to house."""
    from lrognav.world.procedural import generate_house

    seen = set()
    for seed in range(6):
        seen |= {e.goal_category for e in sample_episodes(generate_house(seed), 5, seed=0)}
    assert seen == set(GOAL_CATEGORIES)


# ---- the SemExp distance target (issue 14) ---------------------------------------------------

# Tolerance of the histogram checks: the largest gap between the sampled and the target CDF
# (Kolmogorov-Smirnov statistic). For n = 600 draws from the target itself, 95 % of samples stay
# under 1.36 / sqrt(600) = 0.056; 0.07 leaves room for the 0.25 m binning.
KS_TOLERANCE = 0.07


def _ks(distances: np.ndarray) -> float:
    from lrognav.world.episodes import semexp_distance_cdf

    d = np.sort(distances)
    target = semexp_distance_cdf(d)
    n = d.size
    return float(max(np.max(np.arange(1, n + 1) / n - target), np.max(target - np.arange(n) / n)))


def test_target_distribution_is_semexps() -> None:
    from lrognav.world.episodes import SEMEXP_MAX_GEODESIC_M, semexp_distance_cdf

    d = np.linspace(1.0, SEMEXP_MAX_GEODESIC_M, 100_001)
    cdf = semexp_distance_cdf(d)
    mean = float(np.trapezoid(d * np.gradient(cdf, d), d))
    assert cdf[0] == 0.0 and cdf[-1] == pytest.approx(1.0)
    assert mean == pytest.approx(3.8, abs=0.02)
    assert d[np.searchsorted(cdf, 0.5)] == pytest.approx(3.0, abs=0.02)


def test_sampled_distances_follow_the_target_where_the_house_offers_them() -> None:
    """A 16 m corridor offers every distance from 1 to 14.8 m; uniform cells would not match."""
    nav = np.zeros((24, 340), bool)
    nav[2:22, 2:338] = True
    house = make_house(nav, {"chair": [(slice(4, 20), slice(2, 8))]}, name="corridor")
    cfg = SamplerConfig(bin_weights=None)
    d = np.array([e.info["geodesic_distance"] for e in sample_episodes(house, 600, 0, cfg)])
    assert d.min() >= 1.0 and d.max() <= 14.8
    assert _ks(d) < KS_TOLERANCE
    assert np.mean(d) == pytest.approx(3.8, abs=0.3) and np.median(d) == pytest.approx(3.0, abs=0.3)
    uniform = SamplerConfig(distance_profile="uniform")
    d_uniform = np.array(
        [e.info["geodesic_distance"] for e in sample_episodes(house, 600, 0, uniform)]
    )
    assert _ks(d_uniform) > 3 * KS_TOLERANCE


@pytest.mark.shared_data
@pytest.mark.slow
def test_training_floor_set_matches_semexp_distances(data_dir: Path) -> None:
    """The 500 episodes of the closing note (20 per floor, seed 0, calibrated bin weights)."""
    from lrognav.world.gibson import GIBSON_TRAIN_SCENES
    from lrognav.world.sources import load_house

    d = []
    for name in GIBSON_TRAIN_SCENES:
        house = load_house(f"gibson:{name}", data_dir=data_dir)
        d += [e.info["geodesic_distance"] for e in sample_episodes(house, 20, seed=0)]
    d = np.array(d)
    assert d.size == 500 and d.max() <= 14.8
    assert np.mean(d) == pytest.approx(3.8, abs=0.25)
    assert np.median(d) == pytest.approx(3.0, abs=0.25)
    assert _ks(d) < 2 * KS_TOLERANCE  # 25 floors cannot offer every distance for every goal


def test_cli_sample_without_a_gl_backend_is_one_clear_line(tmp_path: Path) -> None:
    import subprocess
    import sys

    env = {**__import__("os").environ, "MUJOCO_GL": "bogus"}
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "lrognav.cli",
            "episodes",
            "sample",
            "--n",
            "2",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr
    assert "MUJOCO_GL=bogus" in proc.stderr and "--any-visibility" in proc.stderr
