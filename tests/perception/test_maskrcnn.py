"""The ``maskrcnn`` segmenter's runtime through real onnxruntime sessions, without torch.

The graphs here are built with ``onnx.helper``: the exported Mask R-CNN's signature (``image``
in; ``boxes``, ``labels``, ``scores``, ``masks`` out) and its card, with fixed detections whose
boxes are fractions of the fed image's size (a ``Shape`` node), so that where the labels land
checks the resize to network size and the way back to the frame.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from lrognav import stages
from lrognav.categories import (
    COCO_CATEGORY_ID_TO_GIBSON,
    COCO_CATEGORY_IDS,
    COCO_TO_GIBSON,
    LABEL_NONE,
    LABEL_OFFSET,
    object_index,
)
from lrognav.inference.onnx_model import ModelLoadError
from lrognav.perception.maskrcnn import (
    CARD_FORMAT,
    CARD_KEY,
    MASK_SIZE_PX,
    MaskRcnnSegmenter,
    network_size,
    paste_mask,
)
from lrognav.stages import Frame, StageKind

ROOT = Path(__file__).resolve().parents[2]
CHAIR, BED, TV, PERSON = 62, 65, 72, 1  # COCO category ids (torchvision's labels)


def card(**overrides: object) -> dict:
    base = {
        "format": CARD_FORMAT,
        "num_classes": 91,
        "labels": "coco_category_id",
        "mask_size_px": MASK_SIZE_PX,
        "score_floor": 0.05,
    }
    return {**base, **overrides}


def write_graph(
    path: Path,
    fractions: list[list[float]],
    coco_ids: list[int],
    scores: list[float],
    masks: np.ndarray | None = None,
    model_card: dict | None = None,
    output_names: tuple[str, ...] = ("boxes", "labels", "scores", "masks"),
) -> Path:
    """A graph with Mask R-CNN's signature whose detections are fixed; ``fractions`` are boxes
    as fractions of the input's (width, height, width, height)."""
    n = len(scores)
    if masks is None:
        masks = np.ones((n, 1, MASK_SIZE_PX, MASK_SIZE_PX), np.float32)
    consts = {
        "fractions": np.asarray(fractions, np.float32).reshape(n, 4),
        "whwh_index": np.array([3, 2, 3, 2], np.int64),
        "labels_value": np.asarray(coco_ids, np.int64),
        "scores_value": np.asarray(scores, np.float32),
        "masks_value": np.asarray(masks, np.float32),
    }
    nodes = [
        helper.make_node("Constant", [], [name], value=numpy_helper.from_array(v, name))
        for name, v in consts.items()
    ]
    nodes += [
        helper.make_node("Shape", ["image"], ["shape"]),
        helper.make_node("Gather", ["shape", "whwh_index"], ["whwh"], axis=0),
        helper.make_node("Cast", ["whwh"], ["whwh_f"], to=TensorProto.FLOAT),
        helper.make_node("Mul", ["fractions", "whwh_f"], [output_names[0]]),
        helper.make_node("Identity", ["labels_value"], [output_names[1]]),
        helper.make_node("Identity", ["scores_value"], [output_names[2]]),
        helper.make_node("Identity", ["masks_value"], [output_names[3]]),
    ]
    outputs = [
        helper.make_tensor_value_info(output_names[0], TensorProto.FLOAT, ["n", 4]),
        helper.make_tensor_value_info(output_names[1], TensorProto.INT64, ["n"]),
        helper.make_tensor_value_info(output_names[2], TensorProto.FLOAT, ["n"]),
        helper.make_tensor_value_info(output_names[3], TensorProto.FLOAT, ["n", 1, 28, 28]),
    ]
    image = helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, "h", "w"])
    graph = helper.make_graph(nodes, "fake_maskrcnn", [image], outputs)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    if model_card is not False:
        model.metadata_props.add(key=CARD_KEY, value=json.dumps(model_card or card()))
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def build(path: Path, **settings: object) -> MaskRcnnSegmenter:
    return stages.build(
        StageKind.SEGMENTER, "maskrcnn", {"maskrcnn_model_path": str(path), **settings}
    )


def frame(height: int = 120, width: int = 160, seed: int = 0) -> Frame:
    rgb = np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)
    return Frame(seq=1, rgb=rgb)


def label_of(coco_id: int) -> int:
    return COCO_CATEGORY_ID_TO_GIBSON[coco_id] + LABEL_OFFSET


def box_px(fraction: list[float], height: int, width: int) -> np.ndarray:
    return np.asarray(fraction) * [width, height, width, height]


# ---- the label image -----------------------------------------------------------------------


@pytest.mark.parametrize("min_size", [120, 240, 60])
def test_a_detection_labels_its_box_in_frame_pixels_at_any_network_size(tmp_path, min_size):
    fraction = [0.25, 0.2, 0.6, 0.7]
    seg = build(
        write_graph(tmp_path / "m.onnx", [fraction], [CHAIR], [0.95]), maskrcnn_min_size=min_size
    )
    labels = seg.segment(frame())
    assert labels.shape == (120, 160) and labels.dtype == np.uint8
    assert set(np.unique(labels)) == {LABEL_NONE, label_of(CHAIR)}
    x0, y0, x1, y1 = box_px(fraction, 120, 160)
    ys, xs = np.nonzero(labels)
    # A mask of ones fills its box; torchvision's one-cell padding blurs the edge by < 1 px.
    assert abs(xs.min() - x0) <= 1.5 and abs(xs.max() - x1) <= 1.5
    assert abs(ys.min() - y0) <= 1.5 and abs(ys.max() - y1) <= 1.5
    assert labels[int((y0 + y1) / 2), int((x0 + x1) / 2)] == object_index("chair") + LABEL_OFFSET


def test_the_network_size_follows_torchvisions_rule():
    assert network_size(120, 160, 800, 1333) == (800, 1066)
    assert network_size(480, 640, 800, 1333) == (800, 1066)
    assert network_size(100, 1000, 800, 1333) == (133, 1333)  # the long side caps it
    assert network_size(480, 640, 480, 1333) == (480, 640)


def test_scores_at_or_below_the_threshold_label_nothing(tmp_path):
    path = write_graph(
        tmp_path / "m.onnx", [[0.0, 0.0, 0.5, 1.0], [0.5, 0.0, 1.0, 1.0]], [CHAIR, BED], [0.8, 0.6]
    )
    values = set(np.unique(build(path, maskrcnn_score_threshold=0.7).segment(frame())))
    assert values == {LABEL_NONE, label_of(CHAIR)}
    values = set(np.unique(build(path, maskrcnn_score_threshold=0.5).segment(frame())))
    assert values == {LABEL_NONE, label_of(CHAIR), label_of(BED)}
    values = set(np.unique(build(path, maskrcnn_score_threshold=0.8).segment(frame())))
    assert values == {LABEL_NONE}  # strictly above, as torchvision and detectron2 filter


def test_the_mask_threshold_decides_the_pixels(tmp_path):
    masks = np.full((1, 1, 28, 28), 0.3, np.float32)
    masks[0, 0, :, :14] = 0.7  # the left half is likelier
    path = write_graph(tmp_path / "m.onnx", [[0.0, 0.0, 1.0, 1.0]], [TV], [0.99], masks)
    half = build(path, maskrcnn_mask_threshold=0.5, maskrcnn_min_size=120).segment(frame())
    whole = build(path, maskrcnn_mask_threshold=0.2, maskrcnn_min_size=120).segment(frame())
    assert (whole == label_of(TV)).mean() > 0.95
    covered = (half == label_of(TV)).mean()
    assert 0.4 < covered < 0.6
    # the one-cell zero padding blurs the frame's edges: look inside them
    assert (half[3:-3, 3:70] == label_of(TV)).all() and (half[:, 90:] == LABEL_NONE).all()


@pytest.mark.parametrize("order", ["low_first", "high_first"])
def test_overlaps_go_to_the_higher_score_whatever_the_order(tmp_path, order):
    low = ([0.0, 0.0, 0.7, 1.0], BED, 0.92)
    high = ([0.3, 0.0, 1.0, 1.0], CHAIR, 0.97)
    dets = [low, high] if order == "low_first" else [high, low]
    path = write_graph(
        tmp_path / "m.onnx", [d[0] for d in dets], [d[1] for d in dets], [d[2] for d in dets]
    )
    labels = build(path, maskrcnn_min_size=120).segment(frame())
    overlap = labels[:, 60:100]  # x in [48, 112] is both boxes'
    assert (overlap == label_of(CHAIR)).all()
    assert (labels[:, 5:40] == label_of(BED)).all()


# ---- the class mapping ---------------------------------------------------------------------


def test_every_mapped_coco_class_gives_its_gibson_label_and_the_rest_nothing(tmp_path):
    ids = sorted(COCO_CATEGORY_ID_TO_GIBSON) + [PERSON, 71, 90, 0]  # 71: a gap, 0: background
    n = len(ids)
    fractions = [[i / n, 0.0, (i + 1) / n, 1.0] for i in range(n)]
    path = write_graph(tmp_path / "m.onnx", fractions, ids, [0.99] * n)
    seg = build(path, maskrcnn_min_size=480)
    width = 640
    labels = seg.segment(frame(480, width))
    for i, coco_id in enumerate(ids):
        centre = labels[240, int((i + 0.5) / n * width)]
        want = label_of(coco_id) if coco_id in COCO_CATEGORY_ID_TO_GIBSON else LABEL_NONE
        assert centre == want, coco_id


def test_the_coco_id_mapping_is_semexps_contiguous_table():
    assert len(COCO_CATEGORY_IDS) == 80 and len(set(COCO_CATEGORY_IDS)) == 80
    assert COCO_CATEGORY_IDS[0] == 1 and COCO_CATEGORY_IDS[-1] == 90
    gaps = sorted(set(range(1, 91)) - set(COCO_CATEGORY_IDS))
    assert gaps == [12, 26, 29, 30, 45, 66, 68, 69, 71, 83]  # the ten unused COCO ids
    for contiguous, gibson in COCO_TO_GIBSON.items():
        assert COCO_CATEGORY_ID_TO_GIBSON[COCO_CATEGORY_IDS[contiguous]] == gibson
    assert COCO_CATEGORY_ID_TO_GIBSON[CHAIR] == object_index("chair")


# ---- pasting -------------------------------------------------------------------------------


def test_a_pasted_mask_stays_inside_its_grown_box_and_clips_at_the_border():
    mask = np.random.default_rng(1).random((28, 28)).astype(np.float32)
    out = paste_mask(mask, np.array([10.0, 20.0, 66.0, 48.0], np.float32), 60, 80)
    ys, xs = np.nonzero(out)
    assert xs.min() >= 8 and xs.max() <= 68 and ys.min() >= 18 and ys.max() <= 50
    assert out.min() >= 0.0 and out.max() <= 1.0
    clipped = paste_mask(mask, np.array([-30.0, -10.0, 40.0, 90.0], np.float32), 60, 80)
    assert clipped.shape == (60, 80) and clipped[0, 0] > 0


# ---- errors at start-up --------------------------------------------------------------------


def test_no_model_path_is_one_clear_error():
    with pytest.raises(ModelLoadError, match="maskrcnn_model_path"):
        stages.build(StageKind.SEGMENTER, "maskrcnn", {})


def test_a_missing_file_is_one_clear_error(tmp_path):
    with pytest.raises(ModelLoadError, match="no such file"):
        build(tmp_path / "absent.onnx")


def test_a_file_that_is_not_onnx_is_one_clear_error(tmp_path):
    path = tmp_path / "maskrcnn_resnet50_fpn_coco-bf2d0c1e.pth"
    path.write_bytes(b"PK\x03\x04 a torch checkpoint is not an ONNX file")
    with pytest.raises(ModelLoadError, match="not an ONNX model"):
        build(path)


def test_an_onnx_file_of_another_model_is_one_clear_error(tmp_path):
    fixed = ([[0, 0, 1, 1]], [CHAIR], [0.9])
    with pytest.raises(ModelLoadError, match="no model card"):
        build(write_graph(tmp_path / "a.onnx", *fixed, model_card=False))
    with pytest.raises(ModelLoadError, match="not a Mask R-CNN export"):
        build(write_graph(tmp_path / "b.onnx", *fixed, model_card={"method": "poni"}))
    with pytest.raises(ModelLoadError, match="num_classes"):
        build(write_graph(tmp_path / "c.onnx", *fixed, model_card=card(num_classes=81)))
    with pytest.raises(ModelLoadError, match="outputs"):
        names = ("boxes", "labels", "scores", "mask_logits")
        build(write_graph(tmp_path / "d.onnx", *fixed, output_names=names))


def test_a_threshold_below_the_graphs_floor_is_refused(tmp_path):
    path = write_graph(
        tmp_path / "m.onnx", [[0, 0, 1, 1]], [CHAIR], [0.9], model_card=card(score_floor=0.3)
    )
    with pytest.raises(ModelLoadError, match="score floor 0.3"):
        build(path, maskrcnn_score_threshold=0.2)


def test_bad_settings_are_refused():
    for bad in (
        {"maskrcnn_score_threshold": 1.5},
        {"maskrcnn_min_size": 0},
        {"maskrcnn_min_size": 1400},  # above maskrcnn_max_size
        {"maskrcnn_mask_threshold": -0.1},
        {"threads": 0},
        {"device": "tpu"},
    ):
        with pytest.raises(ValueError, match=next(iter(bad))):
            stages.settings_for(stages.backend("segmenter", "maskrcnn"), bad)


def test_a_frame_without_rgb_is_one_clear_error(tmp_path):
    seg = build(write_graph(tmp_path / "m.onnx", [[0, 0, 1, 1]], [CHAIR], [0.9]))
    with pytest.raises(ValueError, match="has no rgb"):
        seg.segment(Frame(seq=3, depth_m=np.zeros((4, 4), np.float32)))


# ---- the table and torch -------------------------------------------------------------------


def test_the_backend_is_registered_for_rgbd_frames():
    entry = stages.backend(StageKind.SEGMENTER, "maskrcnn")
    assert entry.inputs == ("sensor/rgbd",) and entry.extra == "perception"
    assert "maskrcnn" in stages.backend_names(StageKind.SEGMENTER)


def test_the_runtime_imports_and_runs_without_torch(tmp_path):
    path = write_graph(tmp_path / "m.onnx", [[0.1, 0.1, 0.9, 0.9]], [CHAIR], [0.95])
    code = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ('torch', 'torchvision'):\n"
        "            raise ImportError('torch is blocked')\n"
        "sys.meta_path.insert(0, Block())\n"
        "import numpy as np\n"
        "from lrognav import stages\n"
        "from lrognav.stages import Frame\n"
        f"seg = stages.build('segmenter', 'maskrcnn', {{'maskrcnn_model_path': {str(path)!r}}})\n"
        "rgb = np.zeros((48, 64, 3), np.uint8)\n"
        "print(int((seg.segment(Frame(seq=1, rgb=rgb)) == 1).sum()))\n"
    )
    env = {"PYTHONPATH": f"{ROOT / 'shared'}:{ROOT}"}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr
    assert int(done.stdout.strip()) > 0.5 * 48 * 64
