"""Where a world-owning service (the sim, the virtual camera) gets its house and episodes.

Consumes an :class:`EpisodeSourceConfig` (a house spec, the paths a Gibson house needs, an
episode file or the sampling settings) and a reset request's house / target / index; produces the
:class:`~lrognav.world.house.House`, its :class:`~lrognav.world.episodes.Episode` list and the
episode a reset picks. The services' configs extend the dataclass, so both read the same fields
from the same environment variables; the research-data root is passed in, never read here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from lrognav.categories import GIBSON_OBJECTS
from lrognav.world.episodes import Episode, episodes_filename, load_episodes
from lrognav.world.house import House
from lrognav.world.sources import load_house


@dataclass(frozen=True)
class EpisodeSourceConfig:
    """The house and the episodes to run in it."""

    house: str = field(default="procedural:0", metadata={"help": "procedural:SEED or gibson:NAME"})
    maps: Path | None = field(
        default=None, metadata={"help": "SemExp train_info.pbz2 for gibson houses"}
    )
    rooms_dir: Path | None = field(default=None, metadata={"help": "3D Scene Graph .scn directory"})
    data_dir: Path | None = field(
        default=None, metadata={"help": "research data root (default $LROGNAV_DATA_DIR)"}
    )
    episodes: Path | None = field(
        default=None,
        metadata={"help": "SemExp episodes file or directory (default: sample n_episodes)"},
    )
    n_episodes: int = field(default=20, metadata={"help": "episodes to sample when none are given"})
    seed: int = field(
        default=0, metadata={"help": "episode sampling seed (sim: odometry noise too)"}
    )
    episode_index: int = field(default=0, metadata={"help": "episode to start at boot"})
    target: str | None = field(
        default=None, metadata={"help": "only episodes with this goal category"}
    )

    def __post_init__(self) -> None:
        if self.target is not None and self.target not in GIBSON_OBJECTS:
            raise ValueError(
                f"unknown target {self.target!r}; expected one of {', '.join(GIBSON_OBJECTS)}"
            )


def load_house_episodes(
    cfg: EpisodeSourceConfig, spec: str, data_dir: Path | None = None
) -> tuple[House, list[Episode]]:
    """House ``spec`` and its episodes: those of ``cfg.episodes`` (a file, or a folder holding
    ``<House>_episodes.json.gz``), else ``cfg.n_episodes`` sampled with ``cfg.seed`` exactly
    as ``lrognav eval`` samples them.
    ``data_dir``: the research-data root when ``cfg.data_dir`` is not set."""
    house = load_house(
        spec, maps=cfg.maps, rooms_dir=cfg.rooms_dir, data_dir=cfg.data_dir or data_dir
    )
    if cfg.episodes is not None:
        path = cfg.episodes
        if path.is_dir():
            path = path / episodes_filename(house.name)
        episodes = load_episodes(path)
        episodes = [e for e in episodes if e.house_name == house.name] or episodes
    else:
        from lrognav.world.visibility import sample_visible_episodes  # renders: imported late

        episodes = sample_visible_episodes(house, cfg.n_episodes, seed=cfg.seed)
    if not episodes:
        raise ValueError(f"house {house.name} has no usable episodes")
    return house, episodes


def pick_episode(
    cfg: EpisodeSourceConfig,
    house: House,
    episodes: list[Episode],
    target: str | None = None,
    index: int | None = None,
) -> Episode:
    """The episode a reset asks for: the ``index``-th (default ``cfg.episode_index``, modulo
    the count) of those for ``target`` (default ``cfg.target``; None: any)."""
    target = target or cfg.target
    pool = [e for e in episodes if target is None or e.goal_category == target]
    if not pool:
        raise ValueError(f"house {house.name} has no episode for target {target!r}")
    return pool[(cfg.episode_index if index is None else index) % len(pool)]
