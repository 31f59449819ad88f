"""The rednet backend: a small RedNet (random weights) exported to ONNX with its card and parity,
run by the runtime segmenter on a real MuJoCo frame, equal to torch; wrong model files are one
clear error; the runtime imports no torch."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from lrognav import stages  # noqa: E402
from lrognav.inference.onnx_model import MODEL_CARD_KEY, ModelLoadError  # noqa: E402
from lrognav.perception.rednet import OnnxSegmenter  # noqa: E402
from lrognav.stages import Frame, Segmenter, StageKind  # noqa: E402
from tests.bus.helpers import ROOT  # noqa: E402

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """(path, card, torch network) of a small RedNet with random weights and BN statistics."""
    from tests.perception.models import export_small_rednet

    return export_small_rednet(tmp_path_factory.mktemp("rednet") / "rednet-test.onnx")


@pytest.fixture(scope="module")
def frame() -> Frame:
    """A real 160x120 render of procedural house 0 (an object in view)."""
    from lrognav.world.procedural import generate_house
    from lrognav.world.render import Renderer

    house = generate_house(0)
    with Renderer(house, 160, 120) as r:
        cells = np.argwhere(house.navigable)
        rng = np.random.default_rng(0)
        for _ in range(200):
            row, col = cells[rng.integers(len(cells))]
            x, y = house.cell_to_world(row, col)
            f = r.render(x, y, float(rng.uniform(-np.pi, np.pi)))
            if (f.labels > 0).mean() > 0.05 and (f.depth_m > 0).mean() > 0.5:
                return Frame(0, depth_m=f.depth_m, rgb=f.rgb, truth_labels=f.labels)
    raise AssertionError("no pose of procedural:0 sees an object")


def test_the_export_writes_its_card_and_checks_parity(exported):
    import onnx

    path, card, _ = exported
    props = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    stored = json.loads(props[MODEL_CARD_KEY])
    assert stored == card
    assert card["task"] == "segmentation" and card["architecture"] == "rednet"
    assert (card["input_width"], card["input_height"]) == (128, 96)
    assert card["labels"] == list(range(16)) and card["note"] == "random weights"
    assert card["parity"]["max_abs_diff"] <= 1e-4
    assert path.stat().st_size < 15e6


def test_the_runtime_labels_equal_torchs_at_the_frame_size(exported, frame):
    import cv2

    path, _, net = exported
    seg = OnnxSegmenter.load(path)
    labels = seg.segment(frame)
    assert labels.shape == (120, 160) and labels.dtype == np.uint8

    from lrognav.models.rednet import RedNetSegmenter

    rgb = cv2.resize(frame.rgb, (128, 96), interpolation=cv2.INTER_AREA)
    depth = cv2.resize(frame.depth_m, (128, 96), interpolation=cv2.INTER_NEAREST)
    with torch.no_grad():
        logits = RedNetSegmenter(net)(
            torch.from_numpy(rgb.transpose(2, 0, 1)[None].astype(np.float32)),
            torch.from_numpy(depth[None, None]),
        )[0].numpy()
    ort_logits = seg.logits(frame.rgb, frame.depth_m)
    assert np.abs(ort_logits - logits).max() <= 1e-4
    want = cv2.resize(
        logits.argmax(0).astype(np.uint8), (160, 120), interpolation=cv2.INTER_NEAREST
    )
    assert (labels == want).mean() > 0.999  # only exact ties may differ
    assert len(np.unique(labels)) > 1


def test_min_score_turns_unsure_pixels_to_none(exported, frame):
    path, _, _ = exported
    plain = OnnxSegmenter.load(path).segment(frame)
    logits = OnnxSegmenter.load(path).logits(frame.rgb, frame.depth_m)
    p = np.exp(logits - logits.max(0))
    top = (p / p.sum(0)).max(0)
    threshold = float(np.median(top))
    sure = OnnxSegmenter.load(path, min_score=threshold).segment(frame)
    import cv2

    unsure = cv2.resize(
        (top < threshold).astype(np.uint8), (160, 120), interpolation=cv2.INTER_NEAREST
    ).astype(bool)
    assert (sure[unsure] == 0).all()
    assert np.array_equal(sure[~unsure], plain[~unsure])
    assert unsure.any() and (~unsure).any()


def test_the_table_builds_it_and_a_wrong_file_is_one_clear_error(exported, tmp_path):
    from tests.onnx_models import write_model

    path, _, _ = exported
    seg = stages.build(StageKind.SEGMENTER, "rednet", {"model_path": str(path), "threads": 1})
    assert isinstance(seg, Segmenter) and isinstance(seg, OnnxSegmenter)

    with pytest.raises(ModelLoadError, match=r"segmenter model .*absent.onnx: no such file"):
        stages.build(StageKind.SEGMENTER, "rednet", {"model_path": str(tmp_path / "absent.onnx")})
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"\x00not onnx at all")
    with pytest.raises(ModelLoadError, match=r"segmenter model .*junk.onnx: not an ONNX model"):
        OnnxSegmenter.load(junk)
    goal = write_model(tmp_path / "goal.onnx", "poni")
    with pytest.raises(ModelLoadError, match="is for task None, not segmentation"):
        OnnxSegmenter.load(goal)
    with pytest.raises(ValueError, match="min_score must be in"):
        stages.build(StageKind.SEGMENTER, "rednet", {"model_path": str(path), "min_score": 1.5})
    with pytest.raises(ValueError, match="reads rgb and depth_m"):
        OnnxSegmenter.load(path).segment(Frame(3, truth_labels=np.zeros((4, 4), np.uint8)))


def test_the_runtime_imports_and_runs_without_torch(exported):
    path, _, _ = exported
    code = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'torch' or name.startswith('torch.'):\n"
        "            raise ImportError('torch is blocked')\n"
        "sys.meta_path.insert(0, Block())\n"
        "import numpy as np\n"
        "import services.perception.service\n"
        "from lrognav import stages\n"
        f"seg = stages.build('segmenter', 'rednet', {{'model_path': {str(path)!r}}})\n"
        "f = stages.Frame(0, rgb=np.zeros((120, 160, 3), np.uint8),"
        " depth_m=np.ones((120, 160), np.float32))\n"
        "print(seg.segment(f).shape)\n"
    )
    env = {"PYTHONPATH": f"{ROOT / 'shared'}:{ROOT}"}
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "(120, 160)"
