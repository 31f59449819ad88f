"""The stage protocols and the one table of their backends.

Consumes nothing; produces the typed :class:`Frame` every stage reads, the three stage protocols
(:class:`Segmenter`, :class:`RoomClassifier`, :class:`GoalPolicy`) and :data:`BACKENDS`, the
table that the services, ``lrognav eval``, ``lrognav demo``, the CLI help and the contract cards
all read, the way :mod:`lrognav.topics` serves keys. Nothing else names a backend.

Adding a backend is one :class:`Backend` entry here plus its module: the entry names the factory
as ``"module:function"`` (imported only when the backend is built, so the table itself pulls in
neither onnxruntime nor torch), the dataclass of its settings (defaults in code; a service passes
its config and the factory receives the fields it declares), the topics its service reads, the
pip extra it needs and one line of help.

Stage kinds:
- ``segmenter``: ``segment(frame) -> labels`` (H, W) uint8 in the :mod:`lrognav.categories` label
  convention; reads ``frame.rgb`` and ``frame.depth_m`` (the ``gt`` backend reads the simulator's
  ``frame.truth_labels`` instead).
- ``rooms``: ``classify(frame) -> RoomBelief`` (most likely rooms first). ``gt`` (the
  simulator's true room, ``frame.truth_room``, through the training data's confusion model);
  ``trained`` and ``clip`` read ``frame.rgb`` (exported networks, top 3); ``cooccurrence`` runs a
  segmenter on the frame and names the room from the objects it finds (its ``segmenter``
  setting: ``gt`` reads ``frame.truth_labels``, ``rednet`` the RGB-D); the in-process agent
  runs the backend on each frame for a goal backend that reads ``perception/room``,
  ``services/room_clip`` publishes it.
- ``goal``: ``select(snapshot, target, room_belief) -> GoalDecision``; ``room_belief`` is the
  belief of the same frame in lock-step (the goal predictor waits for it, as the in-process
  agent computes it before the goal step), else the latest ``perception/room`` value, or None.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from lrognav import messages as m
from lrognav.errors import LrognavError

if TYPE_CHECKING:  # the table must not pull in the planner's or a model's dependencies
    from lrognav.mapping.snapshot import MapSnapshot


class StageKind(StrEnum):
    SEGMENTER = "segmenter"
    ROOMS = "rooms"
    GOAL = "goal"


# ---- the frame every stage reads --------------------------------------------------------------


@dataclass(frozen=True)
class Frame:
    """One capture as the stages see it, in process and behind ``sensor/rgbd`` alike.

    ``rgb`` (H, W, 3) uint8 (None where a stage runs without it: the ``gt`` segmenter service
    sees only the simulator's labels); ``depth_m`` (H, W) float32, 0 = no reading; ``pose`` the
    odometry pose the frame was taken at; ``intrinsics`` as the camera reports them (None: the
    mapper derives them from ``hfov_rad``). ``truth_labels``: the simulator's per-pixel labels,
    present only in simulation, read only by ground-truth backends; ``truth_room``: likewise,
    the ``GIBSON_ROOMS`` index of the room the agent truly stands in (-1: none or unknown; on
    the wire as ``SemanticFrame/v2.truth_room`` on ``sim/semantic``). Fields a stage does not
    read may be None (the ``gt`` segmenter service sees only labels).
    """

    seq: int
    depth_m: np.ndarray | None = None
    pose: m.Pose2D | None = None
    hfov_rad: float | None = None
    camera_height_m: float | None = None
    rgb: np.ndarray | None = None
    intrinsics: m.CameraIntrinsics | None = None
    truth_labels: np.ndarray | None = None
    stamp_ns: int = 0
    truth_room: int = -1

    @classmethod
    def from_message(cls, msg: m.RgbdFrame, truth: m.SemanticFrame | None = None) -> Frame:
        """The frame of a received ``RgbdFrame`` (and, in simulation, its ground-truth labels
        and true room, ``sim/semantic``)."""
        return cls(
            seq=msg.seq,
            depth_m=msg.depth_m,
            pose=msg.pose,
            hfov_rad=msg.hfov_rad,
            camera_height_m=msg.camera_height_m,
            rgb=msg.rgb,
            intrinsics=msg.intrinsics,
            truth_labels=None if truth is None else truth.labels,
            stamp_ns=msg.stamp_ns,
            truth_room=-1 if truth is None else getattr(truth, "truth_room", -1),
        )

    @classmethod
    def from_truth(cls, truth: m.SemanticFrameV1) -> Frame:
        """The frame a ground-truth backend's service sees: only ``sim/semantic`` (the labels
        and, from v2 on, the true room; -1 for a v1 message)."""
        return cls(
            truth.seq,
            truth_labels=truth.labels,
            stamp_ns=truth.stamp_ns,
            truth_room=getattr(truth, "truth_room", -1),
        )

    def to_message(self) -> m.RgbdFrame:
        if self.rgb is None or self.depth_m is None or self.pose is None:
            raise ValueError(f"frame {self.seq}: an RgbdFrame needs rgb, depth and a pose")
        return m.RgbdFrame(
            stamp_ns=self.stamp_ns,
            seq=self.seq,
            rgb=self.rgb,
            depth_m=self.depth_m,
            hfov_rad=self.hfov_rad,
            camera_height_m=self.camera_height_m,
            pose=self.pose,
            intrinsics=self.intrinsics,
        )


# ---- the goal stage's result -----------------------------------------------------------------


class DecisionOutcome(StrEnum):
    """Why this decision's goal is what it is."""

    NEW_GOAL = "new_goal"  # chosen this step
    KEPT = "kept"  # the previous goal, not yet due for re-planning
    TARGET = "target"  # the target category is on the map
    NO_FRONTIER = "no_frontier"  # nothing reachable left to explore: a random reachable cell


@dataclass(frozen=True)
class GoalDecision:
    """A long-term goal for the local planner (arrays read-only): what a :class:`GoalPolicy`
    returns for each frame."""

    goal_mask: np.ndarray  # (H, W) bool
    goal_row: int
    goal_col: int
    source: m.GoalSource
    target_found: bool
    value_map: np.ndarray | None  # (H, W) float32, for monitoring pictures
    outcome: DecisionOutcome

    def kept(self) -> GoalDecision:
        """This goal again on a later step (the policy is not due to re-decide)."""
        return dataclasses.replace(self, target_found=False, outcome=DecisionOutcome.KEPT)


# ---- the stage protocols ----------------------------------------------------------------------


@runtime_checkable
class Segmenter(Protocol):
    def reset(self, episode_seed: int = 0) -> None:
        """A new episode (seeded backends restart their random stream)."""
        ...

    def segment(self, frame: Frame) -> np.ndarray:
        """Per-pixel labels (H, W) uint8 for ``frame``."""
        ...


@runtime_checkable
class RoomClassifier(Protocol):
    def reset(self, episode_seed: int = 0) -> None: ...

    def classify(self, frame: Frame) -> m.RoomBelief:
        """The rooms the camera most likely sees, most likely first."""
        ...


@runtime_checkable
class GoalPolicy(Protocol):
    def reset(self, target: str, episode_seed: int = 0) -> None:
        """Start an episode looking for ``target`` (a goal category)."""
        ...

    def select(
        self, snapshot: MapSnapshot, target: str, room_belief: m.RoomBelief | None
    ) -> GoalDecision:
        """The long-term goal for this frame's map."""
        ...


PROTOCOLS: Mapping[StageKind, type] = {
    StageKind.SEGMENTER: Segmenter,
    StageKind.ROOMS: RoomClassifier,
    StageKind.GOAL: GoalPolicy,
}

# The service that runs each kind of stage, and the config field that picks the backend.
SERVICE_OF_KIND: Mapping[StageKind, tuple[str, str]] = {
    StageKind.SEGMENTER: ("perception", "backend"),
    StageKind.ROOMS: ("room_clip", "backend"),
    StageKind.GOAL: ("goal_predictor", "method"),
}


# ---- backend settings -------------------------------------------------------------------------


def _check_onnx_runtime(device: str, threads: int) -> None:
    """ValueError unless ``device`` is an onnxruntime device we run on (cpu or cuda) and
    ``threads`` (intra-op threads) is at least 1: the check of every learned backend's settings."""
    if device not in ("cpu", "cuda"):
        raise ValueError(f"device must be cpu or cuda, got {device!r}")
    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")


@dataclass(frozen=True)
class GroundTruthSegmenterSettings:
    """``gt``: the simulator's labels through a seeded detector-error model (identity at 0)."""

    miss_probability: float = dataclasses.field(
        default=0.0, metadata={"help": "gt: drop a segment with this probability"}
    )
    confusion_probability: float = dataclasses.field(
        default=0.0, metadata={"help": "gt: relabel a segment"}
    )
    min_area_px: int = dataclasses.field(
        default=0, metadata={"help": "gt: segments smaller than this are missed"}
    )
    erode_px: int = dataclasses.field(
        default=0, metadata={"help": "gt: erode masks by this many pixels"}
    )
    seed: int = dataclasses.field(default=0, metadata={"help": "error-model seed"})


@dataclass(frozen=True)
class RednetSegmenterSettings:
    """``rednet``: an exported RedNet RGB-D segmenter (``lrognav train-segmenter``) in
    onnxruntime; its model card says its input size and the label of each output channel."""

    model_path: str = dataclasses.field(
        default="",
        metadata={"help": "rednet: ONNX segmenter ('' = rednet-small.onnx in models_dir())"},
    )
    device: str = dataclasses.field(
        default="cpu", metadata={"help": "rednet: onnxruntime device, cpu or cuda"}
    )
    threads: int = dataclasses.field(
        default=1, metadata={"help": "rednet: onnxruntime intra-op threads"}
    )
    # Where an unsure pixel is called an object, FBE goes to it and stops: with the first small
    # RedNet, 0.0 gave SR 7 % on the development floors. With the mapper's learned profile
    # (evidence over frames, the default for a segmenter's labels) 0.9 beat the gt profile's
    # 0.98 on procedural houses 9300-9359 and 9600-9749 (rednet-small.md), never chosen on the
    # development floors; with --category-profile gt, 0.98 is the tested value.
    min_score: float = dataclasses.field(
        default=0.9,
        metadata={"help": "rednet: a pixel whose top class probability is below this is none"},
    )

    def __post_init__(self) -> None:
        _check_onnx_runtime(self.device, self.threads)
        if not 0.0 <= self.min_score < 1.0:
            raise ValueError(f"min_score must be in [0, 1), got {self.min_score}")


@dataclass(frozen=True)
class MaskRcnnSettings:
    """``maskrcnn``: torchvision's COCO Mask R-CNN exported to ONNX, COCO classes mapped onto the
    15 objects as SemExp maps them."""

    maskrcnn_model_path: str = dataclasses.field(
        default="",
        metadata={"help": "maskrcnn: ONNX file from `lrognav export-segmenter maskrcnn`"},
    )
    maskrcnn_score_threshold: float = dataclasses.field(
        default=0.9, metadata={"help": "maskrcnn: keep detections scoring above (SemExp: 0.9)"}
    )
    maskrcnn_mask_threshold: float = dataclasses.field(
        default=0.5, metadata={"help": "maskrcnn: mask probability a pixel needs"}
    )
    maskrcnn_min_size: int = dataclasses.field(
        default=800, metadata={"help": "maskrcnn: network short side in px (trained at 800)"}
    )
    maskrcnn_max_size: int = dataclasses.field(
        default=1333, metadata={"help": "maskrcnn: network long side at most, px"}
    )
    device: str = dataclasses.field(
        default="cpu", metadata={"help": "onnxruntime device of a learned backend, cpu or cuda"}
    )
    threads: int = dataclasses.field(
        default=2, metadata={"help": "onnxruntime intra-op threads of a learned backend"}
    )

    def __post_init__(self) -> None:
        for name in ("maskrcnn_score_threshold", "maskrcnn_mask_threshold"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {value}")
        if not 1 <= self.maskrcnn_min_size <= self.maskrcnn_max_size:
            raise ValueError(
                f"need 1 <= maskrcnn_min_size <= maskrcnn_max_size, got "
                f"{self.maskrcnn_min_size} and {self.maskrcnn_max_size}"
            )
        _check_onnx_runtime(self.device, self.threads)


def _fbe(default: Any, help_text: str) -> Any:
    return dataclasses.field(default=default, metadata={"help": f"fbe: {help_text}"})


@dataclass(frozen=True)
class FrontierSettings:
    """``fbe``: every knob of :class:`lrognav.planning.policies.FrontierPolicyConfig`, with its
    defaults (a test keeps the two equal; the table imports no planner); distances in metres at
    ``resolution_m`` per cell."""

    seed: int = 0
    replan_every_steps: int = 10
    resolution_m: float = _fbe(0.05, "map cell size the metres below are counted in, m")
    exclude_radius_m: float = _fbe(1.0, "ignore frontiers in this square around the agent, m")
    reached_distance_m: float = _fbe(0.75, "a frontier this near the agent is reached, m")
    gone_radius_cells: int = _fbe(2, "the goal is gone when no frontier is this near it, cells")
    min_cluster_cells: int = _fbe(5, "ignore frontier clusters smaller than this, cells")
    reach_cells: int = _fbe(10, "a frontier counts as reached within this (goal dilation), cells")
    obstacle_dilation_cells: int = _fbe(3, "obstacle growth of the traversible map, cells")
    dilate_free_cells: int = _fbe(0, "grow free space before the frontier test (PONI: 3), cells")
    value_cutoff_m: float = _fbe(10.0, "value map distance d_max (PONI: 10 m), m")
    blacklist_radius_m: float = _fbe(0.5, "never choose again around a reached frontier, m")
    target_give_up_steps: int = _fbe(
        100, "ignore a mapped target the agent gets no nearer to in N steps (0: never)"
    )
    target_progress_m: float = _fbe(0.25, "progress towards the target that counts, m")
    target_ignore_radius_m: float = _fbe(0.5, "grow a given-up target by this, m")
    free_visited: bool = _fbe(True, "cells the agent stood on are free for reachability")


@dataclass(frozen=True)
class RandomGoalSettings:
    seed: int = 0


FUSIONS: tuple[str, ...] = ("weighted", "uncertainty")
# Where the learned goal's argmax may fall (lrognav.planning.potential_policy, step 5).
# Segmenter backends whose labels are the simulator's truth, never wrong: the mapper's "auto"
# category profile maps them at first sight (lrognav.mapping.mapper.resolve_category_profile).
GROUND_TRUTH_SEGMENTERS: tuple[str, ...] = ("gt",)
GOAL_SUPPORTS: tuple[str, ...] = ("unexplored", "frontier")
# Where a learned policy's crop sits (lrognav.inference.inputs.crop_window): "agent" re-cuts it
# around the agent's cell every step, so the model's blocks (and the goal they score) slide with
# every move; "map" keeps block boundaries fixed on the map (the crop moves only by whole periods
# of the block pattern), so a block scores the same cells from step to step, as PONI's whole-map
# input does.
WINDOW_ANCHORS: tuple[str, ...] = ("agent", "map")

# The named goal policies of poni/lrognav: values of the commitment knobs (potential_policy,
# step 6) that a knob set explicitly overrides. ``committed``: ours, today's default;
# ``paper``: PONI's evaluation (a new argmax every step, no goal dropped or blacklisted).
POLICIES: dict[str, dict[str, Any]] = {
    "committed": {"switch_margin": 1.0, "give_up_steps": 60, "blacklist_unexplored": True},
    "paper": {"switch_margin": 0.0, "give_up_steps": 0, "blacklist_unexplored": False},
}
DEFAULT_POLICY = "committed"


@dataclass(frozen=True)
class PoniSettings:
    """``poni``: the exported object + area network, fused 0.5 / 0.5 (PONI's Gibson eval).

    ``policy`` names a preset of the commitment knobs (:data:`POLICIES`); a knob left None takes
    the preset's value, one set explicitly keeps its own (:meth:`commitment_values`)."""

    model_path: str = dataclasses.field(
        default="",
        metadata={"help": "poni/lrognav: ONNX model file ('' = the shipped one in models_dir())"},
    )
    device: str = dataclasses.field(
        default="cpu", metadata={"help": "poni/lrognav: onnxruntime device, cpu or cuda"}
    )
    threads: int = dataclasses.field(
        default=2, metadata={"help": "poni/lrognav: onnxruntime intra-op threads"}
    )
    decide_every_steps: int = dataclasses.field(
        default=1, metadata={"help": "poni/lrognav: run the model every N steps (PONI: 1)"}
    )
    policy: str = dataclasses.field(
        default=DEFAULT_POLICY,
        metadata={
            "help": "poni/lrognav: committed (ours: switch_margin 1, give_up_steps 60, "
            "blacklist_unexplored true) or paper (PONI's eval: a new argmax every step, 0, 0, "
            "false); switch_margin, give_up_steps or blacklist_unexplored set explicitly "
            "override the preset"
        },
    )
    switch_margin: float | None = dataclasses.field(
        default=None,
        metadata={
            "help": "poni/lrognav: a new goal replaces the current one only when its potential "
            "beats the current goal's by this fraction (0: PONI's plain argmax each step; "
            "none: the policy's)"
        },
    )
    give_up_steps: int | None = dataclasses.field(
        default=None,
        metadata={
            "help": "poni/lrognav: drop and blacklist a goal the agent gets no 0.25 m nearer "
            "to in N steps (0: never; none: the policy's)"
        },
    )
    blacklist_unexplored: bool | None = dataclasses.field(
        default=None,
        metadata={
            "help": "poni/lrognav: never choose again around a goal the agent came within 1 m "
            "of without exploring it (none: the policy's)"
        },
    )
    goal_support: str = dataclasses.field(
        default="unexplored",
        metadata={
            "help": "poni/lrognav: cells the argmax may pick: unexplored (every unexplored "
            "cell) or frontier (unexplored cells within the labels' 7 x 7 frontier blocks)"
        },
    )
    window: str = dataclasses.field(
        default="agent",
        metadata={
            "help": "poni/lrognav: where the network's crop sits: agent (re-cut around the "
            "agent every step) or map (block boundaries fixed on the map; the crop moves by "
            "whole block periods)"
        },
    )
    seed: int = 0
    replan_every_steps: int = 10  # of the frontier fallback

    def __post_init__(self) -> None:
        if self.window not in WINDOW_ANCHORS:
            raise ValueError(f"window must be one of {WINDOW_ANCHORS}, got {self.window!r}")
        if self.policy not in POLICIES:
            raise ValueError(f"policy must be one of {tuple(POLICIES)}, got {self.policy!r}")
        if self.switch_margin is not None and self.switch_margin < 0:
            raise ValueError(f"switch_margin must be >= 0, got {self.switch_margin}")
        if self.give_up_steps is not None and self.give_up_steps < 0:
            raise ValueError(f"give_up_steps must be >= 0, got {self.give_up_steps}")
        if self.goal_support not in GOAL_SUPPORTS:
            raise ValueError(
                f"goal_support must be one of {GOAL_SUPPORTS}, got {self.goal_support!r}"
            )
        _check_onnx_runtime(self.device, self.threads)
        if self.decide_every_steps < 1:
            raise ValueError(f"decide_every_steps must be >= 1, got {self.decide_every_steps}")

    def commitment_values(self) -> dict[str, Any]:
        """``switch_margin``, ``give_up_steps`` and ``blacklist_unexplored``: each knob set
        explicitly, else the value of :attr:`policy`."""
        preset = POLICIES[self.policy]
        return {k: preset[k] if getattr(self, k) is None else getattr(self, k) for k in preset}


@dataclass(frozen=True)
class LrognavSettings(PoniSettings):
    """``lrognav``: object + area + O2R potentials, fused by weight or by predicted uncertainty."""

    object_weight: float = dataclasses.field(
        default=1.0, metadata={"help": "lrognav: fusion weight of the object potential"}
    )
    area_weight: float = dataclasses.field(
        default=1.0, metadata={"help": "lrognav: fusion weight of the area potential"}
    )
    o2r_weight: float = dataclasses.field(
        default=1.0, metadata={"help": "lrognav: fusion weight of the O2R potential"}
    )
    fusion: str = dataclasses.field(
        default="weighted",
        metadata={"help": "lrognav: weighted (mean by weight) or uncertainty (x exp(-log sigma))"},
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.fusion not in FUSIONS:
            raise ValueError(f"fusion must be one of {FUSIONS}, got {self.fusion!r}")
        weights = (self.object_weight, self.area_weight, self.o2r_weight)
        if min(weights) < 0 or sum(weights) <= 0:
            raise ValueError(f"fusion weights must be >= 0 with a positive sum, got {weights}")


@dataclass(frozen=True)
class GroundTruthRoomSettings:
    """``gt`` rooms: the simulator's true room through a seeded confusion model."""

    confusion_accuracy: float = dataclasses.field(
        default=0.7, metadata={"help": "gt rooms: probability the reported top room is right"}
    )
    confusion_concentration: float = dataclasses.field(
        default=4.0, metadata={"help": "gt rooms: Dirichlet concentration of single reports"}
    )
    seed: int = dataclasses.field(default=0, metadata={"help": "confusion-model seed"})
    confusion_file: str = dataclasses.field(
        default="",
        metadata={
            "help": "gt rooms: a room classifier's measured confusion (lrognav eval-rooms "
            "--json) instead of confusion_accuracy"
        },
    )

    def __post_init__(self) -> None:
        if not 0.0 <= self.confusion_accuracy <= 1.0:
            raise ValueError(f"confusion_accuracy must be in [0, 1], got {self.confusion_accuracy}")


@dataclass(frozen=True)
class OnnxRoomSettings:
    """``trained`` / ``clip`` rooms: an exported room network in onnxruntime, top 3 rooms."""

    model_path: str = dataclasses.field(
        default="",
        metadata={
            "help": "trained/clip rooms: ONNX room model ('' = trained: the shipped one; "
            "clip: required, from `lrognav export-clip-rooms`)"
        },
    )
    device: str = dataclasses.field(
        default="cpu", metadata={"help": "trained/clip rooms: onnxruntime device, cpu or cuda"}
    )
    threads: int = dataclasses.field(
        default=1, metadata={"help": "trained/clip rooms: onnxruntime intra-op threads"}
    )

    def __post_init__(self) -> None:
        _check_onnx_runtime(self.device, self.threads)


@dataclass(frozen=True)
class ClipRoomSettings(OnnxRoomSettings):
    """``clip`` rooms: the exported open_clip image encoder and its precomputed prompt features."""

    similarity: str = dataclasses.field(
        default="clip",
        metadata={
            "help": "clip rooms: clip (logit_scale x cosine, the authors' code) or dot (the "
            "paper's pseudocode: raw feature dot products)"
        },
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.similarity not in ("clip", "dot"):
            raise ValueError(f"similarity must be clip or dot, got {self.similarity!r}")


@dataclass(frozen=True)
class ObjectRoomSettings(OnnxRoomSettings):
    """``cooccurrence`` rooms: the room named by the object classes a segmenter finds in the frame
    (Matterport3D counts, naive Bayes; ``lrognav.perception.rooms_objects``), optionally fused
    with the ``trained`` image classifier (``model_path``, ``device`` and ``threads`` are its)."""

    objects_model: str = dataclasses.field(
        default="",
        metadata={
            "help": "cooccurrence rooms: room-objects statistics JSON ('' = the shipped "
            "rooms-objects.json; lrognav fit-rooms-objects writes one)"
        },
    )
    segmenter: str = dataclasses.field(
        default="gt",
        metadata={
            "help": "cooccurrence rooms: the segmenter run in process on each frame: gt (the "
            "simulator's labels, sim/semantic; simulation only), rednet or maskrcnn (sensor/rgbd)"
        },
    )
    segmenter_model_path: str = dataclasses.field(
        default="",
        metadata={
            "help": "cooccurrence rooms: the rednet/maskrcnn ONNX file ('' = rednet: the shipped "
            "rednet-small.onnx)"
        },
    )
    # For room evidence a less sure pixel still counts (a class seen over min_fraction of the frame,
    # not one pixel mapped): rednet-small's labels at 0.0 / 0.5 / 0.8 / 0.9 / 0.98 gave top-1
    # 0.283 / 0.290 / 0.302 / 0.307 / 0.280 on 600 training-floor frames (each refitted), never
    # the development floors.
    segmenter_min_score: float = dataclasses.field(
        default=0.9,
        metadata={"help": "cooccurrence rooms, rednet: a pixel below this top probability is none"},
    )
    image_weight: float = dataclasses.field(
        default=0.0,
        metadata={
            "help": "cooccurrence rooms: exponent of the trained image classifier in the product "
            "of distributions (0: objects alone)"
        },
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        known = backend_names(StageKind.SEGMENTER)
        if self.segmenter not in known:
            raise ValueError(
                f"segmenter must be a segmenter backend ({', '.join(known)}), got "
                f"{self.segmenter!r}"
            )
        if "sim/semantic" in backend(StageKind.SEGMENTER, self.segmenter).inputs and (
            self.segmenter_model_path
        ):
            raise ValueError(
                f"segmenter_model_path is for a learned segmenter, not {self.segmenter}"
            )
        if not 0.0 <= self.segmenter_min_score < 1.0:
            raise ValueError(
                f"segmenter_min_score must be in [0, 1), got {self.segmenter_min_score}"
            )
        if not (self.image_weight >= 0 and self.image_weight < float("inf")):
            raise ValueError(f"image_weight must be >= 0 and finite, got {self.image_weight}")


# ---- the table --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Backend:
    """One implementation of one stage kind."""

    kind: StageKind
    name: str
    factory: str  # "module:function", called with an instance of ``settings``
    settings: type
    help: str
    inputs: tuple[str, ...] = ()  # topics its service subscribes for it
    extra: str | None = None  # pip install "lrognav[<extra>]" provides what it imports


BACKENDS: tuple[Backend, ...] = (
    Backend(
        StageKind.SEGMENTER,
        "gt",
        "lrognav.perception.gt:build_segmenter",
        GroundTruthSegmenterSettings,
        "simulator ground-truth labels, optionally through a detector-error model",
        inputs=("sim/semantic",),
    ),
    Backend(
        StageKind.SEGMENTER,
        "rednet",
        "lrognav.perception.rednet:build_segmenter",
        RednetSegmenterSettings,
        "RedNet RGB-D encoder-decoder (ONNX, onnxruntime); trained with lrognav train-segmenter",
        inputs=("sensor/rgbd",),
        extra="perception",
    ),
    Backend(
        StageKind.SEGMENTER,
        "maskrcnn",
        "lrognav.perception.maskrcnn:build_segmenter",
        MaskRcnnSettings,
        "torchvision COCO Mask R-CNN (R50-FPN) in onnxruntime, COCO classes mapped as SemExp",
        inputs=("sensor/rgbd",),
        extra="perception",
    ),
    Backend(
        StageKind.ROOMS,
        "gt",
        "lrognav.perception.rooms:build_ground_truth",
        GroundTruthRoomSettings,
        "simulator's true room of the agent through a seeded confusion model",
        inputs=("sim/semantic",),
    ),
    Backend(
        StageKind.ROOMS,
        "trained",
        "lrognav.perception.rooms_onnx:build_trained",
        OnnxRoomSettings,
        "small CNN trained on rendered frames (ONNX), top 3 of its softmax",
        inputs=("sensor/rgbd",),
        extra="perception",
    ),
    Backend(
        StageKind.ROOMS,
        "clip",
        "lrognav.perception.rooms_onnx:build_clip",
        ClipRoomSettings,
        "open_clip zero-shot (ONNX image encoder, precomputed prompt features), PredictRoomTypes top 3",
        inputs=("sensor/rgbd",),
        extra="perception",
    ),
    Backend(
        StageKind.ROOMS,
        "cooccurrence",
        "lrognav.perception.rooms_objects:build_objects",
        ObjectRoomSettings,
        "the objects a segmenter finds in the frame (segmenter=gt: sim/semantic; rednet: "
        "sensor/rgbd), P(room | objects) from Matterport3D counts; optionally x trained",
        inputs=("sensor/rgbd", "sim/semantic"),
    ),
    Backend(
        StageKind.GOAL,
        "fbe",
        "lrognav.planning.goal_backends:build_frontier",
        FrontierSettings,
        "frontier-based exploration: the nearest reachable frontier, re-chosen every T steps",
        inputs=("map/semantic", "task/goal"),
        extra="planner",
    ),
    Backend(
        StageKind.GOAL,
        "random",
        "lrognav.planning.goal_backends:build_random",
        RandomGoalSettings,
        "random baseline: a uniformly random reachable cell",
        inputs=("map/semantic", "task/goal"),
        extra="planner",
    ),
    Backend(
        StageKind.GOAL,
        "poni",
        "lrognav.planning.potential_policy:build_poni",
        PoniSettings,
        "PONI: ONNX object + area potentials, 0.5/0.5, argmax off explored cells; FBE fallback",
        inputs=("map/semantic", "task/goal"),
        extra="predictor",
    ),
    Backend(
        StageKind.GOAL,
        "lrognav",
        "lrognav.planning.potential_policy:build_lrognav",
        LrognavSettings,
        "LROGNav: ONNX object + area + O2R potentials, fused; room belief input; FBE fallback",
        inputs=("map/semantic", "task/goal", "perception/room"),
        extra="predictor",
    ),
)


class UnknownBackendError(LrognavError, ValueError):
    """A backend name that the table does not hold; the message lists the known ones."""


def backends(kind: StageKind | str) -> tuple[Backend, ...]:
    kind = StageKind(kind)
    return tuple(b for b in BACKENDS if b.kind == kind)


def backend_names(kind: StageKind | str) -> tuple[str, ...]:
    return tuple(b.name for b in backends(kind))


def backend(kind: StageKind | str, name: str) -> Backend:
    """The entry for ``name``; :class:`UnknownBackendError` lists the known names."""
    kind = StageKind(kind)
    for b in backends(kind):
        if b.name == name:
            return b
    known = ", ".join(backend_names(kind)) or "none yet"
    raise UnknownBackendError(f"unknown {kind.value} backend {name!r}; known: {known}")


def settings_for(entry: Backend, config: Any = None) -> Any:
    """``entry.settings`` filled from the same-named fields of ``config`` (a dataclass or a
    mapping); fields the config lacks keep their defaults."""
    if config is None:
        values: Mapping[str, Any] = {}
    elif isinstance(config, Mapping):
        values = config
    elif dataclasses.is_dataclass(config):
        values = {f.name: getattr(config, f.name) for f in dataclasses.fields(config)}
    else:
        raise TypeError(f"settings come from a dataclass or a mapping, not {type(config)}")
    names = {f.name for f in dataclasses.fields(entry.settings)}
    return entry.settings(**{k: v for k, v in values.items() if k in names})


def check_settings(kind: StageKind | str, name: str, settings: Iterable[tuple[str, Any]]) -> Any:
    """The settings of backend ``name`` of ``kind`` from ``(key, value)`` pairs, checked now: an
    unknown key or a bad value is one ``ValueError`` before any process or episode starts."""
    entry = backend(kind, name)
    known = {f.name for f in dataclasses.fields(entry.settings)}
    pairs = dict(settings)
    unknown = sorted(set(pairs) - known)
    if unknown:
        raise ValueError(
            f"{entry.kind.value} backend {name!r} has no setting {', '.join(unknown)}; "
            f"known: {', '.join(sorted(known)) or 'none'}"
        )
    return settings_for(entry, pairs)


def rooms_segmenter(segmenter: str, segmenter_settings: Mapping[str, Any]) -> dict[str, Any]:
    """The settings that make a rooms backend which runs its own segmenter (``cooccurrence``)
    run the stack's: the segmenter backend's name and its model file. The in-process agent, the
    demo and the distributed evaluation all pass these, so a run with learned perception never
    names rooms from the simulator's labels, in process or behind the bus alike."""
    out: dict[str, Any] = {"segmenter": segmenter}
    model = segmenter_settings.get("model_path") or segmenter_settings.get("maskrcnn_model_path")
    if model:
        out["segmenter_model_path"] = str(model)
    return out


def build(kind: StageKind | str, name: str, config: Any = None) -> Any:
    """Build backend ``name`` of ``kind`` with settings taken from ``config``.

    Raises :class:`UnknownBackendError` for an unknown name and ``ImportError`` naming the pip
    extra when the backend's dependencies are not installed.
    """
    entry = backend(kind, name)
    module_name, _, function = entry.factory.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        hint = f' (pip install "lrognav[{entry.extra}]")' if entry.extra else ""
        raise ImportError(
            f"{entry.kind.value} backend {entry.name!r} needs {exc.name}{hint}"
        ) from exc
    stage = getattr(module, function)(settings_for(entry, config))
    protocol = PROTOCOLS[entry.kind]
    if not isinstance(stage, protocol):
        raise TypeError(f"{entry.factory} built {type(stage).__name__}, not a {protocol.__name__}")
    return stage


def markdown_table(kind: StageKind | str | None = None) -> str:
    """The backends as Markdown (README, contract cards, ``lrognav backends --markdown``)."""
    rows = [
        "| stage | backend | service setting | reads | extra | what |",
        "|---|---|---|---|---|---|",
    ]
    for b in BACKENDS if kind is None else backends(kind):
        service, field_name = SERVICE_OF_KIND[b.kind]
        env = f"`LROGNAV_{service.upper()}_{field_name.upper()}={b.name}`"
        reads = ", ".join(f"`{t}`" for t in b.inputs) or "-"
        rows.append(
            f"| {b.kind.value} | `{b.name}` | {env} | {reads} | {b.extra or '-'} | {b.help} |"
        )
    return "\n".join(rows)


def with_backend_settings(kind: StageKind | str, base: type, name: str) -> type:
    """``base`` (a service's frozen config dataclass) plus every field of the settings of
    ``kind``'s backends that ``base`` does not have, with their defaults and help, so a new
    backend's settings reach the service's environment variables and flags with no edit there.
    Fields of the same name are one setting (``seed``); the first backend's default wins."""
    import typing

    have = {f.name for f in dataclasses.fields(base)}
    extra: list[tuple[str, Any, Any]] = []
    for entry in backends(kind):
        hints = typing.get_type_hints(entry.settings)
        for f in dataclasses.fields(entry.settings):
            if f.name in have:
                continue
            have.add(f.name)
            help_text = f.metadata.get("help") or f"{entry.name}: {f.name.replace('_', ' ')}"
            extra.append(
                (
                    f.name,
                    hints[f.name],
                    dataclasses.field(default=f.default, metadata={"help": help_text}),
                )
            )
    cls = dataclasses.make_dataclass(name, extra, bases=(base,), frozen=True)
    cls.__module__ = base.__module__
    cls.__doc__ = base.__doc__
    return cls
