"""The learned room backends at run time: ``trained`` (a small classifier) and ``clip`` (open_clip
zero-shot), both exported networks in onnxruntime, with numpy preprocessing only (no torch, no
open_clip, no OpenCV).

Consumes a :class:`~lrognav.stages.Frame` (``rgb``) and an ONNX file whose model card
(``metadata_props`` key :data:`lrognav.inference.onnx_model.MODEL_CARD_KEY`) has :data:`CARD_FORMAT`;
produces a :class:`~lrognav.messages.RoomBelief` of the ``top_k`` (3) most likely rooms.

Room model card (JSON object):

- ``format``: :data:`CARD_FORMAT`; ``kind``: ``"trained"`` or ``"clip"``;
- ``rooms``: the vocabulary, which must be ``GIBSON_ROOMS``;
- ``input``: ``{"name", "height", "width", "resize", "kernel"}``: the graph reads
  ``(N, 3, height, width)`` float32 RGB in [0, 1] (any normalisation is inside the graph);
  ``resize`` ``"stretch"`` (straight to height x width) or ``"shorter_side_crop"`` (shorter side
  to the crop size, then a centred crop: open_clip's Resize + CenterCrop); ``kernel``
  ``"bilinear"`` or ``"bicubic"``, resampled as PIL does (antialiased when shrinking), which is
  what open_clip's transforms run;
- ``output``: the graph's output, ``(N, 19)`` logits (``trained``) or ``(N, D)`` image features
  (``clip``);
- ``clip`` only: ``text_features``: the file beside the ONNX file (``.npz`` with ``features``
  ``(19, D)`` float32, the text encoder's output for ``prompts``, unnormalised, and
  ``logit_scale``, CLIP's exp'd temperature), ``text_features_sha256`` of that file,
  ``prompts`` and ``model_name`` for provenance.

``clip`` scores follow the paper's PredictRoomTypes: similarities of the image features with
the 19 prompt features, a softmax over the 19 rooms, the top 3 with their softmax probabilities
(not renormalised). ``similarity="clip"`` (default) takes the similarities as CLIP itself
defines its logits, ``logit_scale * cos(image, text)``, which is what the authors' released code
computes (``logits_per_image`` of ``model(image, text)`` in ``robot/scripts/sem_policy.py``);
``similarity="dot"`` takes the pseudocode literally, ``encode_image @ encode_text.T`` on the
unnormalised features. The pseudocode's ``top_probs[0][index]`` indexes the top-3 probabilities
by room index (a slip: it fails for any room index past 2); the probability of each ranked room
is used here. ``trained`` scores are the softmax of its logits, top 3 the same way.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from lrognav import messages as m
from lrognav.categories import GIBSON_ROOMS
from lrognav.inference.onnx_model import ModelLoadError, ModelRunError, open_session
from lrognav.inference.rooms import belief_message

CARD_FORMAT = "lrognav.room_model/1"
KINDS: tuple[str, ...] = ("trained", "clip")
RESIZES: tuple[str, ...] = ("stretch", "shorter_side_crop")
KERNELS: tuple[str, ...] = ("bilinear", "bicubic")
SIMILARITIES: tuple[str, ...] = ("clip", "dot")
OUTPUT_OF_KIND = {"trained": "logits", "clip": "image_features"}
TOP_K = 3
SHIPPED_TRAINED = "rooms-tiny.onnx"


# ---- PIL-style separable resampling ----------------------------------------------------------


def _bicubic(x: np.ndarray) -> np.ndarray:
    a = -0.5  # PIL's bicubic constant
    x = np.abs(x)
    return np.where(
        x < 1.0,
        ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0,
        np.where(x < 2.0, (((x - 5.0) * x + 8.0) * x - 4.0) * a, 0.0),
    )


def _bilinear(x: np.ndarray) -> np.ndarray:
    return np.clip(1.0 - np.abs(x), 0.0, None)


_KERNELS = {"bicubic": (_bicubic, 2.0), "bilinear": (_bilinear, 1.0)}


@lru_cache(maxsize=64)
def resample_matrix(n_in: int, n_out: int, kernel: str) -> np.ndarray:
    """(n_out, n_in) weights of PIL's ``ImagingResample`` along one axis (its support widens
    by the scale when shrinking, which is the antialiasing torchvision's PIL path gets)."""
    fn, support = _KERNELS[kernel]
    scale = n_in / n_out
    filterscale = max(scale, 1.0)
    support *= filterscale
    weights = np.zeros((n_out, n_in), np.float64)
    for i in range(n_out):
        centre = (i + 0.5) * scale
        lo = max(int(centre - support + 0.5), 0)
        hi = min(int(centre + support + 0.5), n_in)
        j = np.arange(lo, hi)
        w = fn((j - centre + 0.5) / filterscale)
        total = w.sum()
        weights[i, lo:hi] = w / total if total != 0 else 0.0
    weights.setflags(write=False)
    return weights


def resize_rgb(rgb: np.ndarray, height: int, width: int, kernel: str = "bilinear") -> np.ndarray:
    """(H, W, 3) uint8 -> (height, width, 3) float32 in [0, 255], horizontal pass first and
    rounded to 8 bits between the passes as PIL does."""
    h, w = rgb.shape[:2]
    img = rgb.astype(np.float32)
    if w != width:
        wx = _matrix32(w, width, kernel)
        # one 2-D product (a batched matmul over rows is ten times slower)
        rows = np.ascontiguousarray(img.transpose(0, 2, 1)).reshape(h * 3, w)
        img = (rows @ wx.T).reshape(h, 3, width).transpose(0, 2, 1)
        img = np.clip(np.rint(img), 0, 255)
    if h != height:
        wy = _matrix32(h, height, kernel)
        img = (wy @ np.ascontiguousarray(img).reshape(h, -1)).reshape(height, width, 3)
        img = np.clip(np.rint(img), 0, 255)
    return np.ascontiguousarray(img, dtype=np.float32)


@lru_cache(maxsize=64)
def _matrix32(n_in: int, n_out: int, kernel: str) -> np.ndarray:
    return np.ascontiguousarray(resample_matrix(n_in, n_out, kernel), dtype=np.float32)


def shorter_side_size(h: int, w: int, size: int) -> tuple[int, int]:
    """torchvision's ``Resize(size)``: the shorter side to ``size``, the longer in proportion
    (truncated)."""
    if h <= w:
        return size, int(size * w / h)
    return int(size * h / w), size


def image_input(rgb: np.ndarray, spec: ImageInputSpec) -> np.ndarray:
    """A frame's RGB as the graph reads it: (1, 3, height, width) float32 in [0, 1]."""
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"rgb must be (H, W, 3), got {rgb.shape}")
    if rgb.dtype != np.uint8:
        rgb = np.clip(rgb, 0, 255).astype(np.uint8)
    if spec.resize == "stretch":
        img = resize_rgb(rgb, spec.height, spec.width, spec.kernel)
    else:
        if spec.height != spec.width:
            raise ValueError("shorter_side_crop needs a square input")
        rh, rw = shorter_side_size(rgb.shape[0], rgb.shape[1], spec.height)
        img = resize_rgb(rgb, rh, rw, spec.kernel)
        # torchvision's CenterCrop offsets
        top = int(round((rh - spec.height) / 2.0))
        left = int(round((rw - spec.width) / 2.0))
        img = img[top : top + spec.height, left : left + spec.width]
    return np.ascontiguousarray(img.transpose(2, 0, 1)[None] / np.float32(255.0))


def softmax(x: np.ndarray) -> np.ndarray:
    z = x.astype(np.float64) - np.max(x)
    e = np.exp(z)
    return e / e.sum()


def top_rooms(probabilities: np.ndarray, k: int = TOP_K) -> list[tuple[int, float]]:
    """The ``k`` most likely rooms with their probabilities (ties: the lower index first)."""
    order = np.argsort(-probabilities, kind="stable")[:k]
    return [(int(i), float(probabilities[i])) for i in order]


# ---- the model --------------------------------------------------------------------------------


@dataclass(frozen=True)
class ImageInputSpec:
    name: str
    height: int
    width: int
    resize: str
    kernel: str


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


class OnnxRoomModel:
    """A loaded room network (build it with :meth:`load`): frame RGB -> 19 probabilities."""

    def __init__(
        self,
        path: Path,
        session: Any,
        card: dict[str, Any],
        spec: ImageInputSpec,
        text: tuple[np.ndarray, float] | None,
        similarity: str,
    ) -> None:
        self.path = path
        self.session = session
        self.card = card
        self.kind: str = card["kind"]
        self.spec = spec
        self.output: str = card["output"]
        self.similarity = similarity
        self.providers: tuple[str, ...] = tuple(session.get_providers())
        self._text = text

    @classmethod
    def load(
        cls,
        path: str | Path,
        kind: str,
        device: str = "cpu",
        threads: int = 1,
        similarity: str = "clip",
    ) -> OnnxRoomModel:
        """Open a room model of ``kind``; one :class:`ModelLoadError` naming the file and the
        problem for anything that makes it unusable (a model of the other kind included)."""
        path = Path(path)
        what = f"{kind} room model"

        def fail(problem: str) -> ModelLoadError:
            return ModelLoadError(f"{what} {path}: {problem}")

        if kind not in KINDS:
            raise fail(f"kind must be one of {KINDS}")
        if similarity not in SIMILARITIES:
            raise fail(f"similarity {similarity!r} is not one of {SIMILARITIES}")
        session, card = open_session(path, device, threads, what=what)
        if card.get("format") != CARD_FORMAT:
            raise fail(f"the model card's format is {card.get('format')!r}, not {CARD_FORMAT!r}")
        if card.get("kind") != kind:
            raise fail(f"it is a {card.get('kind')!r} room model, not a {kind!r} one")
        rooms = card.get("rooms")
        if not isinstance(rooms, list) or tuple(rooms) != GIBSON_ROOMS:
            raise fail(f"model card rooms {rooms!r} differ from GIBSON_ROOMS {list(GIBSON_ROOMS)}")
        spec = cls._input_spec(card, fail)
        output = card.get("output")
        if output != OUTPUT_OF_KIND[kind]:
            raise fail(f"model card output {output!r}, expected {OUTPUT_OF_KIND[kind]!r}")
        inputs = {i.name: i for i in session.get_inputs()}
        if set(inputs) != {spec.name}:
            raise fail(f"the graph reads {sorted(inputs)}, the card says [{spec.name!r}]")
        dims = tuple(inputs[spec.name].shape)
        want = (3, spec.height, spec.width)
        if len(dims) != 4 or any(
            isinstance(g, int) and g != w for g, w in zip(dims[1:], want, strict=False)
        ):
            raise fail(
                f"input {spec.name!r} has shape {dims}, expected (N, {', '.join(map(str, want))})"
            )
        outputs = {o.name: o for o in session.get_outputs()}
        if output not in outputs:
            raise fail(f"the graph has no output {output!r} (it has {sorted(outputs)})")
        text = cls._text_features(path, card, fail) if kind == "clip" else None
        return cls(path, session, card, spec, text, similarity)

    @staticmethod
    def _input_spec(card: dict[str, Any], fail: Any) -> ImageInputSpec:
        spec = card.get("input")
        if not isinstance(spec, dict):
            raise fail("model card input must be an object")
        try:
            out = ImageInputSpec(
                str(spec["name"]),
                int(spec["height"]),
                int(spec["width"]),
                str(spec["resize"]),
                str(spec["kernel"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise fail(f"model card input is incomplete ({exc})") from None
        if out.height < 8 or out.width < 8:
            raise fail(f"input size {out.height}x{out.width} is too small")
        if out.resize not in RESIZES:
            raise fail(f"input resize {out.resize!r} is not one of {RESIZES}")
        if out.kernel not in KERNELS:
            raise fail(f"input kernel {out.kernel!r} is not one of {KERNELS}")
        if out.resize == "shorter_side_crop" and out.height != out.width:
            raise fail("shorter_side_crop needs a square input")
        return out

    @staticmethod
    def _text_features(path: Path, card: dict[str, Any], fail: Any) -> tuple[np.ndarray, float]:
        name = card.get("text_features")
        if not isinstance(name, str) or not name or Path(name).name != name:
            raise fail("model card text_features must name a file beside the model")
        file = path.parent / name
        if not file.is_file():
            raise fail(f"its text features {file} are missing")
        digest = _file_sha256(file)
        if digest != card.get("text_features_sha256"):
            raise fail(
                f"{file} has sha256 {digest}, the card says {card.get('text_features_sha256')}"
            )
        try:
            with np.load(file, allow_pickle=False) as data:
                features = np.asarray(data["features"], np.float32)
                scale = float(data["logit_scale"])
        except Exception as exc:
            raise fail(
                f"text features {file} are unreadable ({type(exc).__name__}: {exc})"
            ) from None
        if features.ndim != 2 or features.shape[0] != len(GIBSON_ROOMS):
            raise fail(f"text features have shape {features.shape}, expected (19, D)")
        if not np.all(np.isfinite(features)) or not np.isfinite(scale) or scale <= 0:
            raise fail("text features or logit_scale are not finite and positive")
        return features, scale

    # ---- running ------------------------------------------------------------------------------
    def raw_output(self, rgb: np.ndarray) -> np.ndarray:
        """The graph's output for one frame, batch axis removed."""
        x = image_input(rgb, self.spec)
        try:
            (value,) = self.session.run([self.output], {self.spec.name: x})
        except Exception as exc:
            raise ModelRunError(f"{self.path}: run failed ({type(exc).__name__}: {exc})") from exc
        value = np.asarray(value, np.float32)
        if value.ndim != 2 or value.shape[0] != 1:
            raise ModelRunError(f"{self.path}: output {self.output!r} has shape {value.shape}")
        return value[0]

    def similarities(self, image_features: np.ndarray) -> np.ndarray:
        """CLIP: the 19 similarities of ``image_features`` with the prompts' features."""
        assert self._text is not None
        text, scale = self._text
        if image_features.shape != text.shape[1:]:
            raise ModelRunError(
                f"{self.path}: image features {image_features.shape}, text {text.shape}"
            )
        if self.similarity == "dot":
            return text.astype(np.float64) @ image_features.astype(np.float64)
        img = image_features.astype(np.float64)
        img = img / max(np.linalg.norm(img), 1e-12)
        txt = text.astype(np.float64)
        txt = txt / np.maximum(np.linalg.norm(txt, axis=1, keepdims=True), 1e-12)
        return scale * (txt @ img)

    def probabilities(self, rgb: np.ndarray) -> np.ndarray:
        """(19,) probabilities of the rooms for one (H, W, 3) uint8 frame."""
        out = self.raw_output(rgb)
        if self.kind == "clip":
            return softmax(self.similarities(out))
        if out.shape != (len(GIBSON_ROOMS),):
            raise ModelRunError(f"{self.path}: logits have shape {out.shape}, expected (19,)")
        return softmax(out)

    def __repr__(self) -> str:
        return f"OnnxRoomModel({str(self.path)!r}, kind={self.kind!r}, providers={self.providers})"


class OnnxRoomClassifier:
    """The ``trained`` and ``clip`` rooms backends: the top 3 rooms of each frame's RGB.
    Deterministic, so ``reset`` has nothing to restart."""

    def __init__(self, model: OnnxRoomModel, top_k: int = TOP_K) -> None:
        self.model = model
        self.top_k = top_k

    def reset(self, episode_seed: int = 0) -> None:
        pass

    def classify(self, frame: Any) -> m.RoomBelief:
        if frame.rgb is None:  # a frame without colour cannot be classified: "unknown room"
            pairs: list[tuple[int, float]] = []
        else:
            pairs = top_rooms(self.model.probabilities(frame.rgb), self.top_k)
        return belief_message(
            pairs, seq=frame.seq, stamp_ns=frame.stamp_ns, backend=self.model.kind
        )


def shipped_trained_model() -> Path:
    from lrognav import models_dir

    return models_dir() / SHIPPED_TRAINED


def build_trained(settings: Any) -> OnnxRoomClassifier:
    path = Path(settings.model_path) if settings.model_path else shipped_trained_model()
    model = OnnxRoomModel.load(path, "trained", settings.device, settings.threads)
    return OnnxRoomClassifier(model)


def build_clip(settings: Any) -> OnnxRoomClassifier:
    if not settings.model_path:
        raise ModelLoadError(
            "clip room model: no model_path given (export one from an open_clip checkpoint "
            "with `lrognav export-clip-rooms CHECKPOINT --out DIR/clip.onnx`)"
        )
    model = OnnxRoomModel.load(
        settings.model_path,
        "clip",
        settings.device,
        settings.threads,
        settings.similarity,
    )
    return OnnxRoomClassifier(model)
