"""RedNet: the published checkpoint formats load tensor for tensor (files of the same format with
random weights, written here), wrong files are one clear error, our own checkpoints round-trip,
and the small config is what the trainer and the shipped-model budget need."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")

from lrognav.categories import LABEL_NONE, LABEL_OFFSET, object_index  # noqa: E402
from lrognav.models.rednet import (  # noqa: E402
    N_LABELS,
    RedNet,
    RedNetCheckpointError,
    RedNetSegmenter,
    deep_supervision_loss,
    load_rednet,
    onnx_size_estimate_mb,
    rednet_config,
    same_weights,
    save_checkpoint,
)

torch.set_num_threads(1)
PONI_HEADS = ("final_deconv", "out5_conv", "out4_conv", "out3_conv", "out2_conv")


def _randomise(net: torch.nn.Module, seed: int) -> None:
    """Weights and BatchNorm statistics all different from a fresh network's."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, t in net.state_dict().items():
            if name.endswith("num_batches_tracked"):
                t.fill_(int(torch.randint(1, 1000, (1,), generator=g)))
            elif name.endswith("running_var"):
                t.copy_(torch.rand(t.shape, generator=g) + 0.5)
            else:
                t.copy_(torch.randn(t.shape, generator=g) * 0.05)


def _semexp_name(key: str) -> str:
    """Our name -> the name PONI's / SemExp-derived files use (DataParallel, renamed heads)."""
    for head in PONI_HEADS:
        if key.startswith(head + "."):
            key = head + "_custom" + key[len(head) :]
    return "module." + key


@pytest.fixture(scope="module")
def published() -> RedNet:
    """The published architecture with PONI's 29 MP3D classes and random weights."""
    net = RedNet(rednet_config("published", num_classes=29, class_map="thda29"))
    _randomise(net, 1)
    return net.eval()


def test_a_poni_semexp_checkpoint_loads_every_tensor(published, tmp_path):
    state = {_semexp_name(k): v.clone() for k, v in published.state_dict().items()}
    assert len(state) == 928  # what PONI's rednet_semmap_mp3d file holds
    path = tmp_path / "rednet_semmap_mp3d_40.pth"
    torch.save({"model_state": state, "epoch": 12, "iter": 3456}, path)

    net, info = load_rednet(path)
    assert info["format"] == "semexp" and info["tensors"] == 928 and info["epoch"] == 12
    assert net.config.num_classes == 29 and net.config.class_map == "thda29"
    loaded = net.state_dict()
    assert set(loaded) == set(published.state_dict())
    for key, value in published.state_dict().items():
        assert torch.equal(loaded[key], value), key
    x, d = torch.randn(1, 3, 64, 96), torch.randn(1, 1, 64, 96)
    with torch.no_grad():
        assert torch.equal(net.eval()(x, d), published(x, d))
    labels = net.config.labels()
    assert labels[1] == LABEL_OFFSET + object_index("chair")
    assert labels[6] == LABEL_OFFSET + object_index("couch")
    assert labels[0] == labels[2] == LABEL_NONE  # background, MP3D "table"


def test_the_original_rednet_checkpoint_loads_without_step_counters(published, tmp_path):
    """JindongJiang/RedNet's save_ckpt format: ``state_dict`` (37 SUN RGB-D classes), written by
    torch 0.4 (no BatchNorm ``num_batches_tracked``), with an optimizer state beside it."""
    state = {
        k: v.clone()
        for k, v in published.state_dict().items()
        if not k.endswith("num_batches_tracked")
    }
    g = torch.Generator().manual_seed(2)
    for head in PONI_HEADS:  # the same body with 37-class heads
        w = state[f"{head}.weight"]
        shape = (w.shape[0], 37, *w.shape[2:]) if head == "final_deconv" else (37, *w.shape[1:])
        state[f"{head}.weight"] = torch.randn(shape, generator=g)
        state[f"{head}.bias"] = torch.randn(37, generator=g)
    path = tmp_path / "rednet_ckpt.pth"
    torch.save(
        {"global_step": 5, "epoch": 1.5, "state_dict": state, "optimizer": {"state": {}}}, path
    )
    net, info = load_rednet(path)
    assert info["format"] == "original" and info["tensors"] == len(state) == 775
    assert net.config.num_classes == 37 and net.config.class_map == "sunrgbd37"
    loaded = net.state_dict()
    for key, value in state.items():
        assert torch.equal(loaded[key], value), key
    assert net.config.labels()[4] == LABEL_OFFSET + object_index("chair")


def test_wrong_files_are_one_clear_error(published, tmp_path):
    text = tmp_path / "notes.pth"
    text.write_text("not a checkpoint")
    with pytest.raises(RedNetCheckpointError, match="notes.pth: not a torch checkpoint"):
        load_rednet(text)
    with pytest.raises(RedNetCheckpointError, match="no such file"):
        load_rednet(tmp_path / "absent.pth")

    other = tmp_path / "other.pth"
    torch.save({"weights": {"a": 1}, "epoch": 1}, other)
    with pytest.raises(RedNetCheckpointError, match="has no weights: expected a 'model_state'"):
        load_rednet(other)

    state = {_semexp_name(k): v for k, v in published.state_dict().items()}
    del state["module.layer3_d.2.conv2.weight"]
    state["module.extra_head.weight"] = torch.zeros(3)
    partial = tmp_path / "partial.pth"
    torch.save({"model_state": state}, partial)
    with pytest.raises(RedNetCheckpointError) as err:
        load_rednet(partial)
    message = str(err.value)
    assert "1 missing (layer3_d.2.conv2.weight)" in message
    assert "1 unexpected (extra_head.weight)" in message
    assert "\n" not in message

    small = RedNet(rednet_config("small"))
    wrong = tmp_path / "small_as_semexp.pth"
    torch.save({"model_state": small.state_dict()}, wrong)
    with pytest.raises(RedNetCheckpointError, match="do not fit RedNet config 'published'"):
        load_rednet(wrong)

    reshaped = {_semexp_name(k): v for k, v in published.state_dict().items()}
    reshaped["module.layer1.0.conv2.weight"] = torch.zeros(64, 64, 1, 1)
    reshaped_path = tmp_path / "reshaped.pth"
    torch.save({"model_state": reshaped}, reshaped_path)
    with pytest.raises(RedNetCheckpointError, match=r"1 tensors have the wrong shape .*conv2"):
        load_rednet(reshaped_path)

    odd = {_semexp_name(k): v for k, v in published.state_dict().items()}
    odd["module.final_deconv_custom.weight"] = torch.zeros(64, 23, 2, 2)
    odd_path = tmp_path / "odd.pth"
    torch.save({"model_state": odd}, odd_path)
    with pytest.raises(RedNetCheckpointError, match="no class map for 23 classes"):
        load_rednet(odd_path)


def test_our_checkpoint_round_trips_with_its_config(tmp_path):
    net = RedNet(rednet_config("small"))
    _randomise(net, 3)
    path = save_checkpoint(tmp_path / "c.pt", net, step=17)
    back, info = load_rednet(path)
    assert info["format"] == "ours" and info["meta"]["step"] == 17
    assert back.config == net.config
    for key, value in net.state_dict().items():
        assert torch.equal(back.state_dict()[key], value), key


def test_the_small_config_fits_the_budget_and_trains_with_side_outputs():
    cfg = rednet_config("small")
    net = RedNet(cfg)
    assert cfg.num_classes == N_LABELS == 16
    assert onnx_size_estimate_mb(net) < 15.0  # shipped models are at most 15 MB
    model = RedNetSegmenter(net).train()
    h, w = cfg.input_height, cfg.input_width
    rgb = torch.rand(2, 3, h, w) * 255
    depth = torch.rand(2, 1, h, w) * 5
    outs = model.forward_train(rgb, depth)
    assert [tuple(o.shape[-2:]) for o in outs] == [
        (h, w),
        (h // 16, w // 16),
        (h // 8, w // 8),
        (h // 4, w // 4),
        (h // 2, w // 2),
    ]
    labels = torch.randint(0, N_LABELS, (2, h, w))
    loss = deep_supervision_loss(outs, labels)
    loss.backward()
    assert torch.isfinite(loss) and net.conv1_d.weight.grad.abs().sum() > 0
    model.eval()
    with torch.no_grad():
        assert model(rgb, depth).shape == (2, N_LABELS, h, w)


def test_weights_move_to_the_camera_width_config_and_nowhere_else():
    small, wide = rednet_config("small-height"), rednet_config("small-height-160")
    assert (wide.input_width, wide.input_height) == (160, 128)
    assert same_weights(small, wide) and same_weights(wide, small)
    assert not same_weights(rednet_config("small"), wide)  # no height channel: other conv1_d
    net = RedNet(small)
    _randomise(net, 5)
    moved = RedNet(wide)
    moved.load_state_dict(net.state_dict())
    for key, value in net.state_dict().items():
        assert torch.equal(moved.state_dict()[key], value), key
    rgb, depth = torch.rand(1, 3, 128, 160) * 255, torch.rand(1, 1, 128, 160) * 5
    with torch.no_grad():
        logits = RedNetSegmenter(moved).eval()(rgb, depth)
        fresh = RedNetSegmenter(RedNet(wide)).eval()(rgb, depth)
    assert logits.shape == (1, N_LABELS, 128, 160)
    assert not torch.allclose(logits, fresh)


def test_configs_reject_what_cannot_run():
    with pytest.raises(ValueError, match="multiple of 32"):
        rednet_config("small", input_height=120)
    with pytest.raises(ValueError, match="class map 'thda29' has 29 channels"):
        rednet_config("small", class_map="thda29")
    with pytest.raises(ValueError, match="unknown RedNet config"):
        rednet_config("huge")
