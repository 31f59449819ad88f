"""lrognav train: a few steps on a real cache, the run folder, resume, stops, clear errors."""

from __future__ import annotations

import csv
import json
import os
import signal

import pytest

torch = pytest.importorskip("torch")

from lrognav.cli import main  # noqa: E402
from lrognav.training import trainer  # noqa: E402
from lrognav.training.data import CacheDataset, ResumableSampler  # noqa: E402

FAST = ["--batch-size", "4", "--no-progress", "--threads", "1", "--val-samples", "4"]


def train_args(cache_dir, out, config="tiny", steps=4, *extra):
    return [
        "train",
        "--config",
        config,
        "--data",
        str(cache_dir),
        "--val-data",
        str(cache_dir),
        "--out",
        str(out),
        "--steps",
        str(steps),
        "--val-every",
        "2",
        "--log-every",
        "1",
        *FAST,
        *extra,
    ]


def read_log(run):
    with (run / "train_log.csv").open() as f:
        return list(csv.DictReader(f))


def test_schedule_and_sampler():
    assert trainer.milestones(30) == [10, 20]
    lrs = [trainer.learning_rate(1e-3, s, 30) for s in (0, 9, 10, 19, 20, 29)]
    assert lrs == pytest.approx([1e-3, 1e-3, 1e-4, 1e-4, 1e-5, 1e-5])
    data = list(range(23))
    full = ResumableSampler(data, batch_size=4, seed=5)
    full.set_epoch(3)
    order = list(full)
    assert len(order) == 20 and full.batches_per_epoch == 5
    part = ResumableSampler(data, batch_size=4, seed=5)
    part.set_epoch(3)
    part.start_batch = 2
    assert list(part) == order[8:] and len(part) == 12
    part.set_epoch(4)
    part.start_batch = 0
    assert list(part) != order  # another epoch, another order


def test_examples_depend_on_seed_epoch_index(cache_dir):
    from lrognav.learning.cache import TrainingCache

    cache = TrainingCache(cache_dir)
    a, b = CacheDataset(cache, seed=1), CacheDataset(cache, seed=1)
    targets = [int(a[i]["target_index"]) for i in range(8)]
    assert targets == [int(b[i]["target_index"]) for i in range(8)]
    b.set_epoch(1)
    beliefs = [a[i]["room_weight"] for i in range(8)], [b[i]["room_weight"] for i in range(8)]
    assert any(not torch.equal(x, y) for x, y in zip(*beliefs, strict=True))
    assert a[0]["map"].shape[0] == 17 and a[0]["target_index"].dim() == 0
    assert a[0]["labels/loss_mask"].dtype == torch.bool


def test_train_writes_run_folder_and_resumes(cache_dir, tmp_path):
    run = tmp_path / "run"
    assert main(train_args(cache_dir, run, "tiny", 4)) == 0
    for name in ("last.pt", "best.pt", "train_log.csv", "loss_curves.png", "run.json"):
        assert (run / name).is_file(), name
    info = json.loads((run / "run.json").read_text())
    assert info["status"] == "finished" and info["steps_done"] == 4 and info["seed"] == 0
    assert info["config_name"] == "tiny" and info["config_hash"]
    assert info["dataset_meta"]["examples"] == 16
    assert info["dataset_meta"]["config_hashes"] and info["training_commit"]
    rows = read_log(run)
    assert [int(r["step"]) for r in rows] == [1, 2, 3, 4]
    assert {"train_total", "val_total", "samples_per_s", "wall_s", "lr"} <= set(rows[0])
    terms = [k[len("train_") :] for k in rows[0] if k.startswith("train_") and k != "train_total"]
    assert terms and all(f"val_{t}" in rows[0] for t in terms)
    assert rows[1]["val_total"] and not rows[0]["val_total"]  # validation every 2 steps
    ckpt = torch.load(run / "last.pt", weights_only=False)
    for key in (
        "model",
        "config",
        "input_spec",
        "optimizer",
        "scheduler",
        "step",
        "best_val",
        "dataset_meta",
        "training_commit",
    ):
        assert key in ckpt, key
    assert ckpt["step"] == 4 and ckpt["scheduler"]["milestones"] == [1, 3]
    best = torch.load(run / "best.pt", weights_only=False)
    assert best["best_val"] == pytest.approx(
        min(float(r["val_total"]) for r in rows if r["val_total"]), rel=1e-5
    )

    # The same command with more steps resumes at step 4.
    assert main(train_args(cache_dir, run, "tiny", 6)) == 0
    info = json.loads((run / "run.json").read_text())
    assert info["resumed_from_step"] == 4 and info["steps_done"] == 6
    assert [int(r["step"]) for r in read_log(run)] == [1, 2, 3, 4, 5, 6]
    assert torch.load(run / "last.pt", weights_only=False)["step"] == 6


def test_resume_is_exact(cache_dir, tmp_path):
    """Stopping after 2 steps and resuming gives the weights of an uninterrupted run."""
    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    assert main(train_args(cache_dir, straight, "tiny", 4)) == 0
    assert main(train_args(cache_dir, resumed, "tiny", 4, "--max-minutes", "1e-9")) == 0
    stopped = torch.load(resumed / "last.pt", weights_only=False)
    assert stopped["step"] == 1
    assert json.loads((resumed / "run.json").read_text())["status"].startswith("stopped")
    assert main(train_args(cache_dir, resumed, "tiny", 4)) == 0
    a = torch.load(straight / "last.pt", weights_only=False)["model"]
    b = torch.load(resumed / "last.pt", weights_only=False)["model"]
    for k in a:
        assert torch.allclose(a[k].float(), b[k].float(), atol=1e-6), k


def test_sigterm_checkpoints(cache_dir, tmp_path, monkeypatch):
    api = trainer.models_api()
    real_loss = api.loss_for
    calls = {"n": 0}

    def loss_then_term(outputs, labels, config):
        calls["n"] += 1
        if calls["n"] == 2:
            os.kill(os.getpid(), signal.SIGTERM)
        return real_loss(outputs, labels, config)

    api.loss_for = loss_then_term
    monkeypatch.setattr(trainer, "models_api", lambda: api)
    run = tmp_path / "run"
    args = train_args(cache_dir, run, "tiny", 50)
    args[args.index("--val-data") : args.index("--val-data") + 2] = []
    # what the handlers were before (a shell's background job starts with SIGINT ignored)
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    assert main(args) == 128 + signal.SIGTERM
    info = json.loads((run / "run.json").read_text())
    assert info["status"] == "stopped (signal SIGTERM)" and info["steps_done"] == 2
    assert torch.load(run / "last.pt", weights_only=False)["step"] == 2
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before


def test_poni_trains(cache_dir, tmp_path):
    run = tmp_path / "poni"
    assert main(train_args(cache_dir, run, "poni", 2)) == 0
    info = json.loads((run / "run.json").read_text())
    assert info["config"]["architecture"] == "unet" and info["steps_done"] == 2


def test_clear_errors(cache_dir, tmp_path, capsys):
    run = tmp_path / "run"
    assert main(train_args(cache_dir, run, "tiny", 1)) == 0
    capsys.readouterr()
    assert main(train_args(cache_dir, run, "poni", 2)) == 2
    err = capsys.readouterr().err
    assert "lrognav train: error:" in err and "checkpoint of config 'tiny'" in err
    assert len(err.strip().splitlines()) == 1
    assert main(train_args(cache_dir, tmp_path / "x", "huge", 1)) == 2
    assert "unknown config 'huge'" in capsys.readouterr().err
    assert main(train_args(tmp_path / "missing", tmp_path / "x", "tiny", 1)) == 2
    assert "is not a folder" in capsys.readouterr().err
    assert main(train_args(tmp_path, tmp_path / "x", "tiny", 1)) == 2
    assert "training cache" in capsys.readouterr().err
    assert main(train_args(cache_dir, tmp_path / "x", "tiny", 1, "--batch-size", "64")) == 2
    assert "fewer than one batch" in capsys.readouterr().err


def test_clip_tables_come_from_a_file(cache_dir, tmp_path, capsys):
    import numpy as np

    run = tmp_path / "clip"
    args = train_args(cache_dir, run, "tiny", 1, "--set", "embedding_table=clip")
    assert main(args) == 2
    assert "--text-embeddings" in capsys.readouterr().err
    rng = np.random.default_rng(0)
    npz = tmp_path / "text.npz"
    np.savez(npz, rooms=rng.normal(size=(20, 512)), objects=rng.normal(size=(15, 512)))
    assert main([*args, "--text-embeddings", str(npz)]) == 0
    state = torch.load(run / "last.pt", weights_only=False)["model"]
    rooms = next(v for k, v in state.items() if k.endswith("room_table"))
    assert torch.allclose(rooms, torch.from_numpy(np.load(npz)["rooms"]).float())
    info = json.loads((run / "run.json").read_text())
    assert info["text_embeddings"]["dim"] == 512
    learned = train_args(cache_dir, tmp_path / "learned", "tiny", 1, "--text-embeddings", str(npz))
    assert main(learned) == 2
    assert "learns its tables" in capsys.readouterr().err


def test_init_starts_from_another_runs_weights(cache_dir, tmp_path, capsys):
    first = tmp_path / "first"
    assert main(train_args(cache_dir, first, "tiny", 2, "--set", 'loss_pixels="mapped"')) == 0
    start = torch.load(first / "last.pt", weights_only=False)["model"]
    # One step at lr 1e-12 leaves the weights where --init put them.
    second = tmp_path / "second"
    args = train_args(cache_dir, second, "tiny", 1, "--init", str(first / "last.pt"))
    assert main([*args, "--lr", "1e-12"]) == 0
    info = json.loads((second / "run.json").read_text())
    assert info["init_from"]["step"] == 2 and info["init_from"]["loss_pixels"] == "mapped"
    assert info["config"]["loss_pixels"] == "balanced"
    rows = read_log(second)
    assert "val_object_l1_frontier" in rows[0] and rows[0]["val_object_l1_frontier"]
    after = torch.load(second / "last.pt", weights_only=False)["model"]
    key = next(k for k, v in start.items() if v.is_floating_point() and v.numel() > 100)
    assert torch.allclose(start[key], after[key], atol=1e-6)
    capsys.readouterr()
    # A network of another shape is refused in one line.
    assert (
        main(train_args(cache_dir, tmp_path / "x", "poni", 1, "--init", str(first / "last.pt")))
        == 2
    )
    err = capsys.readouterr().err
    assert "--init" in err and "they differ" in err and len(err.strip().splitlines()) == 1


def test_a_measured_room_confusion_reaches_the_training_beliefs(cache_dir, tmp_path):
    import json

    import numpy as np

    from lrognav.inference.rooms import measured_confusion
    from lrognav.training.trainer import TrainError, open_cache

    counts = np.eye(19, 20, k=1)  # every room read as the next one (the last as "none")
    path = tmp_path / "rooms.json"
    path.write_text(json.dumps({"confusion": counts.tolist()}))
    cache = open_cache(cache_dir, "training cache", path)
    np.testing.assert_array_equal(cache.confusion.matrix[:18], measured_confusion(counts)[:18])
    assert cache.confusion.matrix[0, 1] == 1.0
    with pytest.raises(TrainError, match="room confusion file"):
        open_cache(cache_dir, "training cache", tmp_path / "missing.json")
