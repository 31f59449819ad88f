"""The ``trained`` rooms backend: a RoomNet trained here, exported to ONNX (parity with torch),
loaded through the stage table and run in onnxruntime; every unusable file is one
ModelLoadError; the runtime imports without torch."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from lrognav import messages as m
from lrognav import stages
from lrognav.categories import GIBSON_ROOMS
from lrognav.inference.onnx_model import MODEL_CARD_KEY, ModelLoadError
from lrognav.learning.rooms_eval import score_backend
from lrognav.perception.rooms_onnx import OnnxRoomModel, image_input, softmax
from lrognav.stages import Frame, StageKind
from tests.perception.rooms_helpers import colour_frames, trained_model

torch = pytest.importorskip("torch", reason="training and export need torch")


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    return trained_model(tmp_path_factory.mktemp("rooms") / "rooms.onnx")


@pytest.fixture(scope="module")
def model_path(trained):
    return trained[0]


def test_onnx_logits_match_torch_and_beliefs_are_the_softmax_top3(trained):
    path, result = trained
    frames = colour_frames(6, seed=3, height=480, width=640)  # another size than in training
    runtime = OnnxRoomModel.load(path, "trained")
    classifier = stages.build(StageKind.ROOMS, "trained", {"model_path": str(path)})
    net = result.model.eval()
    for i in range(len(frames)):
        x = image_input(frames.rgb[i], runtime.spec)
        assert x.shape == (1, 3, 24, 32) and x.min() >= 0.0 and x.max() <= 1.0
        with torch.no_grad():
            want = net(torch.from_numpy(x)).numpy()[0]
        logits = runtime.raw_output(frames.rgb[i])
        assert logits.shape == (len(GIBSON_ROOMS),)
        assert np.abs(logits - want).max() <= 1e-4
        belief = classifier.classify(Frame(seq=i, stamp_ns=10 + i, rgb=frames.rgb[i]))
        assert isinstance(belief, m.RoomBelief) and belief.backend == "trained"
        assert (belief.seq, belief.stamp_ns) == (i, 10 + i)
        probs = softmax(want)
        order = np.argsort(-probs)[:3]
        assert [r.room for r in belief.rooms] == [GIBSON_ROOMS[j] for j in order]
        assert np.allclose([r.probability for r in belief.rooms], probs[order], atol=1e-5)


def test_training_learns_frames_whose_room_is_in_their_colour(tmp_path):
    frames = colour_frames(200, seed=1)
    path, _ = trained_model(tmp_path / "r.onnx", frames, steps=150)
    held_out = colour_frames(100, seed=2)
    classifier = stages.build(StageKind.ROOMS, "trained", {"model_path": str(path)})
    scores = score_backend("trained", classifier, held_out)
    # 19 rooms: chance is about 0.05 top-1 and 0.16 top-3
    assert scores.top1 > 0.5 and scores.top3 > 0.8, scores
    assert sum(map(sum, scores.confusion)) == 100


def test_a_frame_without_rgb_is_the_unknown_room(model_path):
    classifier = stages.build(StageKind.ROOMS, "trained", {"model_path": str(model_path)})
    assert classifier.classify(Frame(seq=3)).rooms == ()


def _with_card(src, dst, card) -> None:
    import onnx

    proto = onnx.load(str(src))
    del proto.metadata_props[:]
    if card is not None:
        e = proto.metadata_props.add()
        e.key, e.value = MODEL_CARD_KEY, card if isinstance(card, str) else json.dumps(card)
    onnx.save(proto, str(dst))


def test_every_unusable_file_is_one_model_load_error(model_path, tmp_path):
    good = json.loads(OnnxRoomModel.load(model_path, "trained").session.get_modelmeta()
                      .custom_metadata_map[MODEL_CARD_KEY])  # fmt: skip
    cases = {
        "missing": tmp_path / "nope.onnx",
        "text": tmp_path / "text.onnx",
    }
    cases["text"].write_text("not a model")
    for name, card in {
        "no_card": None,
        "bad_json": "{",
        "other_format": {**good, "format": "lrognav.model_card/1"},
        "clip_kind": {**good, "kind": "clip"},
        "rooms": {**good, "rooms": list(GIBSON_ROOMS[:-1])},
        "size": {**good, "input": {**good["input"], "height": 99}},
        "resize": {**good, "input": {**good["input"], "resize": "zoom"}},
    }.items():
        cases[name] = tmp_path / f"{name}.onnx"
        _with_card(model_path, cases[name], card)
    for name, path in cases.items():
        with pytest.raises(ModelLoadError) as err:
            stages.build(StageKind.ROOMS, "trained", {"model_path": str(path)})
        assert str(path) in str(err.value), name
        assert "\n" not in str(err.value), name
    with pytest.raises(ModelLoadError, match="not a 'clip' one"):
        stages.build(StageKind.ROOMS, "clip", {"model_path": str(model_path)})
    with pytest.raises(ModelLoadError, match="no model_path"):
        stages.build(StageKind.ROOMS, "clip", {})


def test_the_rooms_runtime_imports_and_runs_without_torch(model_path):
    code = (
        "import sys, importlib.abc\n"
        "class Block(importlib.abc.MetaPathFinder):\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ('torch', 'torchvision', 'open_clip'):\n"
        "            raise ImportError(name + ' is blocked')\n"
        "sys.meta_path.insert(0, Block())\n"
        "import numpy as np\n"
        "from lrognav import stages\n"
        "from lrognav.stages import Frame\n"
        f"c = stages.build('rooms', 'trained', {{'model_path': {str(model_path)!r}}})\n"
        "b = c.classify(Frame(seq=0, rgb=np.zeros((120, 160, 3), np.uint8)))\n"
        "import services.room_clip.service\n"
        "assert len(b.rooms) == 3 and 'torch' not in sys.modules\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_the_shipped_model_is_small_described_and_the_default():
    import hashlib

    from lrognav.perception.rooms_onnx import shipped_trained_model

    path = shipped_trained_model()
    assert path.is_file() and path.stat().st_size <= 15 * 1024 * 1024
    card_md = path.with_suffix(".md").read_text()
    assert hashlib.sha256(path.read_bytes()).hexdigest() in card_md
    model = OnnxRoomModel.load(path, "trained")
    evaluation = model.card["evaluation"]
    assert set(evaluation["houses"]) == {"Cosmos", "Merom", "Mifflinburg", "Pinesdale", "Tolstoy"}
    assert not set(evaluation["houses"]) & set(model.card["train_houses"])
    assert f"top-1 {evaluation['top1']:.3f}, top-3 {evaluation['top3']:.3f}" in card_md
    classifier = stages.build(StageKind.ROOMS, "trained")  # no path: the shipped model
    belief = classifier.classify(Frame(seq=0, rgb=np.full((120, 160, 3), 128, np.uint8)))
    assert len(belief.rooms) == 3
