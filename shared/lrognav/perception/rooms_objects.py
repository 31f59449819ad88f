"""The ``cooccurrence`` rooms backend: the room named by the objects the frame shows.

Consumes a :class:`~lrognav.stages.Frame`, a segmenter of the stage table run in process
(``segmenter``: ``gt`` reads ``frame.truth_labels``, the simulator's labels; ``rednet`` or
``maskrcnn`` read the RGB-D) and a room-objects statistics file (:data:`FORMAT`, JSON; the
shipped ``rooms-objects.json``, written by ``lrognav fit-rooms-objects``); produces a
:class:`~lrognav.messages.RoomBelief` of the 3 most likely rooms.

The model is naive Bayes over which object classes the frame shows. Each feature is one
Matterport3D (mpcat40) object class and the Gibson labels that are it (``appliances``: oven and
refrigerator). A room of type ``r`` holds on average ``rate[f, r]`` instances of feature ``f``
(Matterport3D's 90 buildings: instance counts over room counts, shrunk towards the average room
by one room's worth; a Gibson room with no Matterport3D counterpart, such as the child's room,
is the average room); a frame sees a ``visibility`` share of them, so the feature is in view
with probability ``q = 1 - exp(-visibility * rate)``. Then

    log P(r | frame) = log prior[r] + evidence_weight * sum_f log(q[f, r] if seen else 1 - q)

up to a constant, where a feature is seen when a ``min_fraction`` share (at least one pixel)
of the frame's pixels carry one of its labels (a share, so any camera size reads alike), and ``prior`` is the share of each room among training frames.
``visibility``, ``evidence_weight`` and ``min_fraction`` are chosen on training frames (the
20 Gibson training floors), never on the development floors. With ``image_weight`` > 0 the
``trained`` image classifier's softmax joins as a product of distributions,
``+ image_weight * log P_image(r)``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lrognav import messages as m
from lrognav.categories import GIBSON_OBJECTS, GIBSON_ROOMS, LABEL_OFFSET, MP3D_ROOM_TO_GIBSON
from lrognav.errors import LrognavError
from lrognav.inference.rooms import belief_message

FORMAT = "lrognav.room_objects/1"
SHIPPED = "rooms-objects.json"
TOP_K = 3
N_ROOMS = len(GIBSON_ROOMS)
# A probability never reaches 0 or 1: one unexpected object must not rule a room out.
Q_FLOOR = 1e-3

# mpcat40 class -> the Gibson objects that are it. The label images name Gibson objects; the
# counts name mpcat40 classes. "table" is every table and Gibson's dining-table the nearest
# class; "appliances" mixes ovens and fridges, so one feature stands for both.
FEATURES: dict[str, tuple[str, ...]] = {
    "chair": ("chair",),
    "sofa": ("couch",),
    "plant": ("potted plant",),
    "bed": ("bed",),
    "toilet": ("toilet",),
    "tv_monitor": ("tv",),
    "table": ("dining-table",),
    "sink": ("sink",),
    "appliances": ("oven", "refrigerator"),
}


class RoomObjectsError(LrognavError, ValueError):
    """A room-objects statistics file that is missing, malformed or inconsistent."""


@dataclass(frozen=True)
class RoomObjectModel:
    """``rate`` (F, 19) mean instances per room; ``prior`` (19,) sums to 1; ``features`` the
    mpcat40 names, ``feature_labels`` the label values (Gibson object index + 1) of each."""

    features: tuple[str, ...]
    feature_labels: tuple[tuple[int, ...], ...]
    rate: np.ndarray
    prior: np.ndarray
    visibility: float
    evidence_weight: float
    min_fraction: float
    provenance: dict[str, Any]

    def __post_init__(self) -> None:
        f = len(self.features)
        if len(self.feature_labels) != f or self.rate.shape != (f, N_ROOMS):
            raise RoomObjectsError(
                f"rate has shape {self.rate.shape}, expected ({f}, {N_ROOMS}) for {f} features"
            )
        if not np.all(np.isfinite(self.rate)) or (self.rate < 0).any():
            raise RoomObjectsError("rate must be finite and not negative")
        if self.prior.shape != (N_ROOMS,) or (self.prior <= 0).any():
            raise RoomObjectsError(f"prior must be {N_ROOMS} positive numbers")
        if not abs(float(self.prior.sum()) - 1.0) < 1e-6:
            raise RoomObjectsError(f"prior must sum to 1, sums to {self.prior.sum():.6f}")
        if not self.visibility > 0:
            raise RoomObjectsError(f"visibility must be positive, got {self.visibility}")
        if not self.evidence_weight >= 0:
            raise RoomObjectsError(f"evidence_weight must be >= 0, got {self.evidence_weight}")
        if not 0.0 <= self.min_fraction < 1.0:
            raise RoomObjectsError(f"min_fraction must be in [0, 1), got {self.min_fraction}")

    def with_params(
        self, visibility: float, evidence_weight: float, min_fraction: float
    ) -> RoomObjectModel:
        return RoomObjectModel(
            self.features,
            self.feature_labels,
            self.rate,
            self.prior,
            visibility,
            evidence_weight,
            min_fraction,
            self.provenance,
        )

    # ---- the math ------------------------------------------------------------------------------
    def seen(self, labels: np.ndarray) -> np.ndarray:
        """(F,) bool: which features ``labels`` ((H, W) uint8) shows on ``min_fraction`` of its
        pixels (one at least)."""
        labels = np.asarray(labels, np.uint8)
        need = max(1.0, self.min_fraction * labels.size)
        counts = np.bincount(labels.ravel(), minlength=256)
        return np.array([counts[list(ls)].sum() >= need for ls in self.feature_labels], bool)

    def log_posterior(self, seen: np.ndarray) -> np.ndarray:
        """(19,) log P(room | seen features), normalised."""
        q = np.clip(1.0 - np.exp(-self.visibility * self.rate), Q_FLOOR, 1.0 - Q_FLOOR)
        seen = np.asarray(seen, bool)[:, None]
        loglik = np.where(seen, np.log(q), np.log1p(-q)).sum(axis=0)
        return normalise_log(np.log(self.prior) + self.evidence_weight * loglik)

    # ---- the file ------------------------------------------------------------------------------
    def params(self) -> dict[str, Any]:
        return {
            "visibility": self.visibility,
            "evidence_weight": self.evidence_weight,
            "min_fraction": self.min_fraction,
        }

    def to_dict(self, params: dict[str, dict[str, Any]]) -> dict[str, Any]:
        """The file: the counts-derived rates and prior, and ``params`` (segmenter name ->
        :meth:`params`, and whatever else the fit records) for each segmenter fitted."""
        return {
            "format": FORMAT,
            "rooms": list(GIBSON_ROOMS),
            "features": {
                name: [GIBSON_OBJECTS[v - LABEL_OFFSET] for v in labels]
                for name, labels in zip(self.features, self.feature_labels, strict=True)
            },
            "rate": [[round(float(x), 6) for x in row] for row in self.rate],
            "prior": [float(x) for x in self.prior],
            "params": params,
            "provenance": self.provenance,
        }

    @staticmethod
    def read(path: str | Path) -> dict[str, Any]:
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except OSError as exc:
            raise RoomObjectsError(f"room-objects file {path}: {exc.strerror or exc}") from None
        except json.JSONDecodeError as exc:
            raise RoomObjectsError(f"room-objects file {path} is not JSON: {exc}") from None
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            got = data.get("format") if isinstance(data, dict) else type(data).__name__
            raise RoomObjectsError(f"room-objects file {path}: format is {got!r}, not {FORMAT!r}")
        return data

    @classmethod
    def load(cls, path: str | Path, segmenter: str = "gt") -> RoomObjectModel:
        """The model of ``path`` with the parameters fitted for ``segmenter``'s labels."""
        try:
            return cls.from_dict(cls.read(path), segmenter)
        except RoomObjectsError as exc:
            message = str(exc)
            if not message.startswith("room-objects file"):
                message = f"room-objects file {path}: {message}"
            raise RoomObjectsError(message) from None

    @classmethod
    def from_dict(cls, data: dict[str, Any], segmenter: str = "gt") -> RoomObjectModel:
        if tuple(data.get("rooms") or ()) != GIBSON_ROOMS:
            raise RoomObjectsError("its rooms differ from GIBSON_ROOMS")
        params = data.get("params")
        if not isinstance(params, dict) or segmenter not in params:
            have = ", ".join(sorted(params)) if isinstance(params, dict) else "none"
            raise RoomObjectsError(
                f"no parameters fitted for segmenter {segmenter!r} (it has: {have}); fit them "
                f"with `lrognav fit-rooms-objects --segmenter {segmenter}`"
            )
        try:
            features = dict(data["features"])
            labels = tuple(
                tuple(GIBSON_OBJECTS.index(o) + LABEL_OFFSET for o in objs)
                for objs in features.values()
            )
            chosen = params[segmenter]
            return cls(
                features=tuple(features),
                feature_labels=labels,
                rate=np.asarray(data["rate"], np.float64).reshape(len(features), -1),
                prior=np.asarray(data["prior"], np.float64),
                visibility=float(chosen["visibility"]),
                evidence_weight=float(chosen["evidence_weight"]),
                min_fraction=float(chosen["min_fraction"]),
                provenance=dict(data.get("provenance") or {}),
            )
        except RoomObjectsError:
            raise
        except (KeyError, TypeError, ValueError) as exc:
            raise RoomObjectsError(
                f"incomplete or malformed ({type(exc).__name__}: {exc})"
            ) from None


def normalise_log(logp: np.ndarray) -> np.ndarray:
    return logp - (np.max(logp) + math.log(np.exp(logp - np.max(logp)).sum()))


def top_rooms(logp: np.ndarray, k: int = TOP_K) -> list[tuple[int, float]]:
    """The ``k`` most likely rooms with their probabilities (ties: the lower index first)."""
    order = np.argsort(-logp, kind="stable")[:k]
    return [(int(i), float(np.exp(logp[i]))) for i in order]


# ---- statistics from Matterport3D ---------------------------------------------------------------


def mp3d_rates(data_dir: str | Path) -> tuple[np.ndarray, dict[str, Any]]:
    """(F, 19) mean instances of each feature per Gibson room from the Matterport3D co-occurrence
    counts in ``data_dir/mp3d_cooccurrence``, and their provenance. A room type seen in ``n``
    rooms gets ``(count + mean) / (n + 1)``: one average room's worth of shrinkage, so a rare
    type is not named by one building; a Gibson room with no Matterport3D counterpart is the
    average room (its objects say nothing for or against it)."""
    from lrognav.knowledge.stats import DataNotFoundError, _load_npy, _read_json

    root = Path(data_dir) / "mp3d_cooccurrence"
    labels_path = root / "labels_decoded_mpcat40.json"
    if not labels_path.is_file():
        raise RoomObjectsError(f"{labels_path} not found (the research data's mp3d_cooccurrence)")
    labels = _read_json(labels_path)
    data_rooms, data_objects = list(labels["rooms"]), list(labels["objects_mpcat40"])
    try:
        room_object = _load_npy(
            root / "mpcat40_gt" / "room_object.npy", (len(data_rooms), len(data_objects))
        )
        building_room = _load_npy(
            root / "mpcat40_gt" / "building_room.npy", (None, len(data_rooms))
        )
    except DataNotFoundError as exc:
        raise RoomObjectsError(str(exc)) from None
    missing = [f for f in FEATURES if f not in data_objects]
    if missing:
        raise RoomObjectsError(f"{labels_path}: no mpcat40 object {', '.join(missing)}")
    counts = np.zeros((len(FEATURES), N_ROOMS))
    rooms = np.zeros(N_ROOMS)
    per_data_room = building_room.sum(axis=0)
    columns = [data_objects.index(f) for f in FEATURES]
    for r, data_room in enumerate(data_rooms):
        gibson = MP3D_ROOM_TO_GIBSON.get(data_room)
        if gibson is None:
            continue
        g = GIBSON_ROOMS.index(gibson)
        rooms[g] += per_data_room[r]
        counts[:, g] += room_object[r, columns]
    mapped = rooms > 0
    mean = counts[:, mapped].sum(axis=1) / rooms[mapped].sum()
    rate = np.repeat(mean[:, None], N_ROOMS, axis=1)
    rate[:, mapped] = (counts[:, mapped] + mean[:, None]) / (rooms[mapped] + 1.0)
    provenance = {
        "source": "Matterport3D co-occurrence counts (mpcat40_gt/room_object.npy, "
        "building_room.npy; 90 buildings), derived counts only",
        "rooms_per_gibson_room": {GIBSON_ROOMS[i]: int(rooms[i]) for i in range(N_ROOMS)},
        "room_mapping": "lrognav.categories.MP3D_ROOM_TO_GIBSON",
        "rooms_without_counterpart": [GIBSON_ROOMS[i] for i in range(N_ROOMS) if not mapped[i]],
    }
    return rate, provenance


def frame_prior(room_labels: np.ndarray) -> np.ndarray:
    """(19,) share of each room among labelled frames, plus one frame of each (no room is
    impossible)."""
    counts = np.bincount(np.asarray(room_labels, np.int64), minlength=N_ROOMS) + 1.0
    return counts / counts.sum()


def feature_labels() -> tuple[tuple[int, ...], ...]:
    return tuple(
        tuple(GIBSON_OBJECTS.index(o) + LABEL_OFFSET for o in objs) for objs in FEATURES.values()
    )


def fit(
    rate: np.ndarray,
    provenance: dict[str, Any],
    room_labels: np.ndarray,
    label_images: np.ndarray,
    visibilities: tuple[float, ...] = (0.05, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 1.5),
    weights: tuple[float, ...] = (0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0),
    # 1, 10, 50 and 200 pixels of a 160 x 120 frame
    min_fractions: tuple[float, ...] = (0.0, 0.0005, 0.0025, 0.01),
    features: tuple[str, ...] = tuple(FEATURES),
    labels_of_features: tuple[tuple[int, ...], ...] | None = None,
) -> tuple[RoomObjectModel, list[dict[str, float]]]:
    """The model whose ``visibility``, ``evidence_weight`` and ``min_fraction`` give the best
    top-1 on the given (training) frames, ties to the earlier grid point, and the grid's
    scores. ``features`` (default :data:`FEATURES`) name the rows of ``rate``."""
    prior = frame_prior(room_labels)
    labels_of_features = labels_of_features or feature_labels()
    base = RoomObjectModel(features, labels_of_features, rate, prior, 1.0, 1.0, 0.0, provenance)
    truth = np.asarray(room_labels, np.int64)
    grid: list[dict[str, float]] = []
    best: tuple[float, RoomObjectModel] | None = None
    for frac in min_fractions:
        seen = np.stack([base.with_params(1.0, 1.0, frac).seen(lab) for lab in label_images])
        for v in visibilities:
            for w in weights:
                model = base.with_params(v, w, frac)
                guesses = np.array([int(np.argmax(model.log_posterior(s))) for s in seen])
                top1 = float(np.mean(guesses == truth)) if len(truth) else 0.0
                grid.append(
                    {"visibility": v, "evidence_weight": w, "min_fraction": frac, "top1": top1}
                )
                if best is None or top1 > best[0]:
                    best = (top1, model)
    assert best is not None
    return best[1], grid


# ---- the backend --------------------------------------------------------------------------------


class ObjectRoomClassifier:
    """The ``cooccurrence`` rooms backend: a segmenter's labels through :class:`RoomObjectModel`,
    optionally times the ``trained`` image classifier (``image`` an OnnxRoomModel)."""

    def __init__(
        self,
        segmenter: Any,
        model: RoomObjectModel,
        image: Any = None,
        image_weight: float = 0.0,
        top_k: int = TOP_K,
        segmenter_name: str = "",
    ) -> None:
        self.segmenter = segmenter
        self.model = model
        self.image = image
        self.image_weight = image_weight
        self.top_k = top_k
        # The service subscribes to what the segmenter reads: the gt segmenter only the
        # simulator's labels, a learned one the camera.
        self.input_topic = "sim/semantic" if segmenter_name == "gt" else "sensor/rgbd"

    def reset(self, episode_seed: int = 0) -> None:
        self.segmenter.reset(episode_seed)

    def probabilities(self, frame: Any) -> np.ndarray:
        """(19,) P(room | frame)."""
        labels = self.segmenter.segment(frame)
        logp = self.model.log_posterior(self.model.seen(labels))
        if self.image is not None and self.image_weight > 0 and frame.rgb is not None:
            image = np.clip(self.image.probabilities(frame.rgb), 1e-12, None)
            logp = normalise_log(logp + self.image_weight * np.log(image))
        return np.exp(logp)

    def classify(self, frame: Any) -> m.RoomBelief:
        labels_missing = self.input_topic == "sim/semantic" and frame.truth_labels is None
        rgbd_missing = self.input_topic == "sensor/rgbd" and (
            frame.rgb is None or frame.depth_m is None
        )
        if labels_missing or rgbd_missing:  # nothing to read: the "unknown room" belief
            pairs: list[tuple[int, float]] = []
        else:
            pairs = top_rooms(np.log(np.clip(self.probabilities(frame), 1e-300, None)), self.top_k)
        return belief_message(pairs, seq=frame.seq, stamp_ns=frame.stamp_ns, backend="cooccurrence")


def shipped_model() -> Path:
    from lrognav import models_dir

    return models_dir() / SHIPPED


def build_segmenter(settings: Any) -> Any:
    """The segmenter a ``cooccurrence`` backend with ``settings`` runs on each frame."""
    from lrognav import stages
    from lrognav.stages import StageKind

    segmenter_settings: dict[str, Any] = {
        "device": settings.device,
        "threads": settings.threads,
        "min_score": settings.segmenter_min_score,
    }
    if settings.segmenter_model_path:
        segmenter_settings["model_path"] = settings.segmenter_model_path
        segmenter_settings["maskrcnn_model_path"] = settings.segmenter_model_path
    return stages.build(StageKind.SEGMENTER, settings.segmenter, segmenter_settings)


def build_objects(settings: Any) -> ObjectRoomClassifier:
    """The :data:`lrognav.stages.BACKENDS` factory of ``cooccurrence``."""
    from lrognav.inference.onnx_model import ModelLoadError

    path = Path(settings.objects_model) if settings.objects_model else shipped_model()
    try:
        model = RoomObjectModel.load(path, settings.segmenter)
    except RoomObjectsError as exc:
        raise ModelLoadError(f"cooccurrence rooms: {exc}") from None
    segmenter = build_segmenter(settings)
    image = None
    if settings.image_weight > 0:
        from lrognav.perception.rooms_onnx import OnnxRoomModel, shipped_trained_model

        image_path = settings.model_path or shipped_trained_model()
        image = OnnxRoomModel.load(image_path, "trained", settings.device, settings.threads)
    return ObjectRoomClassifier(
        segmenter, model, image, settings.image_weight, segmenter_name=settings.segmenter
    )
