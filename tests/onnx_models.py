"""Real ONNX goal-predictor files for the tests, built with onnx.helper.

Each output is a fixed potential (an initializer the test chooses, so the argmax is known) plus
``0 * ReduceMean(map)``: the graph reads its map input, and onnxruntime runs a real session.
Extra declared inputs (room tokens, the target index) are fed but unused.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from lrognav.categories import GIBSON_OBJECTS, GIBSON_ROOMS, OBJECT_MAP_CHANNELS
from lrognav.inference.inputs import HEAD_CHANNELS, InputSpec
from lrognav.inference.onnx_model import MODEL_CARD_KEY

SPEC = InputSpec(input_size_cells=24, crop_size_cells=240, resolution_m=0.05, top_k_rooms=3)
HEADS = {"poni": ("object", "area"), "lrognav": ("object", "area", "o2r")}
_INPUT_TYPES = {
    "map": (TensorProto.FLOAT, ["N", 17, "S", "S"]),
    "room_index": (TensorProto.INT64, ["N", 3]),
    "room_weight": (TensorProto.FLOAT, ["N", 3]),
    "llm_room_index": (TensorProto.INT64, ["N", 3]),
    "llm_room_weight": (TensorProto.FLOAT, ["N", 3]),
    "target_index": (TensorProto.INT64, ["N"]),
    "distance": (TensorProto.FLOAT, ["N", 15]),
    "direction": (TensorProto.FLOAT, ["N", 15, 2]),
    "room_map": (TensorProto.FLOAT, ["N", 19, "S", "S"]),
}


def card(method: str, outputs: list[str], spec: InputSpec = SPEC, **over: object) -> dict:
    c = {
        "method": method,
        "config": {"arch": "test-constant"},
        "input_spec": spec.to_dict(),
        "objects": list(GIBSON_OBJECTS),
        "rooms": list(GIBSON_ROOMS),
        "channel_names": list(OBJECT_MAP_CHANNELS),
        "outputs": outputs,
        "dataset_config_hash": "test",
        "training_commit": "test",
        "o2r_negative": True,
    }
    c.update(over)
    return c


def blank(head: str, spec: InputSpec = SPEC, value: float = 0.0) -> np.ndarray:
    s = spec.input_size_cells
    return np.full((HEAD_CHANNELS[head], s, s), value, np.float32)


def write_model(
    path: Path,
    method: str = "lrognav",
    values: dict[str, np.ndarray] | None = None,
    *,
    spec: InputSpec = SPEC,
    inputs: tuple[str, ...] = ("map", "room_index", "room_weight", "target_index"),
    model_card: dict | None | str = None,
    no_card: bool = False,
    map_rank: int = 4,
    room_sensitive: bool = False,
) -> Path:
    """An ONNX file whose outputs are ``values`` (name -> (C, S, S) without the batch axis;
    heads not given are zero, o2r at -1) with its card in the metadata (``model_card``: that
    card instead, a str stored as it is; ``no_card``: none). ``room_sensitive``: the o2r head
    is instead ``cos(r * ramp)`` with ``r = sum(room_index * room_weight)``, so its argmax moves
    with the room belief the model is fed (an empty belief: a flat plane)."""
    values = dict(values or {})
    for head in HEADS[method]:
        if head not in values:
            values[head] = blank(head, spec, -1.0 if head == "o2r" else 0.0)
    outputs = list(values)
    graph_inputs = []
    for name in inputs:
        elem, dims = _INPUT_TYPES[name]
        if name == "map" and map_rank != 4:
            dims = dims[:map_rank]
        graph_inputs.append(helper.make_tensor_value_info(name, elem, dims))
    s = spec.input_size_cells
    nodes = [
        helper.make_node("ReduceMean", ["map"], ["map_mean"], keepdims=1),
        helper.make_node("Mul", ["map_mean", "zero"], ["nothing"]),
    ]
    inits = [numpy_helper.from_array(np.zeros((1,) * map_rank, np.float32), "zero")]
    if room_sensitive:
        if not {"room_index", "room_weight"} <= set(inputs) or "o2r" not in values:
            raise ValueError("a room-sensitive model needs room inputs and an o2r head")
        c = np.asarray(values["o2r"]).shape[0]
        ramp = (1.0 + 0.37 * np.arange(c * s * s, dtype=np.float32)).reshape(1, c, s, s)
        inits.append(numpy_helper.from_array(ramp, "ramp"))
        nodes += [
            helper.make_node("Cast", ["room_index"], ["room_float"], to=TensorProto.FLOAT),
            helper.make_node("Mul", ["room_float", "room_weight"], ["room_terms"]),
            helper.make_node("ReduceSum", ["room_terms"], ["room_r"], keepdims=1),
            helper.make_node("Mul", ["room_r", "ramp"], ["room_phase"]),
            helper.make_node("Cos", ["room_phase"], ["room_wave"]),
        ]
    graph_outputs = []
    for name, value in values.items():
        value = np.asarray(value, np.float32)[None]
        base = f"{name}_value"
        if room_sensitive and name == "o2r":
            base = "room_wave"
        else:
            inits.append(numpy_helper.from_array(value, base))
        nodes.append(helper.make_node("Add", [base, "nothing"], [name]))
        graph_outputs.append(
            helper.make_tensor_value_info(name, TensorProto.FLOAT, [1, value.shape[1], s, s])
        )
    graph = helper.make_graph(nodes, "constant_potentials", graph_inputs, graph_outputs, inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    if model_card is None:
        model_card = card(method, outputs, spec)
    if not no_card:
        text = model_card if isinstance(model_card, str) else json.dumps(model_card)
        helper.set_model_props(model, {MODEL_CARD_KEY: text})
    onnx.checker.check_model(model)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, str(path))
    return path


def peak(head: str, block: tuple[int, int], value: float, channel: int | None = None) -> np.ndarray:
    """A head's planes: 0 (o2r: -1) everywhere, ``value`` at ``block`` of ``channel`` (all
    channels when None)."""
    planes = blank(head, SPEC, -1.0 if head == "o2r" else 0.0)
    planes[slice(None) if channel is None else channel, block[0], block[1]] = value
    return planes
