"""Exported networks in onnxruntime: the one place that imports onnxruntime (lazily, so importing
this module needs neither onnxruntime nor onnx). :func:`open_session` opens any of them (goal
predictor, segmenters) with its model card; the rest of this module is the goal predictor's.

Consumes an ONNX file whose ``metadata_props`` hold the model card under
:data:`MODEL_CARD_KEY` and :class:`~lrognav.inference.inputs.ModelInputs`; produces the
network's potential maps as numpy arrays without the batch dimension.

The model card is a JSON object with (at least) these keys:

- ``method``: ``"poni"`` (object + area heads) or ``"lrognav"`` (object + area + o2r);
- ``config``: the model's training config (a dict, kept for provenance);
- ``input_spec``: :meth:`InputSpec.to_dict` of the inputs it was trained on;
- ``objects`` / ``rooms``: the vocabularies, which must be ``GIBSON_OBJECTS`` / ``GIBSON_ROOMS``;
- ``channel_names``: the input map's channels, which must be ``OBJECT_MAP_CHANNELS``;
- ``outputs``: the output names, which must be the graph's outputs;
- ``dataset_config_hash``, ``training_commit``: provenance strings;
- ``o2r_negative``: True when the ``o2r`` head is in [-1, 1] (tanh of LLM scores P_pos - P_neg),
  False when it is already in [0, 1];
- optional ``o2r_score``: the (15, 19) O2R score matrix its ``llm_room_*`` tokens were built from
  (the authors' Gibson matrix when absent).

Graph contract. Inputs are a subset of :data:`~lrognav.inference.inputs.INPUT_NAMES` with a
leading batch axis (``map`` ``(N, 17, S, S)`` float32, ``room_index`` ``(N, 3)`` int64, ...,
``room_map`` ``(N, 19, S, S)`` float32 for networks that read it);
the session is fed only the inputs it declares. Outputs (batch axis first):

- ``object`` ``(N, 15, S, S)`` in [0, 1], one plane per goal category;
- ``area`` ``(N, 1, S, S)`` in [0, 1];
- ``o2r`` ``(N, 15, S, S)`` (lrognav only), in [-1, 1] or [0, 1] as the card says;
- optional ``object_log_sigma`` / ``area_log_sigma`` / ``o2r_log_sigma``: per-pixel log
  uncertainties of the heads (the paper's uncertainty branch), as :mod:`lrognav.models` exports
  them: twice the head's channels (the photometric term's, then the SSIM term's), or the head's
  channel count, or one channel shared by all.

Every failure to load is one :class:`ModelLoadError` naming the file and the problem.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lrognav.categories import GIBSON_OBJECTS, GIBSON_ROOMS, OBJECT_MAP_CHANNELS
from lrognav.errors import LrognavError
from lrognav.inference.inputs import (
    HEAD_CHANNELS,
    INPUT_NAMES,
    N_MAP_CHANNELS,
    N_ROOMS,
    InputSpec,
)

log = logging.getLogger(__name__)

MODEL_CARD_KEY = "lrognav.model_card"
HEADS_OF_METHOD: dict[str, tuple[str, ...]] = {
    "poni": ("object", "area"),
    "lrognav": ("object", "area", "o2r"),
}
METHODS: tuple[str, ...] = tuple(HEADS_OF_METHOD)
LOG_SIGMA_SUFFIX = "_log_sigma"
CARD_KEYS: tuple[str, ...] = (
    "method",
    "config",
    "input_spec",
    "objects",
    "rooms",
    "channel_names",
    "outputs",
    "dataset_config_hash",
    "training_commit",
    "o2r_negative",
)
# Rank of each input with its batch axis, and its element type.
INPUT_RANKS: dict[str, int] = {
    "map": 4,
    "room_index": 2,
    "room_weight": 2,
    "llm_room_index": 2,
    "llm_room_weight": 2,
    "target_index": 1,
    "distance": 2,
    "direction": 3,
    "room_map": 4,
}
_INT_INPUTS = frozenset({"room_index", "llm_room_index", "target_index"})
DEVICES: tuple[str, ...] = ("cpu", "cuda")


class ModelLoadError(LrognavError, RuntimeError):
    """A goal-predictor model that cannot be used; the message names the file and why."""


class ModelRunError(LrognavError, RuntimeError):
    """A run of a loaded model that failed or returned outputs of the wrong shape."""


@dataclass(frozen=True)
class _Port:
    name: str
    rank: int
    dims: tuple[Any, ...]  # ints where static, names or None where dynamic
    elem: str


def _fail(path: Path, problem: str, what: str = "goal-predictor model") -> ModelLoadError:
    return ModelLoadError(f"{what} {path}: {problem}")


def _check_card(path: Path, card: Any) -> dict[str, Any]:
    if not isinstance(card, dict):
        raise _fail(path, f"the model card must be a JSON object, got {type(card).__name__}")
    missing = [k for k in CARD_KEYS if k not in card]
    if missing:
        raise _fail(path, f"the model card lacks {', '.join(missing)}")
    if card["method"] not in METHODS:
        raise _fail(path, f"model card method {card['method']!r} is not one of {METHODS}")
    if not isinstance(card["config"], dict):
        raise _fail(path, "model card config must be an object")
    for key, want in (
        ("objects", GIBSON_OBJECTS),
        ("rooms", GIBSON_ROOMS),
        ("channel_names", OBJECT_MAP_CHANNELS),
    ):
        got = card[key]
        if not isinstance(got, list | tuple) or tuple(got) != tuple(want):
            raise _fail(
                path,
                f"model card {key} {got!r} differ from the runtime vocabulary {list(want)} "
                "(a model trained on other categories cannot be read here)",
            )
    if not isinstance(card["o2r_negative"], bool):
        raise _fail(path, "model card o2r_negative must be true or false")
    outputs = card["outputs"]
    if not isinstance(outputs, list | tuple) or not all(isinstance(o, str) for o in outputs):
        raise _fail(path, "model card outputs must be a list of names")
    if not isinstance(card["input_spec"], dict):
        raise _fail(path, "model card input_spec must be an object")
    try:
        InputSpec.from_dict(card["input_spec"])
    except (TypeError, ValueError) as exc:
        raise _fail(path, f"model card input_spec is invalid: {exc}") from None
    if "o2r_score" in card:
        score = np.asarray(card["o2r_score"], dtype=np.float64)
        if score.shape != (len(GIBSON_OBJECTS), len(GIBSON_ROOMS)):
            raise _fail(path, f"model card o2r_score has shape {score.shape}, expected (15, 19)")
    return card


def _check_onnx(path: Path, what: str) -> None:
    """A clearer "not an ONNX model" than onnxruntime's, when the onnx package is installed."""
    try:
        import onnx
    except ImportError:
        return
    try:
        onnx.load(str(path), load_external_data=False)
    except Exception as exc:
        raise _fail(path, f"not an ONNX model ({type(exc).__name__}: {exc})", what) from None


def open_session(
    path: str | Path, device: str = "cpu", threads: int = 2, *, what: str = "model"
) -> tuple[Any, dict[str, Any]]:
    """An onnxruntime session on ``path`` ("cpu", or "cuda" with CPU fallback, ``threads``
    intra-op threads) and the JSON model card of its metadata (:data:`MODEL_CARD_KEY`).

    The one session loader of every exported network (goal predictor, segmenters): each failure
    is one :class:`ModelLoadError` that starts with ``what`` and the path. Checking the card's
    content and the graph's ports is the caller's.

    A process keeps the sessions it opened (:data:`_SESSIONS`, keyed by the file's path, size
    and modification time, the device and the threads): an eval worker builds a new agent every
    episode, and opening the goal predictor each time was 7.6 % of the workers' time in a
    profile of 10 LROGNav episodes (``benchmarks/eval_throughput.py``). A session is stateless
    between runs, so sharing it changes no output; a file rewritten in place has a new key and is
    opened afresh. Each caller gets its own copy of the card."""
    path = Path(path)
    if device not in DEVICES:
        raise _fail(path, f"device {device!r} is not one of {DEVICES}", what)
    if threads < 1:
        raise _fail(path, f"threads must be >= 1, got {threads}", what)
    if not path.exists():
        raise _fail(path, "no such file", what)
    if not path.is_file():
        raise _fail(path, "not a file", what)
    stat = path.stat()
    key = (str(path.resolve()), stat.st_size, stat.st_mtime_ns, device, threads)
    cached = _SESSIONS.get(key)
    if cached is None:
        cached = _open_session(path, device, threads, what)
        if len(_SESSIONS) >= _MAX_SESSIONS:
            _SESSIONS.pop(next(iter(_SESSIONS)))  # the oldest
        _SESSIONS[key] = cached
    session, card_text = cached
    return session, json.loads(card_text)


# Sessions this process opened: key -> (session, the model card's JSON text). A handful is all a
# process uses (goal predictor, segmenter, rooms model); the bound keeps a long-lived process that
# loads many files (tests, sweeps) from holding them all.
_SESSIONS: dict[tuple, tuple[Any, str]] = {}
_MAX_SESSIONS = 8


def _open_session(path: Path, device: str, threads: int, what: str) -> tuple[Any, str]:
    try:
        import onnxruntime as ort
    except ImportError as exc:
        raise _fail(path, f"onnxruntime is not installed ({exc})", what) from None
    _check_onnx(path, what)
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.log_severity_level = 3
    providers = ["CPUExecutionProvider"]
    if device == "cuda":
        if "CUDAExecutionProvider" in ort.get_available_providers():
            providers = ["CUDAExecutionProvider", "CPUExecutionProvider"]
        else:
            log.warning("%s: CUDAExecutionProvider is not available; running on CPU", path)
    try:
        session = ort.InferenceSession(str(path), sess_options=options, providers=providers)
    except Exception as exc:
        raise _fail(
            path, f"not a loadable ONNX model ({type(exc).__name__}: {exc})", what
        ) from None
    meta = session.get_modelmeta().custom_metadata_map
    if MODEL_CARD_KEY not in meta:
        raise _fail(path, f"no model card (metadata_props key {MODEL_CARD_KEY!r})", what)
    try:
        card = json.loads(meta[MODEL_CARD_KEY])
    except json.JSONDecodeError as exc:
        raise _fail(path, f"the model card is not JSON ({exc})", what) from None
    if not isinstance(card, dict):
        raise _fail(path, f"the model card must be a JSON object, got {type(card).__name__}", what)
    return session, meta[MODEL_CARD_KEY]


class OnnxPotentialModel:
    """A loaded goal-predictor network (build it with :meth:`load`)."""

    def __init__(self, path: Path, session: Any, card: dict[str, Any]) -> None:
        self.path = path
        self.session = session
        self.card = card
        self.spec = InputSpec.from_dict(card["input_spec"])
        self.method: str = card["method"]
        self.outputs: tuple[str, ...] = tuple(card["outputs"])
        self.o2r_negative: bool = card["o2r_negative"]
        self.input_names: tuple[str, ...] = tuple(i.name for i in session.get_inputs())
        self.providers: tuple[str, ...] = tuple(session.get_providers())
        self._expected = self._output_shapes()

    # ---- loading ------------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path, device: str = "cpu", threads: int = 2) -> OnnxPotentialModel:
        """Open ``path`` on ``device`` ("cpu", or "cuda" with CPU fallback) with ``threads``
        intra-op threads; :class:`ModelLoadError` for anything that makes it unusable."""
        path = Path(path)
        session, card = open_session(path, device, threads, what="goal-predictor model")
        card = _check_card(path, card)
        cls._check_graph(path, session, card)
        return cls(path, session, card)

    @staticmethod
    def _ports(items: list[Any]) -> dict[str, _Port]:
        return {i.name: _Port(i.name, len(i.shape), tuple(i.shape), str(i.type)) for i in items}

    @classmethod
    def _check_graph(cls, path: Path, session: Any, card: dict[str, Any]) -> None:
        spec = InputSpec.from_dict(card["input_spec"])
        inputs = cls._ports(session.get_inputs())
        unknown = sorted(set(inputs) - set(INPUT_NAMES))
        if unknown:
            raise _fail(path, f"inputs {unknown} are not model inputs (known: {list(INPUT_NAMES)})")
        if "map" not in inputs:
            raise _fail(path, "the graph does not read the 'map' input")
        for port in inputs.values():
            want = INPUT_RANKS[port.name]
            if port.rank != want:
                raise _fail(
                    path, f"input {port.name!r} has rank {port.rank}, expected {want} (batch first)"
                )
            wants_int = port.name in _INT_INPUTS
            if wants_int != ("int64" in port.elem):
                kind = "int64" if wants_int else "float"
                raise _fail(path, f"input {port.name!r} is {port.elem}, expected {kind}")
        side = spec.input_size_cells
        for name, channels in (("map", N_MAP_CHANNELS), ("room_map", N_ROOMS)):
            if name not in inputs:
                continue
            want_dims = (channels, side, side)
            for got, want in zip(inputs[name].dims[1:], want_dims, strict=True):
                if isinstance(got, int) and got != want:
                    raise _fail(
                        path, f"input {name!r} has shape {inputs[name].dims}, expected {want_dims}"
                    )
        outputs = cls._ports(session.get_outputs())
        if set(outputs) != set(card["outputs"]):
            raise _fail(
                path,
                f"the graph's outputs {sorted(outputs)} differ from the card's {card['outputs']}",
            )
        heads = HEADS_OF_METHOD[card["method"]]
        missing = [h for h in heads if h not in outputs]
        if missing:
            raise _fail(path, f"method {card['method']!r} needs outputs {missing}")
        for port in outputs.values():
            if port.rank != 4:
                raise _fail(path, f"output {port.name!r} has rank {port.rank}, expected 4")

    # ---- running ------------------------------------------------------------------------------
    def _output_shapes(self) -> dict[str, tuple[tuple[int, ...], ...]]:
        s = self.spec.input_size_cells
        shapes: dict[str, tuple[tuple[int, ...], ...]] = {}
        for name in self.outputs:
            head = name.removesuffix(LOG_SIGMA_SUFFIX)
            if head in HEAD_CHANNELS:
                channels = {HEAD_CHANNELS[head]}
                if name.endswith(LOG_SIGMA_SUFFIX):
                    channels |= {1, 2 * HEAD_CHANNELS[head]}
                shapes[name] = tuple((c, s, s) for c in sorted(channels))
        return shapes

    @property
    def log_sigma_outputs(self) -> tuple[str, ...]:
        return tuple(o for o in self.outputs if o.endswith(LOG_SIGMA_SUFFIX))

    def run(self, inputs: Any) -> dict[str, np.ndarray]:
        """The outputs for one example (:class:`ModelInputs`), batch axis removed, float32.
        :class:`ModelRunError` if onnxruntime fails or an output has the wrong shape."""
        feed = inputs.feed(self.input_names)
        for name in _INT_INPUTS & feed.keys():
            feed[name] = feed[name].astype(np.int64, copy=False)
        for name in feed.keys() - _INT_INPUTS:
            feed[name] = feed[name].astype(np.float32, copy=False)
        try:
            values = self.session.run(list(self.outputs), feed)
        except Exception as exc:
            raise ModelRunError(f"{self.path}: run failed ({type(exc).__name__}: {exc})") from exc
        out: dict[str, np.ndarray] = {}
        for name, value in zip(self.outputs, values, strict=True):
            value = np.asarray(value)
            if value.ndim != 4 or value.shape[0] != 1:
                raise ModelRunError(f"{self.path}: output {name!r} has shape {value.shape}")
            value = value[0].astype(np.float32, copy=False)
            allowed = self._expected.get(name)
            if allowed is not None and value.shape not in allowed:
                raise ModelRunError(
                    f"{self.path}: output {name!r} has shape {value.shape}, expected "
                    + " or ".join(str(a) for a in allowed)
                )
            out[name] = value
        return out

    def __repr__(self) -> str:
        return (
            f"OnnxPotentialModel({str(self.path)!r}, method={self.method!r}, "
            f"outputs={self.outputs}, providers={self.providers})"
        )


def model_card_json(card: dict[str, Any]) -> str:
    """The card as stored in the metadata (sorted keys: a stable file for the same card)."""
    return json.dumps(card, sort_keys=True)
