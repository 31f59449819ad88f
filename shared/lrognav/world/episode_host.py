"""The episode host: one house with its renderer, and SemExp's judge for one episode at a time.

Consumes a :class:`~lrognav.world.house.House`, an :class:`~lrognav.world.episodes.Episode` and,
after every step, where the agent stands and how far it went; produces the episode's goal
distance, its :class:`EpisodeProgress` (what a status message reports) and, once STOP is called
or the step limit is reached, its :class:`~lrognav.world.metrics.EpisodeResult`.

:class:`~lrognav.world.simulator.Simulator` (which moves its agent, Habitat-style) and
:class:`~lrognav.camera.virtual.VirtualCamera` (which follows a base's odometry) are both
episode hosts: loading a house, starting, scoring and ending an episode is done here, once;
how the agent gets where it stands stays theirs.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import TYPE_CHECKING, Generic, Protocol, Self, TypeVar

from lrognav.messages import Pose2D
from lrognav.world.episodes import Episode
from lrognav.world.house import House
from lrognav.world.metrics import (
    EpisodeResult,
    EpisodeScorer,
    GoalDistanceField,
    StepRecord,
    goal_distance_field,
)

if TYPE_CHECKING:
    from lrognav.world.render import RenderedFrame


class FrameSource(Protocol):
    """What a host needs from a renderer (``lrognav.world.render.Renderer`` fits)."""

    def render(self, x_m: float, y_m: float, yaw_rad: float) -> RenderedFrame: ...

    def close(self) -> None: ...


class EpisodeRules(Protocol):
    """The settings a host judges by (the simulator's and the virtual camera's configs)."""

    @property
    def max_steps(self) -> int: ...

    @property
    def goal_radius_m(self) -> float: ...

    @property
    def stop_tolerance_m(self) -> float: ...


ConfigT = TypeVar("ConfigT", bound=EpisodeRules)


@dataclass(frozen=True)
class EpisodeProgress:
    """Where the episode stands: ``path_length_m`` travelled so far, ``distance_to_goal_m``
    geodesic from where the agent stands (inf off the goal's reach), ``result`` once it ended."""

    done: bool
    step: int
    path_length_m: float
    distance_to_goal_m: float
    result: EpisodeResult | None


class EpisodeHost(ABC, Generic[ConfigT]):
    """A house, its renderer and one episode at a time, judged by SemExp's rules.

    Subclasses place and move the agent: :meth:`_fit` builds what the agent needs of a new house,
    :meth:`_position` says where it stands; their ``reset`` calls :meth:`_prepare` and then
    :meth:`_begin` with the pose the episode is scored from, and every step calls :meth:`_score`.
    """

    _LOAD_HINT = "reset()"  # how a house gets loaded, for the error when none is

    def __init__(
        self,
        config: ConfigT,
        renderer_factory: Callable[[House, ConfigT], FrameSource] | None,
    ) -> None:
        self.config = config
        self._factory = renderer_factory
        self._renderer: FrameSource | None = None
        self._house: House | None = None
        self._scorer = EpisodeScorer(
            config.max_steps,
            config.stop_tolerance_m,
            object_boundary_m=config.goal_radius_m,
        )
        self._episode: Episode | None = None
        self._field: GoalDistanceField | None = None

    # ---- lifetime -----------------------------------------------------------------------------
    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self._house = None

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # ---- houses -------------------------------------------------------------------------------
    @property
    def house(self) -> House:
        if self._house is None:
            raise RuntimeError(f"no house loaded; call {self._LOAD_HINT} first")
        return self._house

    def _load_house(self, house: House) -> None:
        if house is self._house:
            return
        # Cleared first so that a failing renderer factory leaves no half-loaded house behind.
        self.close()
        self._fit(house)
        if self._factory is not None:
            self._renderer = self._factory(house, self.config)
        self._house = house

    def _fit(self, house: House) -> None:
        """Build what the agent needs of ``house`` (its footprint) before it is loaded."""

    # ---- episodes -----------------------------------------------------------------------------
    @property
    def episode(self) -> Episode:
        if self._episode is None:
            raise RuntimeError("no episode; call reset() first")
        return self._episode

    @property
    def running(self) -> bool:
        return self._episode is not None and not self._scorer.done

    @property
    def done(self) -> bool:
        return self._episode is not None and self._scorer.done

    @property
    def steps(self) -> int:
        return self._scorer.steps

    @property
    def path_length_m(self) -> float:
        """Distance actually travelled in the current episode so far."""
        return float(self._scorer.path_length.get()) if self._episode is not None else 0.0

    def result(self) -> EpisodeResult | None:
        return self._scorer.result() if self.done else None

    def distance_to_goal_m(self) -> float:
        """Geodesic distance from where the agent stands to the goal (inf without an episode)."""
        if self._field is None:
            return math.inf
        pose = self._position()
        return math.inf if pose is None else self._field.at(pose.x_m, pose.y_m)

    def progress(self) -> EpisodeProgress:
        return EpisodeProgress(
            done=self.done,
            step=self.steps,
            path_length_m=self.path_length_m,
            distance_to_goal_m=self.distance_to_goal_m(),
            result=self.result(),
        )

    @abstractmethod
    def _position(self) -> Pose2D | None:
        """Where the agent stands (house frame), None before it was placed."""

    def _prepare(self, house: House, episode: Episode) -> GoalDistanceField:
        """End the current episode, load ``house``; ``episode``'s goal distance field."""
        if episode.house_name != house.name:
            raise ValueError(
                f"episode {episode.episode_id} is for house {episode.house_name!r}, "
                f"not {house.name!r}"
            )
        self._episode = None
        self._load_house(house)
        return goal_distance_field(house, episode.goal_category, self.config.goal_radius_m)

    def _begin(
        self, episode: Episode, field: GoalDistanceField, start_x_m: float, start_y_m: float
    ) -> None:
        """Start scoring ``episode`` from the agent's start position."""
        self._field = field
        self._scorer.reset(field, start_x_m, start_y_m)
        self._episode = episode

    def _check_running(self) -> None:
        if self._episode is None:
            raise RuntimeError("no episode; call reset() first")
        if self._scorer.done:
            raise RuntimeError(
                f"episode {self._episode.episode_id} is over; call reset() for the next one"
            )

    def _score(self, x_m: float, y_m: float, path_increment_m: float, stopped: bool) -> None:
        """Record one step (STOP included) and where it left the agent."""
        self._scorer.update(
            StepRecord(x_m=x_m, y_m=y_m, path_increment_m=path_increment_m, stopped=stopped)
        )
