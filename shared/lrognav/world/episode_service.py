"""The episode side of the services that run and judge episodes (sim, camera), without the bus.

Consumes ``sim/reset`` requests (:class:`~lrognav.messages.SimReset`, encoded on the query), the
houses and episodes a service loaded, and its host's
:class:`~lrognav.world.episode_host.EpisodeProgress`; produces which house a reset needs loaded,
the episode it asks for, and the ``SimResetReply``, ``TaskGoal`` and ``EpisodeStatus`` messages
that report the episode. The services publish them; how a reset places the agent (the sim moves
it to the start, the camera anchors the base's odometry there) stays theirs.

:class:`EpisodeJournal` is the file a restarted service resumes its episode from: a header
written when the episode starts, then one line appended per step (JSON lines).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from lrognav import codec
from lrognav import messages as m
from lrognav.errors import LrognavError
from lrognav.world.episode_host import EpisodeProgress
from lrognav.world.episode_source import EpisodeSourceConfig, pick_episode
from lrognav.world.episodes import Episode
from lrognav.world.house import House

# A Gibson house loads in seconds (its maps file is large); give the reset time.
RESET_TIMEOUT_S = 120.0


class EpisodeBook:
    """The loaded house, its episodes and the running episode of an episode service."""

    def __init__(self, cfg: EpisodeSourceConfig, max_steps: int) -> None:
        self.cfg = cfg
        self.max_steps = max_steps
        self.house: House | None = None
        self.spec: str | None = None  # what the house was loaded as, where the service keeps it
        self.episodes: list[Episode] = []
        self.episode: Episode | None = None

    def loaded(self, house: House, episodes: list[Episode], spec: str | None = None) -> None:
        """``house`` and its ``episodes`` are now the service's (loaded from ``spec``)."""
        self.house, self.episodes = house, episodes
        self.spec = spec

    def house_to_load(self, request: m.SimReset) -> str | None:
        """The house ``request`` needs loaded first, None when the loaded one serves.

        A reset names the house by its spec (procedural:1), the house calls itself by its name
        (procedural-1): either means "this house", which stays loaded; the spec is known only
        where :meth:`loaded` was given it. No house named: the loaded one, else the config's.
        """
        if request.house and (
            self.house is None or request.house not in (self.spec, self.house.name)
        ):
            return request.house
        if self.house is None:
            return self.cfg.house
        return None

    def pick(self, request: m.SimReset) -> Episode:
        """The loaded house's episode ``request`` asks for (raises ValueError when none is)."""
        assert self.house is not None
        return pick_episode(
            self.cfg, self.house, self.episodes, request.target, request.episode_index
        )

    @property
    def episode_id(self) -> str:
        assert self.house is not None and self.episode is not None
        return f"{self.house.name}/{self.episode.episode_id}"

    def reply(self, start_pose: m.Pose2D, geodesic_distance_m: float) -> m.SimResetReply:
        """The answer to the reset that started :attr:`episode`."""
        assert self.house is not None and self.episode is not None
        return m.SimResetReply(
            episode_id=self.episode_id,
            house=self.house.name,
            target=self.episode.goal_category,
            start_pose=start_pose,
            geodesic_distance_m=geodesic_distance_m,
            max_steps=self.max_steps,
        )

    def task(self, stamp_ns: int) -> m.TaskGoal:
        assert self.episode is not None
        return m.TaskGoal(
            stamp_ns=stamp_ns, target=self.episode.goal_category, episode_id=self.episode_id
        )

    def status(self, seq: int, progress: EpisodeProgress) -> m.EpisodeStatus:
        """:attr:`episode`'s status at frame ``seq``."""
        assert self.episode is not None
        result, dist = progress.result, progress.distance_to_goal_m
        return m.EpisodeStatus(
            seq=seq,
            episode_id=self.episode_id,
            house=self.house.name if self.house else "",
            target=self.episode.goal_category,
            phase=m.EpisodePhase.ENDED if progress.done else m.EpisodePhase.RUNNING,
            step=progress.step,
            max_steps=self.max_steps,
            path_length_m=result.path_length_m if result else progress.path_length_m,
            distance_to_goal_m=dist if math.isfinite(dist) else None,
            outcome=m.EpisodeOutcome(result.outcome.value) if result else None,
            success=result.success if result else None,
            spl=result.spl if result else None,
            dts_m=result.dts_m if result else None,
        )


def reset_queryable(
    reset: Callable[[m.SimReset], m.SimResetReply], call_on_spin: Callable[..., Any]
) -> Callable[[bytes, str], tuple[bytes, str]]:
    """A ``sim/reset`` query handler: decode the request (no payload: the defaults), run
    ``reset`` on the service's spin thread through ``call_on_spin(fn, timeout_s=...)``, encode
    its reply (what ``reset`` raises goes back as the query's error)."""

    def answer(payload: bytes, _params: str) -> tuple[bytes, str]:
        request = codec.decode(payload, m.SimReset) if payload else m.SimReset()
        reply = call_on_spin(lambda: reset(request), timeout_s=RESET_TIMEOUT_S)
        return codec.encode(reply), codec.encoding_of(m.SimResetReply)

    return answer


class JournalError(LrognavError, ValueError):
    """An episode journal that cannot be resumed from (missing header, another version)."""


class EpisodeJournal:
    """The running episode of a service, kept in ``path`` so that a new process resumes it.

    JSON lines: the header (the episode's reset request and what the service needs to place it
    again) is written atomically by :meth:`start`; each step is one line :meth:`append` adds, so
    a step costs one short write whatever the episode's length. A last line torn by a crash in
    mid-write is no step: :meth:`read` stops there.
    """

    def __init__(self, path: Path, version: int) -> None:
        self.path = path
        self.version = version

    def start(self, header: dict[str, Any], entries: Iterable[dict[str, Any]] = ()) -> None:
        """A new episode: the file is ``header`` (with the version) and ``entries`` alone."""
        lines = [{"version": self.version, **header}, *entries]
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text("".join(json.dumps(line) + "\n" for line in lines))
        os.replace(tmp, self.path)

    def append(self, *entries: dict[str, Any]) -> None:
        with self.path.open("a") as f:
            f.write("".join(json.dumps(e) + "\n" for e in entries))

    def read(self) -> tuple[dict[str, Any], list[dict[str, Any]]]:
        """The header and the entries (raises OSError, or JournalError for a file that is not
        this version's journal)."""
        lines = self.path.read_text().split("\n")
        try:
            header = json.loads(lines[0])
        except json.JSONDecodeError as exc:
            raise JournalError(f"{self.path}: unreadable header ({exc})") from None
        if not isinstance(header, dict) or header.get("version") != self.version:
            got = header.get("version") if isinstance(header, dict) else header
            raise JournalError(f"{self.path}: journal version {got!r}, expected {self.version}")
        entries = []
        for line in lines[1:]:
            try:
                entry = json.loads(line)
            except json.JSONDecodeError:
                break  # the last line, torn by a crash mid-write (or the final newline)
            if not isinstance(entry, dict):
                raise JournalError(f"{self.path}: entry {entry!r} is not an object")
            entries.append(entry)
        return header, entries
