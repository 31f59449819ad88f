"""Mask R-CNN export: checkpoint loading, ONNX parity, and the runtime against torchvision.

Needs torch with torchvision (the ``export`` extra; ``/work/venv-export`` here). No weights can be
downloaded, so the checkpoints are random-weight files in the published format (``torch.save``
of the state dict) written by the tests.
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
import pytest

torchvision = pytest.importorskip(
    "torchvision",
    reason="the Mask R-CNN export needs torchvision (pip install 'lrognav[export]'); "
    "the default dev venv has torch 2.13 CPU without it",
)
import torch  # noqa: E402

from lrognav.categories import (  # noqa: E402
    COCO_CATEGORY_ID_TO_GIBSON,
    COCO_NAME_TO_GIBSON,
    GIBSON_OBJECTS,
    LABEL_NONE,
    LABEL_OFFSET,
)
from lrognav.cli import CliError  # noqa: E402
from lrognav.cli import export_segmenter as segmenter_cli  # noqa: E402
from lrognav.models.maskrcnn import (  # noqa: E402
    DetectorLimits,
    MaskRcnnExportError,
    build_network,
    load_checkpoint,
    write_random_checkpoint,
)
from lrognav.perception.maskrcnn import (  # noqa: E402
    MaskRcnnModel,
    MaskRcnnSegmenter,
    network_size,
    paste_mask,
)
from lrognav.training.export import MASKRCNN_GATED, export_maskrcnn  # noqa: E402

torch.set_num_threads(1)
LIMITS = DetectorLimits(score_floor=0.0, proposals=100)  # random weights score ~1/91 at best


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("maskrcnn")
    checkpoint = write_random_checkpoint(root / "maskrcnn_resnet50_fpn_coco-bf2d0c1e.pth")
    card = export_maskrcnn(checkpoint, root / "maskrcnn.onnx", LIMITS, parity_size=(120, 160))
    return checkpoint, root / "maskrcnn.onnx", card


def test_onnxruntime_agrees_with_torch_to_1e4(exported):
    _, _, card = exported
    parity = card["parity"]
    print("parity", parity)
    assert parity["detections"] > 10 and parity["labels_equal"]
    for key in MASKRCNN_GATED:
        assert parity[key] <= 1e-4, key
    assert parity["boxes_max_abs_px"] <= 1e-4 * 160


def test_the_card_records_the_checkpoint_and_the_floor(exported):
    import hashlib

    checkpoint, path, card = exported
    model = MaskRcnnModel.load(path)
    assert model.card == card and model.score_floor == 0.0
    assert card["checkpoint_sha256"] == hashlib.sha256(checkpoint.read_bytes()).hexdigest()
    assert (card["torch"], card["torchvision"]) == (torch.__version__, torchvision.__version__)


def test_the_published_and_the_plain_random_state_dict_formats_both_load(tmp_path):
    from torchvision.models.detection import maskrcnn_resnet50_fpn

    torch.manual_seed(3)
    plain = maskrcnn_resnet50_fpn(weights=None, weights_backbone=None).state_dict()
    published_keys = set(build_network().state_dict())
    # torchvision's COCO file comes from the frozen-batch-norm network: no num_batches_tracked
    assert published_keys == {k for k in plain if not k.endswith("num_batches_tracked")}
    path = tmp_path / "plain.pth"
    torch.save(plain, path)
    loaded = load_checkpoint(path).state_dict()
    for key in (
        "backbone.body.conv1.weight",
        "backbone.body.layer4.2.bn3.running_var",
        "roi_heads.mask_predictor.mask_fcn_logits.bias",
    ):
        assert torch.equal(loaded[key], plain[key])


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda p: None, "no such file"),
        (lambda p: p.write_bytes(b"\x00not a checkpoint"), "not a torch checkpoint"),
        (lambda p: torch.save([torch.zeros(1)], p), "expected a state dict"),
        (
            lambda p: torch.save(
                torchvision.models.detection.fasterrcnn_resnet50_fpn(
                    weights=None, weights_backbone=None
                ).state_dict(),
                p,
            ),
            "lacks roi_heads.mask_predictor",
        ),
        (
            lambda p: torch.save(
                torchvision.models.detection.maskrcnn_resnet50_fpn(
                    weights=None, weights_backbone=None, num_classes=2
                ).state_dict(),
                p,
            ),
            "2 classes, expected 91",
        ),
        (
            lambda p: torch.save(
                {**build_network().state_dict(), "rpn.head.conv.0.0.weight": torch.zeros(3)}, p
            ),
            "does not match maskrcnn_resnet50_fpn: size mismatch for rpn.head.conv.0.0.weight",
        ),
    ],
    ids=["missing", "garbage", "a-list", "faster-rcnn", "two-classes", "a-wrong-shape"],
)
def test_a_bad_checkpoint_is_one_clear_error(tmp_path, make, match):
    path = tmp_path / "bad.pth"
    make(path)
    with pytest.raises(MaskRcnnExportError, match=match):
        load_checkpoint(path)


def test_the_cli_reports_a_bad_checkpoint_in_one_line(tmp_path):
    # the command's own parser and handler (the whole `lrognav` parser also needs zenoh, which
    # the export venv lacks)
    bad = tmp_path / "bad.pth"
    bad.write_text("no")
    parser = argparse.ArgumentParser(prog="lrognav")
    segmenter_cli.register(parser.add_subparsers())
    args = parser.parse_args(
        ["export-segmenter", "maskrcnn", "--checkpoint", str(bad), "--out", str(tmp_path / "x")]
    )
    with pytest.raises(CliError, match="not a torch checkpoint") as error:
        args.func(args)
    assert len(str(error.value).splitlines()) == 1 and not (tmp_path / "x").exists()


def test_the_runtime_matches_torchvisions_own_model_on_a_frame(exported):
    """The exported graph in the runtime (paste, labels) against torchvision's
    ``MaskRCNN.forward`` (``paste_masks_in_image``) with the same weights, on a frame already at
    network size (torchvision resizes with torch's bilinear, the runtime with OpenCV's: the
    resize rule itself is checked below)."""
    checkpoint, path, _ = exported
    height, width = 240, 320
    reference = load_checkpoint(checkpoint, LIMITS)
    reference.transform.min_size, reference.transform.max_size = (height,), 1333
    rgb = (np.random.default_rng(5).random((height, width, 3)) * 255).astype(np.uint8)
    with torch.inference_mode():
        want = reference([torch.from_numpy(rgb).permute(2, 0, 1).float() / 255])[0]
    want = {k: v.numpy() for k, v in want.items()}
    seg = MaskRcnnSegmenter(MaskRcnnModel.load(path), score_threshold=0.0, min_size=height)
    got = seg.detect(rgb)
    assert np.array_equal(got.coco_ids, want["labels"])
    np.testing.assert_allclose(got.scores, want["scores"], atol=1e-4)
    np.testing.assert_allclose(got.boxes_px, want["boxes"], atol=1e-2)
    worst = max(
        float(
            np.abs(
                paste_mask(got.masks[i], got.boxes_px[i], height, width) - want["masks"][i, 0]
            ).max()
        )
        for i in range(len(got.scores))
    )
    print("paste: max abs vs torchvision", worst)
    assert worst < 2e-3
    # the label image by the backend's rules, from torchvision's own pasted masks; random
    # weights seldom pick one of the 15 mapped classes, so both sides relabel the detections
    # round-robin over them (the same ids on both sides)
    mapped = sorted(COCO_CATEGORY_ID_TO_GIBSON)
    ids = np.array([mapped[i % len(mapped)] for i in range(len(got.scores))], np.int64)
    expected = np.full((height, width), LABEL_NONE, np.uint8)
    for i in np.argsort(want["scores"], kind="stable"):
        expected[want["masks"][i, 0] >= 0.5] = COCO_CATEGORY_ID_TO_GIBSON[ids[i]] + LABEL_OFFSET
    labels = seg.labels(dataclasses.replace(got, coco_ids=ids), height, width)
    agree = float((labels == expected).mean())
    print("labels: agreement with torchvision", agree, "labelled", float((expected > 0).mean()))
    assert (expected > 0).mean() > 0.01 and agree > 0.995


@pytest.mark.parametrize("hw", [(120, 160), (480, 640), (100, 1000), (333, 251)])
def test_the_network_size_is_torchvisions(hw):
    from torchvision.models.detection.transform import GeneralizedRCNNTransform

    for min_size, max_size in ((800, 1333), (240, 1333), (480, 640)):
        transform = GeneralizedRCNNTransform(min_size, max_size, [0.0] * 3, [1.0] * 3).eval()
        resized, _ = transform.resize(torch.zeros(3, *hw), None)
        assert tuple(resized.shape[-2:]) == network_size(*hw, min_size, max_size)


def test_the_mapped_coco_ids_name_the_gibson_objects():
    from torchvision.models.detection import MaskRCNN_ResNet50_FPN_Weights

    names = MaskRCNN_ResNet50_FPN_Weights.COCO_V1.meta["categories"]
    assert len(names) == 91
    for coco_id, gibson in COCO_CATEGORY_ID_TO_GIBSON.items():
        assert COCO_NAME_TO_GIBSON[names[coco_id]] == GIBSON_OBJECTS[gibson]
    assert sorted(COCO_CATEGORY_ID_TO_GIBSON.values()) == list(range(15))
