"""The ``rednet`` segmenter backend: an exported RedNet in onnxruntime (no torch).

Consumes a :class:`~lrognav.stages.Frame` (``rgb`` (H, W, 3) uint8, ``depth_m`` (H, W) metres,
0 = no reading) and an ONNX file written by :func:`lrognav.training.export.export_rednet`; produces
labels (H, W) uint8 in the :mod:`lrognav.categories` convention at the frame's size.

Steps: resize the frame to the model's input (the card's ``input_width`` x ``input_height``;
area-averaged RGB, nearest depth so that no depth is invented across an edge), run the graph
(normalisation is inside it), softmax only when ``min_score`` asks for it, argmax, the card's
channel -> label table (a published model's MP3D classes map to ours there), nearest resize
back to the frame. The session comes from :func:`lrognav.inference.onnx_model.open_session`, the one
onnxruntime loader, so a missing or wrong file is one :class:`ModelLoadError` at start-up.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from lrognav.categories import GIBSON_OBJECTS, LABEL_OFFSET
from lrognav.inference.onnx_model import ModelLoadError, ModelRunError, open_session
from lrognav.stages import Frame, RednetSegmenterSettings

SHIPPED_MODEL = "rednet-small.onnx"
N_LABELS = LABEL_OFFSET + len(GIBSON_OBJECTS)
INPUTS = ("rgb", "depth_m")
OUTPUT = "logits"
WHAT = "segmenter model"


def _fail(path: Path, problem: str) -> ModelLoadError:
    return ModelLoadError(f"{WHAT} {path}: {problem}")


def resize_frame(
    rgb: np.ndarray, depth_m: np.ndarray, width: int, height: int
) -> tuple[np.ndarray, np.ndarray]:
    """A frame at a network's input size: RGB area-averaged, depth nearest (a depth averaged
    across an edge is a surface that is not there). The trainer resizes its frames with this
    too, so the network sees at run time exactly what it saw in training."""
    if rgb.shape[:2] == (height, width):
        return rgb, depth_m
    import cv2

    size = (width, height)
    return (
        cv2.resize(rgb, size, interpolation=cv2.INTER_AREA),
        cv2.resize(depth_m, size, interpolation=cv2.INTER_NEAREST),
    )


def resize_labels(labels: np.ndarray, width: int, height: int) -> np.ndarray:
    """Labels (H, W) uint8 at another size, nearest (labels are not averaged)."""
    if labels.shape == (height, width):
        return labels
    import cv2

    return cv2.resize(labels, (width, height), interpolation=cv2.INTER_NEAREST)


def default_model_path() -> Path:
    from lrognav import models_dir

    return models_dir() / SHIPPED_MODEL


class OnnxSegmenter:
    """A loaded segmenter network; build it with :meth:`load`."""

    def __init__(self, path: Path, session: Any, card: dict[str, Any], min_score: float) -> None:
        self.path = path
        self.session = session
        self.card = card
        self.min_score = float(min_score)
        self.width = int(card["input_width"])
        self.height = int(card["input_height"])
        self.labels = np.asarray(card["labels"], np.uint8)
        self.providers: tuple[str, ...] = tuple(session.get_providers())

    @classmethod
    def load(
        cls,
        path: str | Path,
        device: str = "cpu",
        threads: int = 1,
        min_score: float = 0.0,
    ) -> OnnxSegmenter:
        """Open ``path``; :class:`ModelLoadError` for anything that makes it unusable."""
        path = Path(path)
        session, card = open_session(path, device, threads, what=WHAT)
        cls._check(path, session, card)
        return cls(path, session, card, min_score)

    @staticmethod
    def _check(path: Path, session: Any, card: dict[str, Any]) -> None:
        if card.get("task") != "segmentation":
            raise _fail(path, f"its model card is for task {card.get('task')!r}, not segmentation")
        for key in ("input_width", "input_height"):
            if not isinstance(card.get(key), int) or card[key] < 1:
                raise _fail(path, f"model card {key} must be a positive integer")
        labels = card.get("labels")
        if (
            not isinstance(labels, list)
            or not labels
            or not all(isinstance(v, int) and 0 <= v < N_LABELS for v in labels)
        ):
            raise _fail(path, f"model card labels must be a list of labels in [0, {N_LABELS})")
        inputs = {i.name: i for i in session.get_inputs()}
        if set(inputs) != set(INPUTS):
            raise _fail(path, f"the graph reads {sorted(inputs)}, expected {list(INPUTS)}")
        want = {"rgb": 3, "depth_m": 1}
        for name, channels in want.items():
            shape = tuple(inputs[name].shape)
            static = (channels, card["input_height"], card["input_width"])
            if len(shape) != 4 or any(
                isinstance(g, int) and g != w for g, w in zip(shape[1:], static, strict=True)
            ):
                raise _fail(path, f"input {name!r} has shape {shape}, expected (N, *{static})")
        outputs = {o.name: o for o in session.get_outputs()}
        if OUTPUT not in outputs:
            raise _fail(path, f"the graph has no {OUTPUT!r} output (has {sorted(outputs)})")
        out_shape = tuple(outputs[OUTPUT].shape)
        if len(out_shape) != 4 or (isinstance(out_shape[1], int) and out_shape[1] != len(labels)):
            raise _fail(
                path, f"output logits {out_shape} do not have the card's {len(labels)} channels"
            )

    def reset(self, episode_seed: int = 0) -> None:
        """Nothing to reset: the network has no state between frames."""

    def logits(self, rgb: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
        """(C, h, w) float32 logits at the model's input size for one frame (any size)."""
        rgb, depth_m = resize_frame(rgb, depth_m, self.width, self.height)
        feed = {
            "rgb": np.ascontiguousarray(rgb.transpose(2, 0, 1)[None], dtype=np.float32),
            "depth_m": np.ascontiguousarray(depth_m[None, None], dtype=np.float32),
        }
        try:
            (out,) = self.session.run([OUTPUT], feed)
        except Exception as exc:
            raise ModelRunError(f"{self.path}: run failed ({type(exc).__name__}: {exc})") from exc
        out = np.asarray(out)
        if out.shape != (1, len(self.labels), self.height, self.width):
            raise ModelRunError(f"{self.path}: logits have shape {out.shape}")
        return out[0]

    def segment(self, frame: Frame) -> np.ndarray:
        rgb, depth = frame.rgb, frame.depth_m
        if rgb is None or depth is None:
            raise ValueError(f"frame {frame.seq}: the rednet segmenter reads rgb and depth_m")
        if rgb.ndim != 3 or rgb.shape[2] != 3 or depth.shape != rgb.shape[:2]:
            raise ValueError(
                f"frame {frame.seq}: rgb {rgb.shape} and depth {depth.shape} must be (H, W, 3) "
                "and (H, W)"
            )
        scores = self.logits(rgb, depth)
        channel = scores.argmax(axis=0)
        labels = self.labels[channel]
        if self.min_score > 0.0:
            # top softmax probability = 1 / sum(exp(z - z_max))
            top = 1.0 / np.exp(scores - scores.max(axis=0, keepdims=True)).sum(axis=0)
            labels[top < self.min_score] = 0
        return resize_labels(labels, rgb.shape[1], rgb.shape[0])

    def __repr__(self) -> str:
        return (
            f"OnnxSegmenter({str(self.path)!r}, {self.width}x{self.height}, "
            f"{len(self.labels)} channels, providers={self.providers})"
        )


def build_segmenter(settings: RednetSegmenterSettings) -> OnnxSegmenter:
    """The :data:`lrognav.stages.BACKENDS` factory of ``rednet``."""
    path = Path(settings.model_path) if settings.model_path else default_model_path()
    if not settings.model_path and not path.is_file():
        raise _fail(
            path,
            "no such file (the shipped rednet-small.onnx is missing from this install: "
            "reinstall lrognav, or train one with `lrognav train-segmenter` and give its .onnx "
            "as model_path)",
        )
    return OnnxSegmenter.load(path, settings.device, settings.threads, settings.min_score)
