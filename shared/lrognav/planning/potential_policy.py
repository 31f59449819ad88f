"""The learned-potential goal backends ``poni`` and ``lrognav`` of :data:`lrognav.stages.BACKENDS`.

Consumes a :class:`~lrognav.mapping.snapshot.MapSnapshot`, the target and the latest room belief
each step; produces a :class:`~lrognav.planning.policies.GoalDecision` (source PREDICTOR) and
keeps the potentials it chose from (:attr:`PotentialPolicyStage.potentials`, on the map grid).

Per decision (lrog_spec 5.2, PONI's policy, run every ``decide_every_steps`` steps, PONI: 1):

1. The target mapped (channel ``4 + target`` > 0)? Go to it exactly as FBE does
   (:meth:`FrontierPolicy.target_goal`, its give-up rule included), checked every step.
2. Inputs: :func:`~lrognav.inference.inputs.inputs_from_online_map` (the agent-centred crop, the
   same builder the training samples go through), the room belief as tokens; for a network
   that reads ``room_map``, the belief of the step at which each map cell was first explored
   (:class:`~lrognav.inference.inputs.RoomViewMap`, updated every step, model run or not).
3. Run the network (:class:`~lrognav.inference.onnx_model.OnnxPotentialModel`); take the
   target's plane of ``object`` (and ``o2r``) and the ``area`` plane.
4. Fuse at model resolution (:mod:`lrognav.inference.fusion`, which ``lrognav dataset predict``
   scores offline as ``pick_quality_<fusion>``):
   - ``poni``: ``0.5 * object + 0.5 * area`` (PONI's Gibson eval, ``area_weight_coef`` 0.5);
   - ``lrognav``, ``fusion="weighted"``: ``(w_o object + w_a area + w_r o2r01) / (w_o + w_a + w_r)``
     (defaults 1, 1, 1: the LROG code's equal mean); ``o2r01`` is ``(o2r + 1) / 2`` when the
     model card says its O2R head is in [-1, 1] (``o2r_negative``), else ``o2r`` itself;
   - ``lrognav``, ``fusion="uncertainty"``: per pixel, weights ``w_t * exp(-log_sigma_t)``
     normalised to sum 1 (the paper's uncertainty-weighted fusion), from the model's
     ``*_log_sigma`` outputs; a model without them is fused by weight (said once in the log).
5. Back on the map grid (:func:`~lrognav.inference.inputs.potential_to_map`, 0 beyond the crop),
   zero explored cells (explored channel >= 0.5) and the ``(2 * 20 + 1)^2`` cell square (1 m)
   around the agent; the argmax is the goal cell. Nothing left above 0: the frontier goal of
   that step (:meth:`FrontierPolicy.explore`). ``goal_support="frontier"`` also zeroes every
   cell farther than 3 cells (the labels' 7 x 7 frontier blocks, lrog_spec 3.5) from a frontier
   of FBE's (:func:`~lrognav.planning.frontiers.frontier_mask`, clusters under
   ``min_cluster_cells`` ignored): the network was trained to say something only there, and
   elsewhere a zero O2R still adds its offset, so background could outrank a poor frontier.
6. Commitment (ours; PONI has none, and ``policy="paper"`` turns all of it off). The crop
   follows the agent, so two far-apart cells can swap places as the argmax from one step to
   the next; the agent then turns back and forth between them until the step limit (most of
   our failed episodes before this rule). So the current goal stays while its fused potential
   is still above 0 and the new argmax does not beat it by ``switch_margin`` (a fraction of its
   value; 0 is PONI's plain argmax). A goal the agent gets no ``progress_m`` nearer to in
   ``give_up_steps`` steps as the goal (counted over every time it is chosen, so goals taking
   turns run out too), or one it came within the 1 m box of without exploring it (seen through
   a doorway, behind furniture; only with ``blacklist_unexplored``), is dropped and its
   ``blacklist_radius_m`` surroundings are never chosen again this episode (FBE's rule for
   frontiers it cannot clear).

Fallback. A model file that is missing or does not load, or a run that raises, is logged once
(``logging.warning`` with the reason) and from then on the stage behaves as ``fbe`` exactly;
:attr:`PotentialPolicyStage.fallback_reason` says why (None while the model runs).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from lrognav import messages as m
from lrognav import models_dir
from lrognav.categories import ONLINE_EXPLORED, ONLINE_OBSTACLE, goal_index
from lrognav.inference.fusion import Fusion, target_planes
from lrognav.inference.inputs import (
    RoomViewMap,
    inputs_from_online_map,
    potential_to_map,
)
from lrognav.inference.onnx_model import (
    HEADS_OF_METHOD,
    LOG_SIGMA_SUFFIX,
    ModelLoadError,
    OnnxPotentialModel,
)
from lrognav.inference.rooms import belief_pairs
from lrognav.mapping.snapshot import MapSnapshot
from lrognav.planning.frontiers import frontier_clusters, frontier_mask
from lrognav.planning.goal_backends import MapPolicyStage
from lrognav.planning.policies import FrontierPolicy, FrontierPolicyConfig
from lrognav.stages import (
    DEFAULT_POLICY,
    GOAL_SUPPORTS,
    POLICIES,
    DecisionOutcome,
    GoalDecision,
    LrognavSettings,
    PoniSettings,
)

log = logging.getLogger(__name__)

DEFAULT_MODEL_FILES: dict[str, str] = {"poni": "poni.onnx", "lrognav": "lrognav-tiny.onnx"}
MASK_SIZE_M = 1.0  # PONI's mask_nearest_locations square half-side: (2 * 20 + 1)^2 at 5 cm
# goal_support="frontier": cells within this of a frontier, the labels' 7 x 7 max-pool.
FRONTIER_SUPPORT_CELLS = 3
POTENTIAL_NAMES: dict[str, tuple[str, ...]] = {
    "poni": ("fused", "object", "area"),
    "lrognav": ("fused", "object", "area", "o2r"),
}


def default_model_path(method: str) -> Path:
    """Where the shipped model of ``method`` lives (``lrognav.models_dir()``)."""
    try:
        return models_dir() / DEFAULT_MODEL_FILES[method]
    except KeyError:
        raise ValueError(f"no shipped model for method {method!r}") from None


def _o2r_scores(card: dict) -> np.ndarray:
    if "o2r_score" in card:
        return np.asarray(card["o2r_score"], np.float32)
    from lrognav.knowledge.o2r import load_authors_gibson

    return np.asarray(load_authors_gibson().score, np.float32)


@dataclass(frozen=True)
class Commitment:
    """When the learned goal may change (module doc, step 6); distances in metres. The first
    three are :class:`~lrognav.stages.PoniSettings` fields, checked there; the defaults are the
    ``committed`` policy's."""

    switch_margin: float = POLICIES[DEFAULT_POLICY]["switch_margin"]
    give_up_steps: int = POLICIES[DEFAULT_POLICY]["give_up_steps"]
    blacklist_unexplored: bool = POLICIES[DEFAULT_POLICY]["blacklist_unexplored"]
    progress_m: float = 0.25
    blacklist_radius_m: float = 0.5


@dataclass
class _Goal:
    """A goal chosen this episode: its cell, the agent's best distance to it (cells), and the
    steps it has been the goal since that best (a goal chosen again resumes its count, so two
    goals taking turns still run out)."""

    row: int
    col: int
    best_cells: float
    stale_steps: int = 0


class PotentialPolicyStage:
    """A goal stage running the exported potential network, FBE as its fallback.

    ``model``: a loaded model, or None with ``fallback_reason`` saying why (the stage is then
    ``fbe``). ``potentials``: the last decision's ``(len(names), H, W)`` float32 stack on the
    map grid (names :attr:`potential_names`: the masked fused potential the goal is the argmax
    of, then the target's object, area and, for lrognav, O2R potentials in [0, 1]), None when
    the last decision did not run the model.
    """

    def __init__(
        self,
        method: str,
        model: OnnxPotentialModel | None,
        fusion: Fusion,
        *,
        decide_every_steps: int = 1,
        commitment: Commitment | None = None,
        frontier: FrontierPolicyConfig | None = None,
        seed: int = 0,
        fallback_reason: str | None = None,
        goal_support: str = GOAL_SUPPORTS[0],
        window: str = "agent",
    ) -> None:
        if method not in POTENTIAL_NAMES:
            raise ValueError(f"method must be one of {tuple(POTENTIAL_NAMES)}, got {method!r}")
        if goal_support not in GOAL_SUPPORTS:
            raise ValueError(f"goal_support must be one of {GOAL_SUPPORTS}, got {goal_support!r}")
        self.method = method
        self.goal_support = goal_support
        self.window = window
        self.fusion = fusion
        self.decide_every_steps = decide_every_steps
        self.commitment = commitment or Commitment()
        self.frontier = FrontierPolicy(frontier or FrontierPolicyConfig(seed=seed))
        self.fbe = MapPolicyStage(self.frontier, seed)  # what the stage is once it falls back
        self.model: OnnxPotentialModel | None = None
        self.fallback_reason: str | None = None
        self._potentials: np.ndarray | None = None
        # What the potentials stack is made of, kept until someone reads it (mapping the heads
        # back to the grid costs more than the argmax needs; the in-process agent never asks).
        self._pending: tuple | None = None
        # The last model run of the episode and its goal, for pictures (last_potentials).
        self._last: tuple | None = None
        self._o2r_score: np.ndarray | None = None
        self._decision: GoalDecision | None = None
        self._decided_step = 0
        self._target = -1
        self._goal: _Goal | None = None
        self._goals: list[_Goal] = []
        self._blacklist: list[tuple[int, int]] = []
        # the room belief of each map cell's first view, for networks that read room_map
        self._room_views: RoomViewMap | None = None
        if model is None:
            self._fall_back(fallback_reason or "no model")
        else:
            self._use(model)

    @property
    def potentials(self) -> np.ndarray | None:
        if self._pending is not None:
            goal_map, planes, window, shape = self._pending
            stack = np.stack([goal_map, *(potential_to_map(p, window, shape) for p in planes)])
            stack.flags.writeable = False
            self._potentials, self._pending = stack, None
        return self._potentials

    @potentials.setter
    def potentials(self, value: np.ndarray | None) -> None:
        self._potentials, self._pending = value, None

    @property
    def last_potentials(self) -> tuple[tuple[str, ...], np.ndarray, tuple[int, int] | None] | None:
        """``(names, stack, goal_cell)`` of the last step this episode that the model ran (the
        :attr:`potentials` stack of that step, and the goal chosen from it; None when nothing was
        above 0), kept when later steps go to the target or fall back; None before it ran."""
        if self._last is None:
            return None
        goal_map, planes, window, shape, goal = self._last
        stack = np.stack([goal_map, *(potential_to_map(p, window, shape) for p in planes)])
        return self.potential_names, stack, goal

    @property
    def potential_names(self) -> tuple[str, ...]:
        return POTENTIAL_NAMES[self.method]

    def _use(self, model: OnnxPotentialModel) -> None:
        missing = [h for h in HEADS_OF_METHOD[self.method] if h not in model.outputs]
        if missing:
            self._fall_back(f"{model.path}: the {self.method} policy needs outputs {missing}")
            return
        uncertainty = self.fusion.uncertainty
        lacking = [h for h in self.fusion.weights() if h + LOG_SIGMA_SUFFIX not in model.outputs]
        if uncertainty and lacking:
            log.warning(
                "%s: no log_sigma output for %s; fusing by weight instead of uncertainty",
                model.path,
                ", ".join(lacking),
            )
            uncertainty = False
        self.fusion = dataclasses.replace(
            self.fusion, uncertainty=uncertainty, o2r_negative=model.o2r_negative
        )
        self.model = model
        self._o2r_score = _o2r_scores(model.card)
        self._room_views = RoomViewMap() if "room_map" in model.input_names else None

    def _fall_back(self, reason: str) -> None:
        if self.fallback_reason is None:
            log.warning("%s goal policy falls back to fbe: %s", self.method, reason)
        self.fallback_reason = reason
        self.model = None
        self.potentials = None

    # ---- the GoalPolicy protocol --------------------------------------------------------------
    def reset(self, target: str, episode_seed: int = 0) -> None:
        self.fbe.reset(target, episode_seed)
        self._target = goal_index(target)
        self._decision = None
        self._decided_step = 0
        self._goal = None
        self._goals = []
        self._blacklist = []
        self._last = None
        self.potentials = None
        if self._room_views is not None:
            self._room_views.reset()

    @property
    def blacklist(self) -> tuple[tuple[int, int], ...]:
        """Goal cells dropped this episode (their surroundings are never chosen again)."""
        return tuple(self._blacklist)

    def map_channels(self, target: str) -> tuple[int, ...] | None:
        """Every channel while the model runs (None); FBE's once fallen back."""
        return self.fbe.map_channels(target) if self.model is None else None

    def select(
        self, snapshot: MapSnapshot, target: str, room_belief: m.RoomBelief | None = None
    ) -> GoalDecision:
        if self.model is None:
            self.potentials = None
            return self.fbe.select(snapshot, target, room_belief)
        step = self.fbe.step
        self.fbe.step += 1
        channels = snapshot.channels
        row, col = snapshot.agent_row_f, snapshot.agent_col_f
        if self._room_views is not None:
            # every step, whether or not the model runs: a cell keeps its first view's belief
            self._room_views.update(channels[ONLINE_EXPLORED] >= 0.5, belief_pairs(room_belief))
        found = self.frontier.target_goal(channels, row, col, step)
        if found is not None:
            self._decision = found
            self.potentials = None
            return found
        kept = self._decision
        if (
            kept is not None
            and kept.outcome != DecisionOutcome.TARGET
            and step - self._decided_step < self.decide_every_steps
        ):
            self._decision = kept.kept()
            return self._decision
        try:
            decision = self._predict(snapshot, room_belief)
        except Exception as exc:
            self._fall_back(f"{type(exc).__name__}: {exc}")
            decision = None
        if decision is None:
            if self.model is None:
                self.potentials = None
            decision = self.frontier.explore(channels, row, col, step)
        self._decision = decision
        self._decided_step = step
        return decision

    # ---- the model's goal -----------------------------------------------------------------------
    def _drop_stale_goal(
        self,
        goal_map: np.ndarray,
        explored: np.ndarray,
        agent_row: int,
        agent_col: int,
        resolution_m: float,
        box_cells: int,
    ) -> None:
        """Forget the committed goal once it is worth nothing or stalled; blacklist it when the
        agent got near it without exploring it, or made no progress towards it."""
        goal = self._goal
        if goal is None:
            return
        cfg = self.commitment
        d = math.hypot(goal.row - agent_row, goal.col - agent_col)
        if d < goal.best_cells - cfg.progress_m / resolution_m:
            goal.best_cells, goal.stale_steps = d, 0
        else:
            goal.stale_steps += 1
        stalled = 0 < cfg.give_up_steps <= goal.stale_steps
        # inside the agent's masked box: worth 0 now, and seen unless something hides it
        near = max(abs(goal.row - agent_row), abs(goal.col - agent_col)) <= box_cells
        unexplored = near and not explored[goal.row, goal.col] and cfg.blacklist_unexplored
        if stalled or unexplored:
            self._blacklist.append((goal.row, goal.col))
        if stalled or near or not goal_map[goal.row, goal.col] > 0:
            self._goal = None

    def _adopt(self, row: int, col: int, distance_cells: float, snapshot: MapSnapshot) -> _Goal:
        """The record of goal ``(row, col)``: one chosen before within the blacklist radius, moved
        to this cell, or a new one."""
        r = max(1, round(self.commitment.blacklist_radius_m / snapshot.resolution_m))
        for goal in self._goals:
            if max(abs(goal.row - row), abs(goal.col - col)) <= r:
                goal.row, goal.col = row, col
                return goal
        goal = _Goal(row, col, distance_cells)
        self._goals.append(goal)
        return goal

    def _mask_blacklist(self, goal_map: np.ndarray, resolution_m: float) -> None:
        r = max(1, round(self.commitment.blacklist_radius_m / resolution_m))
        h, w = goal_map.shape
        for row, col in self._blacklist:
            goal_map[
                max(row - r, 0) : min(row + r + 1, h), max(col - r, 0) : min(col + r + 1, w)
            ] = 0

    def _frontier_support(self, channels: np.ndarray) -> np.ndarray:
        """``(H, W) bool``: cells within :data:`FRONTIER_SUPPORT_CELLS` of a frontier cell
        (module doc, step 5); explored ones are zeroed anyway."""
        cfg = self.frontier.config
        frontier = frontier_mask(
            channels[ONLINE_OBSTACLE],
            channels[ONLINE_EXPLORED],
            dilate_free_cells=cfg.dilate_free_cells,
        )
        frontier = frontier_clusters(frontier).mask(cfg.min_cluster_cells)
        size = 2 * FRONTIER_SUPPORT_CELLS + 1
        kernel = np.ones((size, size), np.uint8)
        return cv2.dilate(frontier.astype(np.uint8), kernel).astype(bool)

    def _predict(
        self, snapshot: MapSnapshot, room_belief: m.RoomBelief | None
    ) -> GoalDecision | None:
        """The argmax of the fused potential, or None when nothing is left above 0."""
        model = self.model
        assert model is not None and self._o2r_score is not None
        channels = snapshot.channels
        shape = channels.shape[1:]
        row, col = snapshot.agent_row_f, snapshot.agent_col_f
        inputs, window = inputs_from_online_map(
            channels,
            row,
            col,
            self._target,
            belief_pairs(room_belief),
            self._o2r_score,
            model.spec,
            self.window,
            self._room_views,
        )
        out = model.run(inputs)
        planes, log_sigma = target_planes(out, self._target, self.fusion)
        goal_map = potential_to_map(self.fusion.fuse(planes, log_sigma), window, shape)
        explored = channels[ONLINE_EXPLORED] >= 0.5
        goal_map[explored] = 0.0
        ar = min(max(int(row), 0), shape[0] - 1)
        ac = min(max(int(col), 0), shape[1] - 1)
        r = round(MASK_SIZE_M / snapshot.resolution_m)
        goal_map[max(ar - r, 0) : ar + r + 1, max(ac - r, 0) : ac + r + 1] = 0.0
        if self.goal_support == "frontier":
            goal_map[~self._frontier_support(channels)] = 0.0
        self._drop_stale_goal(goal_map, explored, ar, ac, snapshot.resolution_m, r)
        self._mask_blacklist(goal_map, snapshot.resolution_m)
        goal_map.flags.writeable = False
        heads = [planes[k] for k in self.potential_names[1:]]
        self._potentials, self._pending = None, (goal_map, heads, window, shape)
        best = int(np.argmax(goal_map))
        if not goal_map.flat[best] > 0:
            self._goal = None
            self._last = (*self._pending, None)
            return None
        grow, gcol = divmod(best, shape[1])
        kept = self._goal
        if kept is not None and goal_map.flat[best] <= goal_map[kept.row, kept.col] * (
            1.0 + self.commitment.switch_margin
        ):
            grow, gcol = kept.row, kept.col
        elif kept is None or (kept.row, kept.col) != (grow, gcol):
            self._goal = self._adopt(grow, gcol, math.hypot(grow - row, gcol - col), snapshot)
        self._last = (*self._pending, (grow, gcol))
        mask = np.zeros(shape, bool)
        mask[grow, gcol] = True
        mask.flags.writeable = False
        return GoalDecision(
            goal_mask=mask,
            goal_row=grow,
            goal_col=gcol,
            source=m.GoalSource.PREDICTOR,
            target_found=False,
            value_map=goal_map,
            outcome=DecisionOutcome.NEW_GOAL,
        )


# ---- factories ------------------------------------------------------------------------------------
def _load(method: str, settings: PoniSettings) -> tuple[OnnxPotentialModel | None, str | None]:
    path = Path(settings.model_path) if settings.model_path else default_model_path(method)
    try:
        model = OnnxPotentialModel.load(path, device=settings.device, threads=settings.threads)
    except ModelLoadError as exc:
        return None, str(exc)
    # An lrognav model serves poni too (its O2R head unread, an ablation); a poni model has no
    # O2R head, which the stage reports as its fallback reason.
    return model, None


def _build(method: str, settings: PoniSettings, fusion: Fusion) -> PotentialPolicyStage:
    model, reason = _load(method, settings)
    return PotentialPolicyStage(
        method,
        model,
        fusion,
        decide_every_steps=settings.decide_every_steps,
        commitment=Commitment(**settings.commitment_values()),
        frontier=FrontierPolicyConfig(
            replan_every_steps=settings.replan_every_steps, seed=settings.seed
        ),
        seed=settings.seed,
        fallback_reason=reason,
        goal_support=settings.goal_support,
        window=settings.window,
    )


def build_poni(settings: PoniSettings) -> PotentialPolicyStage:
    return _build("poni", settings, Fusion(object_weight=0.5, area_weight=0.5))


def build_lrognav(settings: LrognavSettings) -> PotentialPolicyStage:
    fusion = Fusion(
        settings.object_weight,
        settings.area_weight,
        settings.o2r_weight,
        uncertainty=settings.fusion == "uncertainty",
    )
    return _build("lrognav", settings, fusion)
