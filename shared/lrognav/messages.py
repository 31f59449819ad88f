"""Every payload type on the bus, one place, versioned.

Consumes nothing; produces frozen pydantic v2 models with SI units in field names. Each concrete
message class carries ``SCHEMA`` (its name) and ``VERSION``; together they travel in the Zenoh
encoding (``application/msgpack;RgbdFrame/v1``) and inside the payload, so a recording or a
plain Zenoh tool can tell what it holds. Schemas change additively (new fields get defaults); a
breaking change is a new class with ``VERSION + 1``, registered beside the old one.

Every float that must be a number is pydantic's ``FiniteFloat``: NaN and inf are refused where the
message is made and where it is decoded (a counted decode error), since one NaN pose or origin
poisons every map cell and plan computed from it. Array fields hold numpy arrays. They are validated for dtype and rank, accept nested lists (so
``lrognav pub`` can take JSON), and decoded arrays are read-only views of the received buffer.
"""

from __future__ import annotations

import math
import time
from enum import IntEnum, StrEnum
from typing import Annotated, Any, ClassVar

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    FiniteFloat,
    PlainSerializer,
    PlainValidator,
    WithJsonSchema,
    field_validator,
    model_validator,
)

from lrognav.categories import GIBSON_OBJECTS, GIBSON_ROOMS


def _array_type(dtypes: tuple[str, ...], ndim: int) -> Any:
    """An annotated ndarray type accepting only ``dtypes`` and rank ``ndim``."""
    allowed = tuple(np.dtype(d) for d in dtypes)

    def validate(value: Any) -> np.ndarray:
        if isinstance(value, np.ndarray):
            arr = value
        elif isinstance(value, list | tuple):
            try:
                arr = np.asarray(value, dtype=allowed[0])
            except (ValueError, TypeError, OverflowError) as exc:
                raise ValueError(f"cannot make a {allowed[0]} array from the list: {exc}") from None
        else:
            raise ValueError(f"expected an array, got {type(value).__name__}")
        if arr.dtype not in allowed:
            names = " or ".join(str(d) for d in allowed)
            raise ValueError(f"expected dtype {names}, got {arr.dtype}")
        if arr.ndim != ndim:
            raise ValueError(f"expected a {ndim}-D array, got shape {arr.shape}")
        return arr

    def to_json(arr: np.ndarray) -> Any:
        return arr.tolist()

    schema = {
        "type": "array",
        "description": f"{ndim}-D array of {' or '.join(str(d) for d in allowed)}; on the wire "
        "a map {__nd__, dtype, shape, enc, data} (see lrognav.codec)",
    }
    return Annotated[
        np.ndarray,
        PlainValidator(validate),
        PlainSerializer(to_json, when_used="json"),
        WithJsonSchema(schema),
    ]


UInt8Image = _array_type(("uint8",), 3)
UInt8Mask = _array_type(("uint8",), 2)
Float32Image = _array_type(("float32",), 2)
MapStack = _array_type(("float32", "uint8", "bool"), 3)
Float32Stack = _array_type(("float32",), 3)


def _now_ns() -> int:
    return time.time_ns()


class Model(BaseModel):
    """Base of every nested record: frozen, no unknown fields, arrays allowed."""

    model_config = ConfigDict(frozen=True, extra="forbid", arbitrary_types_allowed=True)


class Message(Model):
    """Base of every top-level payload: a wall-clock stamp and a step counter.

    ``stamp_ns`` is ``time.time_ns()`` at the source (when the data was captured, not when it was
    sent), so latency across hosts is meaningful as far as their clocks agree. ``seq`` counts the
    source's frames; derived messages carry the ``seq`` of the frame they came from, which is how
    lock-step evaluation pairs an action with its frame.
    """

    SCHEMA: ClassVar[str] = ""
    VERSION: ClassVar[int] = 0

    stamp_ns: int = Field(default_factory=_now_ns, ge=0)
    seq: int = Field(default=0, ge=0)

    @classmethod
    def schema_id(cls) -> str:
        return f"{cls.SCHEMA}/v{cls.VERSION}"


# ---- geometry -----------------------------------------------------------------------------


class Pose2D(Model):
    """A planar pose in the world frame (x east, y north, yaw counter-clockwise from +x)."""

    x_m: FiniteFloat
    y_m: FiniteFloat
    yaw_rad: FiniteFloat


class CameraIntrinsics(Model):
    """Pinhole intrinsics in pixels; when absent, receivers derive them from ``hfov_rad``."""

    fx_px: FiniteFloat = Field(gt=0)
    fy_px: FiniteFloat = Field(gt=0)
    cx_px: FiniteFloat
    cy_px: FiniteFloat


# ---- sensors ------------------------------------------------------------------------------


class RgbdFrame(Message):
    """One RGB-D capture with the pose it was taken at.

    ``depth_m`` is metric depth along the optical axis; 0 marks no reading (out of
    ``[depth_min_m, depth_max_m]`` or dropped out).
    """

    SCHEMA: ClassVar[str] = "RgbdFrame"
    VERSION: ClassVar[int] = 1

    rgb: UInt8Image
    depth_m: Float32Image
    hfov_rad: FiniteFloat = Field(gt=0, lt=math.pi)
    camera_height_m: FiniteFloat = Field(gt=0)
    pose: Pose2D
    intrinsics: CameraIntrinsics | None = None
    depth_min_m: FiniteFloat = Field(default=0.5, ge=0)
    depth_max_m: FiniteFloat = Field(default=5.0, gt=0)

    @model_validator(mode="after")
    def _shapes(self) -> RgbdFrame:
        if self.rgb.shape[2] != 3:
            raise ValueError(f"rgb must be HxWx3, got {self.rgb.shape}")
        if self.depth_m.shape != self.rgb.shape[:2]:
            raise ValueError(
                f"depth_m {self.depth_m.shape} and rgb {self.rgb.shape} differ in size"
            )
        if self.depth_min_m >= self.depth_max_m:
            raise ValueError("depth_min_m must be below depth_max_m")
        return self


class Odometry(Message):
    """The base's pose estimate (odometry frame) and body velocities."""

    SCHEMA: ClassVar[str] = "Odometry"
    VERSION: ClassVar[int] = 1

    pose: Pose2D
    linear_mps: FiniteFloat = 0.0
    angular_radps: FiniteFloat = 0.0


class BaseState(Message):
    """Safety sensors and power of the mobile base."""

    SCHEMA: ClassVar[str] = "BaseState"
    VERSION: ClassVar[int] = 1

    bumper_left: bool = False
    bumper_center: bool = False
    bumper_right: bool = False
    cliff_left: bool = False
    cliff_center: bool = False
    cliff_right: bool = False
    wheel_drop_left: bool = False
    wheel_drop_right: bool = False
    battery_v: FiniteFloat | None = None
    battery_percent: FiniteFloat | None = Field(default=None, ge=0, le=100)
    charging: bool = False
    motion_inhibited: bool = False


class BaseEventKind(StrEnum):
    BUMPER_PRESSED = "bumper_pressed"
    BUMPER_RELEASED = "bumper_released"
    CLIFF_DETECTED = "cliff_detected"
    CLIFF_CLEARED = "cliff_cleared"
    WHEEL_DROPPED = "wheel_dropped"
    WHEEL_RAISED = "wheel_raised"
    BUTTON_PRESSED = "button_pressed"
    BUTTON_RELEASED = "button_released"
    OVER_CURRENT = "over_current"
    CHARGER_CHANGED = "charger_changed"
    BATTERY_LEVEL_CHANGED = "battery_level_changed"
    WATCHDOG_STOP = "watchdog_stop"
    FEEDBACK_LOST = "feedback_lost"
    FEEDBACK_RESTORED = "feedback_restored"
    LINK_DOWN = "link_down"
    LINK_UP = "link_up"


class BaseEvent(Message):
    """Something the base did on its own: a safety stop, a watchdog stop, a lost link."""

    SCHEMA: ClassVar[str] = "BaseEvent"
    VERSION: ClassVar[int] = 1

    kind: BaseEventKind
    stopped_base: bool = False
    detail: str = ""


# ---- perception ---------------------------------------------------------------------------


class SemanticFrameV1(Message):
    """``SemanticFrame/v1`` (superseded by v2; kept so that recordings of it still decode).

    ``labels``: 0 no category, ``k + 1`` for Gibson object ``k``, 16 for "other"
    (``lrognav.categories.LABEL_*``).
    """

    SCHEMA: ClassVar[str] = "SemanticFrame"
    VERSION: ClassVar[int] = 1

    labels: UInt8Mask
    backend: str = ""

    @field_validator("labels")
    @classmethod
    def _label_range(cls, v: np.ndarray) -> np.ndarray:
        if v.size and int(v.max()) > len(GIBSON_OBJECTS) + 1:
            raise ValueError(f"label {int(v.max())} is beyond the 15 categories + other")
        return v


class SemanticFrame(SemanticFrameV1):
    """Per-pixel category labels for the frame with the same ``seq``.

    ``labels``: 0 no category, ``k + 1`` for Gibson object ``k``, 16 for "other"
    (``lrognav.categories.LABEL_*``). v2 adds ``truth_room``: on ``sim/semantic``, the
    ``GIBSON_ROOMS`` index of the room the agent truly stands in (the input of the ``gt`` rooms
    backend); -1 for none or unknown (between rooms, a real camera, any segmenter's output).
    A new version, not a new v1 field: decoders forbid unknown fields (see ``LongTermGoal``).
    """

    VERSION: ClassVar[int] = 2

    truth_room: int = Field(default=-1, ge=-1, lt=len(GIBSON_ROOMS))


class RoomScore(Model):
    room: str
    probability: FiniteFloat = Field(ge=0.0, le=1.0)

    @field_validator("room")
    @classmethod
    def _known_room(cls, v: str) -> str:
        if v not in GIBSON_ROOMS:
            raise ValueError(f"unknown room {v!r}")
        return v


class RoomBelief(Message):
    """The most likely rooms the camera sees, most likely first."""

    SCHEMA: ClassVar[str] = "RoomBelief"
    VERSION: ClassVar[int] = 1

    rooms: tuple[RoomScore, ...]
    backend: str = ""

    @field_validator("rooms")
    @classmethod
    def _sorted(cls, v: tuple[RoomScore, ...]) -> tuple[RoomScore, ...]:
        probs = [r.probability for r in v]
        if probs != sorted(probs, reverse=True):
            raise ValueError("rooms must be sorted by decreasing probability")
        return v


# ---- maps and goals -----------------------------------------------------------------------


class SemanticMap(Message):
    """The allocentric semantic map (SemExp layout, ``categories.ONLINE_MAP_CHANNELS``).

    Cell ``[c, row, col]`` has its centre at ``origin + ((col, row) + 0.5) * resolution_m``.
    """

    SCHEMA: ClassVar[str] = "SemanticMap"
    VERSION: ClassVar[int] = 1

    channels: MapStack
    channel_names: tuple[str, ...]
    resolution_m: FiniteFloat = Field(gt=0)
    origin_x_m: FiniteFloat
    origin_y_m: FiniteFloat
    agent_pose: Pose2D
    agent_row: int
    agent_col: int

    @model_validator(mode="after")
    def _names(self) -> SemanticMap:
        if len(self.channel_names) != self.channels.shape[0]:
            raise ValueError(
                f"{len(self.channel_names)} channel names for {self.channels.shape[0]} channels"
            )
        return self


class SemanticMapDelta(Message):
    """What changed in the mapper's map with one frame (``map/delta``), or all of it (a keyframe).

    The map itself is :class:`SemanticMap`'s: same header, uint8 channels. ``values`` are the new
    contents of channels ``changed`` in the window ``[row0 : row0 + h, col0 : col0 + w]``
    (``h, w = values.shape[1:]``); every other cell keeps its value. A receiver applies update
    ``n`` only on top of update ``n - 1`` of the same map (``map_stamp_ns``: the stamp of the
    frame the map was started with; a new episode is a new map), or takes a keyframe
    (``keyframe``: all channels, the whole map) whatever it holds. Anything else is a gap: the
    receiver must not guess, it asks the mapper's ``map/keyframe`` queryable for the whole map
    (see :mod:`lrognav.mapping.delta`). A repeat of the update it holds changes nothing (a
    resent frame).
    """

    SCHEMA: ClassVar[str] = "SemanticMapDelta"
    VERSION: ClassVar[int] = 1

    map_stamp_ns: int = Field(ge=0)
    update: int = Field(ge=0)
    keyframe: bool
    map_shape: tuple[int, int, int]  # channels, rows, cols of the whole map
    channel_names: tuple[str, ...]
    row0: int = Field(ge=0)
    col0: int = Field(ge=0)
    changed: tuple[int, ...]
    values: MapStack
    resolution_m: FiniteFloat = Field(gt=0)
    origin_x_m: FiniteFloat
    origin_y_m: FiniteFloat
    agent_pose: Pose2D
    agent_row: int
    agent_col: int

    @model_validator(mode="after")
    def _window(self) -> SemanticMapDelta:
        n, rows, cols = self.map_shape
        if min(self.map_shape) < 1 or len(self.channel_names) != n:
            raise ValueError(f"map_shape {self.map_shape} with {len(self.channel_names)} names")
        if self.values.dtype != np.uint8:
            raise ValueError(f"values must be uint8 (value x 255), got {self.values.dtype}")
        if len(set(self.changed)) != len(self.changed) or not all(0 <= c < n for c in self.changed):
            raise ValueError(
                f"changed {self.changed}: channel indices must be unique, in 0..{n - 1}"
            )
        k, h, w = self.values.shape
        if k != len(self.changed):
            raise ValueError(f"{k} value planes for {len(self.changed)} changed channels")
        if self.row0 + h > rows or self.col0 + w > cols:
            raise ValueError(
                f"window {h}x{w} at ({self.row0}, {self.col0}) leaves the {rows}x{cols} map"
            )
        if self.keyframe and (k, h, w) != self.map_shape:
            raise ValueError(f"a keyframe holds the whole map {self.map_shape}, got {(k, h, w)}")
        if self.keyframe and self.changed != tuple(range(n)):
            raise ValueError("a keyframe lists every channel in order")
        return self


class Potentials(Message):
    """Potential maps the goal predictor chose its goal from (for monitoring and analysis)."""

    SCHEMA: ClassVar[str] = "Potentials"
    VERSION: ClassVar[int] = 1

    target: str
    values: Float32Stack
    names: tuple[str, ...]
    resolution_m: FiniteFloat = Field(gt=0)
    origin_x_m: FiniteFloat
    origin_y_m: FiniteFloat

    @model_validator(mode="after")
    def _names(self) -> Potentials:
        if len(self.names) != self.values.shape[0]:
            raise ValueError(f"{len(self.names)} names for {self.values.shape[0]} potential maps")
        return self


class GoalSource(StrEnum):
    PREDICTOR = "predictor"
    FRONTIER = "frontier"
    TARGET = "target"
    RANDOM = "random"  # the random-goal baseline


class LongTermGoalV1(Message):
    """``LongTermGoal/v1`` (superseded by v2; kept so that recordings of it still decode)."""

    SCHEMA: ClassVar[str] = "LongTermGoal"
    VERSION: ClassVar[int] = 1

    row: int
    col: int
    x_m: FiniteFloat
    y_m: FiniteFloat
    source: GoalSource
    target: str
    target_found: bool = False


class LongTermGoal(LongTermGoalV1):
    """Where the planner should head: a map cell and its world position.

    v2 adds which goal backend decided (``method``) and, when a learned policy could not run its
    model and explores with FBE instead, why (``fallback_reason``; None while the model runs).
    A new version rather than a new field on v1: decoders forbid unknown fields and the v1
    golden bytes are fixed, so a v1 reader could not have read the grown message.
    """

    VERSION: ClassVar[int] = 2

    method: str = ""
    fallback_reason: str | None = None


class DiscreteAction(IntEnum):
    """Habitat ObjectNav actions; the values are Habitat's action ids."""

    STOP = 0
    MOVE_FORWARD = 1
    TURN_LEFT = 2
    TURN_RIGHT = 3


class ActionCommand(Message):
    """A discrete action; ``seq`` is the frame it answers."""

    SCHEMA: ClassVar[str] = "ActionCommand"
    VERSION: ClassVar[int] = 1

    action: DiscreteAction


class VelocityCommand(Message):
    """A body velocity command for a differential-drive base."""

    SCHEMA: ClassVar[str] = "VelocityCommand"
    VERSION: ClassVar[int] = 1

    linear_mps: FiniteFloat
    angular_radps: FiniteFloat


# ---- task ---------------------------------------------------------------------------------


class TaskGoal(Message):
    """The object category to find in the current episode."""

    SCHEMA: ClassVar[str] = "TaskGoal"
    VERSION: ClassVar[int] = 1

    target: str
    episode_id: str = ""

    @field_validator("target")
    @classmethod
    def _known(cls, v: str) -> str:
        if v not in GIBSON_OBJECTS:
            raise ValueError(f"unknown object category {v!r}")
        return v


class EpisodePhase(StrEnum):
    RESET = "reset"
    RUNNING = "running"
    ENDED = "ended"


class EpisodeOutcome(StrEnum):
    SUCCESS = "success"
    STOPPED_OUTSIDE = "stopped_outside"
    STEP_LIMIT = "step_limit"
    ABORTED = "aborted"
    # An evaluation row's: the start could not be placed (a failure), or the episode raised.
    INVALID_START = "invalid_start"
    ERROR = "error"


class EpisodeStatus(Message):
    """Progress and, once ended, the SemExp metrics of the running episode."""

    SCHEMA: ClassVar[str] = "EpisodeStatus"
    VERSION: ClassVar[int] = 1

    episode_id: str
    house: str
    target: str
    phase: EpisodePhase
    step: int = Field(ge=0)
    max_steps: int = Field(gt=0)
    path_length_m: FiniteFloat = Field(default=0.0, ge=0)
    distance_to_goal_m: FiniteFloat | None = None  # None off the goal's reach
    outcome: EpisodeOutcome | None = None
    success: bool | None = None
    spl: FiniteFloat | None = Field(default=None, ge=0, le=1)
    # inf is a result, not an error: an agent that ended off the goal's reach (SemExp's DTS);
    # NaN fails ge=0.
    dts_m: float | None = Field(default=None, ge=0)


class SimReset(Message):
    """Request to the simulator's reset queryable: which house and episode to start.

    Empty fields keep the simulator's configured defaults; ``episode_index`` counts episodes in
    the house's episode list (sampled or loaded), ``target`` overrides its goal category.
    """

    SCHEMA: ClassVar[str] = "SimReset"
    VERSION: ClassVar[int] = 1

    house: str = ""
    episode_index: int | None = Field(default=None, ge=0)
    target: str | None = None
    seed: int | None = None

    @field_validator("target")
    @classmethod
    def _known(cls, v: str | None) -> str | None:
        if v is not None and v not in GIBSON_OBJECTS:
            raise ValueError(f"unknown object category {v!r}")
        return v


class SimResetReply(Message):
    """What the simulator started: the episode, its goal and its start."""

    SCHEMA: ClassVar[str] = "SimResetReply"
    VERSION: ClassVar[int] = 1

    episode_id: str
    house: str
    target: str
    start_pose: Pose2D
    geodesic_distance_m: float = Field(ge=0)
    max_steps: int = Field(gt=0)


# ---- service health -----------------------------------------------------------------------


class Direction(StrEnum):
    IN = "in"
    OUT = "out"


class TopicCountersV1(Model):
    """One topic's counters in ``ServiceStats/v1`` (kept so that v1 answers still decode)."""

    key: str
    direction: Direction
    messages: int = 0
    bytes: int = 0
    dropped: int = 0
    decode_errors: int = 0
    handler_errors: int = 0
    handler_time_mean_ms: float = 0.0
    handler_time_max_ms: float = 0.0


class TopicCounters(TopicCountersV1):
    """One topic's counters. In: ``messages`` received = ``handled`` + ``dropped`` (shed by the
    service's queue, or discarded by its handler: a frame whose pair never came, labels too
    old; those are not ``handled``) + ``decode_errors`` + ``refused`` (beyond the topic's byte
    cap) + those still queued. ``transport_dropped``: samples published but never received (gaps in the
    publishers' sequence numbers: Zenoh dropped them under congestion). ``ServiceStats/v2``
    adds the last three fields."""

    handled: int = 0
    refused: int = 0
    transport_dropped: int = 0


class ServiceStatsV1(Message):
    """``ServiceStats/v1`` (superseded by v2; kept so that older services still answer)."""

    SCHEMA: ClassVar[str] = "ServiceStats"
    VERSION: ClassVar[int] = 1

    service: str
    pid: int
    uptime_s: float
    topics: tuple[TopicCountersV1, ...]


class ServiceStats(ServiceStatsV1):
    """Counters a service answers on its stats queryable.

    v2's topic counters add ``handled``, ``refused`` and ``transport_dropped`` (see
    :class:`TopicCounters`); a new version because decoders forbid unknown fields.
    """

    VERSION: ClassVar[int] = 2

    topics: tuple[TopicCounters, ...]


MESSAGE_TYPES: tuple[type[Message], ...] = (
    RgbdFrame,
    Odometry,
    BaseState,
    BaseEvent,
    SemanticFrameV1,
    SemanticFrame,
    RoomBelief,
    SemanticMap,
    SemanticMapDelta,
    Potentials,
    LongTermGoalV1,
    LongTermGoal,
    ActionCommand,
    VelocityCommand,
    TaskGoal,
    EpisodeStatus,
    SimReset,
    SimResetReply,
    ServiceStatsV1,
    ServiceStats,
)
