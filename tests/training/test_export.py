"""lrognav export: ONNX with the model card, embeddings beside it, parity on real samples."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
onnx = pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")

from lrognav.categories import GIBSON_OBJECTS, GIBSON_ROOMS, OBJECT_MAP_CHANNELS  # noqa: E402
from lrognav.cli import main  # noqa: E402
from lrognav.inference.inputs import INPUT_NAMES  # noqa: E402
from lrognav.training.export import CARD_KEY, EVALUATION_BEGIN, EVALUATION_END  # noqa: E402


@pytest.fixture(scope="module")
def runs(cache_dir, tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    out = {}
    for config in ("tiny", "poni"):
        run = root / config
        args = ["train", "--config", config, "--data", str(cache_dir), "--out", str(run)]
        args += ["--val-data", str(cache_dir), "--steps", "2", "--val-every", "2"]
        args += ["--batch-size", "4", "--no-progress", "--val-samples", "4", "--threads", "1"]
        assert main(args) == 0
        out[config] = run
    return out


def card_of(path):
    proto = onnx.load(str(path))
    meta = {p.key: p.value for p in proto.metadata_props}
    return json.loads(meta[CARD_KEY])


@pytest.mark.parametrize("config,method", [("tiny", "lrognav"), ("poni", "poni")])
def test_export_card_embeddings_parity(runs, cache_dir, tmp_path, capsys, config, method):
    model = tmp_path / "model.onnx"
    ckpt = runs[config] / "best.pt"
    assert main(["export", str(ckpt), "--out", str(model), "--val-data", str(cache_dir)]) == 0
    printed = capsys.readouterr().out
    assert "parity: max abs diff" in printed
    card = card_of(model)
    assert card["method"] == method and card["config_name"] == config
    assert card["objects"] == list(GIBSON_OBJECTS) and card["rooms"] == list(GIBSON_ROOMS)
    assert card["channel_names"] == list(OBJECT_MAP_CHANNELS)
    assert card["steps"] == 2 and card["val_losses"]["total"] > 0
    assert card["training_commit"] and card["dataset_config_hash"]
    for key in ("config", "input_spec", "outputs", "o2r_negative"):
        assert key in card, key
    assert card["parity"]["max_abs_diff"] <= 1e-4 and card["parity"]["examples"] == 8
    assert "sha256" not in card

    session = ort.InferenceSession(str(model), providers=["CPUExecutionProvider"])
    names = [i.name for i in session.get_inputs()]
    assert set(names) <= set(INPUT_NAMES) and "map" in names
    assert [o.name for o in session.get_outputs()] == card["outputs"]
    s = card["input_spec"]["input_size_cells"]
    feed = {}
    for i in session.get_inputs():
        shape = [3 if isinstance(d, str) else d for d in i.shape]  # dynamic batch of 3
        dtype = np.int64 if "int64" in i.type else np.float32
        feed[i.name] = np.zeros(shape, dtype)
    outs = session.run(None, feed)
    assert outs[0].shape[0] == 3 and outs[0].shape[-1] == s

    # The runtime's loader accepts it and runs a real example.
    from lrognav.inference.onnx_model import OnnxPotentialModel
    from lrognav.learning.cache import TrainingCache

    loaded = OnnxPotentialModel.load(model, threads=1)
    example, _ = TrainingCache(cache_dir).example(0, np.random.default_rng(0))
    potentials = loaded.run(example)
    assert potentials["object"].shape == (15, s, s) and loaded.method == method
    assert np.asarray(card["o2r_score"]).shape == (15, 19)

    md = (tmp_path / "model.md").read_text()
    assert hashlib.sha256(model.read_bytes()).hexdigest() in md
    assert "## Evaluation" in md and "parity" in md.lower()
    assert md.index(EVALUATION_BEGIN) < md.index(EVALUATION_END)
    npz = tmp_path / "model.embeddings.npz"
    if config == "tiny":
        tables = np.load(npz)
        assert tables["rooms"].shape[0] == len(GIBSON_ROOMS) + 1
        assert tables["objects"].shape[0] == len(GIBSON_OBJECTS)
    else:
        assert not npz.exists()


def test_export_falls_back_to_the_runs_cache(runs, tmp_path):
    assert main(["export", str(runs["poni"] / "last.pt"), "--out", str(tmp_path / "m.onnx")]) == 0
    assert card_of(tmp_path / "m.onnx")["method"] == "poni"


def test_export_errors(runs, cache_dir, tmp_path, capsys):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    assert main(["export", str(bad), "--out", str(tmp_path / "m.onnx")]) == 2
    assert "cannot read checkpoint" in capsys.readouterr().err
    assert main(["export", str(tmp_path / "none.pt"), "--out", str(tmp_path / "m.onnx")]) == 2
    assert "no checkpoint" in capsys.readouterr().err
    # Weights of one config under another config's name.
    tiny = torch.load(runs["tiny"] / "last.pt", weights_only=False)
    poni = torch.load(runs["poni"] / "last.pt", weights_only=False)
    tiny["config"] = poni["config"]
    mixed = tmp_path / "mixed.pt"
    torch.save(tiny, mixed)
    assert main(["export", str(mixed), "--out", str(tmp_path / "m.onnx")]) == 2
    err = capsys.readouterr().err
    assert "weights do not fit" in err and len(err.strip().splitlines()) == 1
    missing = tmp_path / "nowhere"
    args = ["export", str(runs["poni"] / "last.pt"), "--out", str(tmp_path / "m.onnx")]
    assert main([*args, "--val-data", str(missing)]) == 2
    assert "is not a folder" in capsys.readouterr().err
    assert not (tmp_path / "m.onnx").exists()


def test_export_of_a_token_ablation(cache_dir, tmp_path):
    run = tmp_path / "run"
    args = ["train", "--config", "tiny", "--ablation", "tokens-target", "--data", str(cache_dir)]
    args += ["--out", str(run), "--steps", "1", "--batch-size", "4", "--threads", "1"]
    assert main([*args, "--no-progress"]) == 0
    model = tmp_path / "m.onnx"
    assert main(["export", str(run / "last.pt"), "--out", str(model), "--parity-samples", "2"]) == 0
    card = card_of(model)
    assert card["config_name"] == "tiny+tokens-target" and card["ablation"] == "tokens-target"
    assert card["method"] == "lrognav" and card["parity"]["examples"] == 2
    tables = np.load(tmp_path / "m.embeddings.npz")
    assert set(tables.files) == {"objects"} and tables["objects"].shape[0] == len(GIBSON_OBJECTS)


def test_tiny_rooms_trains_exports_and_reads_its_room_map(cache_dir, tmp_path):
    run = tmp_path / "run"
    args = ["train", "--config", "tiny-rooms", "--data", str(cache_dir), "--out", str(run)]
    args += ["--val-data", str(cache_dir), "--val-samples", "4", "--val-every", "2"]
    args += ["--steps", "2", "--batch-size", "4", "--threads", "1", "--no-progress"]
    assert main(args) == 0
    assert "val_o2r_l1_room" in (run / "train_log.csv").read_text().splitlines()[0]
    model = tmp_path / "m.onnx"
    assert main(["export", str(run / "last.pt"), "--out", str(model), "--parity-samples", "2"]) == 0
    card = card_of(model)
    assert card["config"]["room_map"] and card["parity"]["max_abs_diff"] <= 1e-4

    from lrognav.inference.onnx_model import OnnxPotentialModel
    from lrognav.learning.cache import TrainingCache

    loaded = OnnxPotentialModel.load(model, threads=1)
    assert loaded.input_names[-1] == "room_map"
    cache = TrainingCache(cache_dir)
    rng = np.random.default_rng(3)
    example, _ = cache.example(0, rng)
    assert example.room_map.any()
    with_rooms = loaded.run(example)["o2r"]
    import dataclasses

    blind = loaded.run(dataclasses.replace(example, room_map=np.zeros_like(example.room_map)))
    assert np.abs(with_rooms - blind["o2r"]).max() > 0  # the exported graph reads the room map
