"""The ``clip`` rooms backend: an open_clip checkpoint (random weights, saved in open_clip's own
checkpoint format) exported to ONNX with the prompt features beside it; parity with torch on
the image features; the onnxruntime backend gives PredictRoomTypes' top 3 as torch + open_clip
computes it; bad checkpoints and tampered feature files are one clear error.

Needs torch with torchvision and open_clip_torch, which the default test venv lacks; run with
the export venv: ``PYTHONPATH=shared:. /work/venv-export/bin/python -m pytest
tests/perception/test_rooms_clip.py`` (``pip install "lrognav[export]"``). ``-m slow`` adds the
paper's ViT-B-32 (random weights)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")

try:
    import open_clip
    import torch
    import torchvision  # noqa: F401 - open_clip's transforms need it
except ImportError as exc:  # the default venv: torch 2.13 CPU without torchvision
    pytest.skip(
        f"needs torch + torchvision + open_clip_torch ({exc}); run in the export venv "
        '(pip install "lrognav[export]")',
        allow_module_level=True,
    )

from lrognav import stages
from lrognav.categories import GIBSON_ROOMS
from lrognav.inference.onnx_model import ModelLoadError
from lrognav.models.clip import (
    ClipExportError,
    load_open_clip,
    prompts,
    torch_predict_room_types,
)
from lrognav.perception.rooms_onnx import OnnxRoomModel, image_input, softmax
from lrognav.stages import Frame, StageKind
from lrognav.training.export import export_clip

# A ViT small enough to build in milliseconds; the same code paths as ViT-B-32.
TINY = {
    "embed_dim": 32,
    "vision_cfg": {"image_size": 224, "layers": 2, "width": 64, "patch_size": 32, "head_width": 32},
    "text_cfg": {"context_length": 77, "vocab_size": 49408, "width": 64, "heads": 2, "layers": 2},
}
TINY_NAME = "lrognav-test-tiny-clip"


def _frames(n: int = 3, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        h, w = ((120, 160), (480, 640), (240, 200))[i % 3]
        yy, xx = np.mgrid[0:h, 0:w]
        base = 120 + 90 * np.sin(xx / (5.0 + i))[..., None] * np.cos(yy / 9.0)[..., None]
        out.append(np.clip(base + rng.normal(0, 25, (h, w, 3)), 0, 255).astype(np.uint8))
    return out


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("clip")
    config = root / f"{TINY_NAME}.json"
    config.write_text(json.dumps(TINY))
    open_clip.add_model_config(str(config))
    torch.manual_seed(0)
    model = open_clip.create_model(TINY_NAME, pretrained=None)
    # open_clip's own checkpoint forms: a plain state dict, and {"state_dict": {"module.*"}}
    plain = root / "tiny.pt"
    torch.save(model.state_dict(), plain)
    wrapped = root / "tiny_wrapped.pt"
    torch.save({"state_dict": {f"module.{k}": v for k, v in model.state_dict().items()}}, wrapped)
    out = root / "clip.onnx"
    card = export_clip(plain, out, TINY_NAME, config)
    return {"root": root, "config": config, "plain": plain, "wrapped": wrapped, "out": out,
            "card": card}  # fmt: skip


def test_export_writes_the_card_and_the_prompt_features(tiny):
    card = tiny["card"]
    assert card["parity_max_abs"] <= 1e-4
    assert card["kind"] == "clip" and card["model_name"] == TINY_NAME
    assert card["prompts"][0] == "a photo of a bathroom" and len(card["prompts"]) == 19
    assert card["input"] == {"name": "rgb", "height": 224, "width": 224,
                             "resize": "shorter_side_crop", "kernel": "bicubic"}  # fmt: skip
    with np.load(tiny["out"].with_suffix(".text.npz")) as data:
        assert data["features"].shape == (19, 32)
        assert list(data["prompts"]) == prompts()
        model, _, tok = load_open_clip(tiny["plain"], TINY_NAME)
        with torch.no_grad():
            want = model.encode_text(tok(prompts())).numpy()
        assert np.abs(data["features"] - want).max() <= 1e-5
        assert float(data["logit_scale"]) == pytest.approx(float(model.logit_scale.detach().exp()))


def test_onnx_features_match_torch_and_beliefs_are_predict_room_types(tiny):
    model, preprocess, tok = load_open_clip(tiny["plain"], TINY_NAME)
    runtime = OnnxRoomModel.load(tiny["out"], "clip")
    classifier = stages.build(StageKind.ROOMS, "clip", {"model_path": str(tiny["out"])})
    mean = torch.tensor(open_clip.get_model_preprocess_cfg(model)["mean"]).view(1, 3, 1, 1)
    std = torch.tensor(open_clip.get_model_preprocess_cfg(model)["std"]).view(1, 3, 1, 1)
    for i, rgb in enumerate(_frames(3)):
        # the network: onnxruntime vs torch on the same input, to 1e-4
        x = image_input(rgb, runtime.spec)
        with torch.no_grad():
            want = model.encode_image((torch.from_numpy(x) - mean) / std).numpy()[0]
        got = runtime.raw_output(rgb)
        assert np.abs(got - want).max() <= 1e-4
        # our numpy preprocessing vs open_clip's PIL transforms: the same image to ~1 level
        from PIL import Image

        ref = preprocess(Image.fromarray(rgb)).unsqueeze(0)
        ours = (torch.from_numpy(x) - mean) / std
        assert float((ours - ref).abs().mean()) < 0.01
        # the belief: PredictRoomTypes (softmax over the 19 prompts, top 3, their probabilities)
        belief = classifier.classify(Frame(seq=i, stamp_ns=5, rgb=rgb))
        assert belief.backend == "clip" and len(belief.rooms) == 3
        reference = torch_predict_room_types(model, preprocess, tok, rgb)
        assert [r.room for r in belief.rooms] == [room for room, _ in reference]
        for r, (_, p) in zip(belief.rooms, reference, strict=True):
            assert r.probability == pytest.approx(p, abs=2e-3)


def test_dot_similarity_is_the_pseudocodes_raw_product(tiny):
    runtime = OnnxRoomModel.load(tiny["out"], "clip", similarity="dot")
    rgb = _frames(1)[0]
    features = runtime.raw_output(rgb)
    with np.load(tiny["out"].with_suffix(".text.npz")) as data:
        text = data["features"]
    assert np.allclose(runtime.probabilities(rgb), softmax(text @ features), atol=1e-9)


def test_the_wrapped_checkpoint_form_exports_the_same_model(tiny, tmp_path):
    card = export_clip(tiny["wrapped"], tmp_path / "w.onnx", TINY_NAME, tiny["config"])
    rgb = _frames(1)[0]
    a = OnnxRoomModel.load(tiny["out"], "clip").raw_output(rgb)
    b = OnnxRoomModel.load(tmp_path / "w.onnx", "clip").raw_output(rgb)
    assert np.abs(a - b).max() <= 1e-6 and card["parity_max_abs"] <= 1e-4


def test_bad_checkpoints_are_one_clear_error(tiny, tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(ClipExportError, match="not a"):
        export_clip(junk, tmp_path / "a.onnx", TINY_NAME, tiny["config"])
    with pytest.raises(ClipExportError, match="no such file"):
        export_clip(tmp_path / "missing.pt", tmp_path / "a.onnx", TINY_NAME, tiny["config"])
    with pytest.raises(ClipExportError, match="unknown open_clip model"):
        export_clip(tiny["plain"], tmp_path / "a.onnx", "no-such-model")
    # a checkpoint of another architecture
    other = tmp_path / "other.pt"
    torch.save({"visual.proj": torch.zeros(3, 3)}, other)
    with pytest.raises(ClipExportError, match="not a"):
        export_clip(other, tmp_path / "a.onnx", TINY_NAME, tiny["config"])


def test_tampered_or_missing_prompt_features_are_a_load_error(tiny, tmp_path):
    import shutil

    onnx_copy = tmp_path / "clip.onnx"
    shutil.copy(tiny["out"], onnx_copy)
    with pytest.raises(ModelLoadError, match="text features .* missing"):
        OnnxRoomModel.load(onnx_copy, "clip")
    np.savez(tmp_path / "clip.text.npz", features=np.zeros((19, 32), np.float32), logit_scale=1.0)
    with pytest.raises(ModelLoadError, match="sha256"):
        OnnxRoomModel.load(onnx_copy, "clip")
    with pytest.raises(ModelLoadError, match="not a 'trained' one"):
        OnnxRoomModel.load(tiny["out"], "trained")


@pytest.mark.slow
def test_vit_b_32_exports_with_parity(tmp_path):
    """The paper's model (random weights: none can be downloaded here), end to end."""
    torch.manual_seed(0)
    model = open_clip.create_model("ViT-B-32", pretrained=None)
    ckpt = tmp_path / "vitb32.pt"
    torch.save(model.state_dict(), ckpt)
    del model
    card = export_clip(ckpt, tmp_path / "vitb32.onnx", "ViT-B-32")
    assert card["parity_max_abs"] <= 1e-4 and card["embed_dim"] == 512
    classifier = stages.build(
        StageKind.ROOMS, "clip", {"model_path": str(tmp_path / "vitb32.onnx")}
    )
    belief = classifier.classify(Frame(seq=0, rgb=_frames(1)[0]))
    assert len(belief.rooms) == 3 and all(r.room in GIBSON_ROOMS for r in belief.rooms)
