"""Network shapes, the channel-wise PE, the multimodal tokens, ablations and ONNX parity."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from lrognav.inference.inputs import (  # noqa: E402
    HEAD_CHANNELS,
    INPUT_NAMES,
    N_MAP_CHANNELS,
    TOKEN_INPUT_NAMES,
)
from lrognav.models import ABLATIONS, CONFIGS, build_model, model_config  # noqa: E402
from lrognav.models.config import TOKENS  # noqa: E402
from lrognav.training.export import export_goal_predictor  # noqa: E402

from .helpers import random_inputs  # noqa: E402

torch.set_num_threads(1)


def build(config, seed: int = 0):
    torch.manual_seed(seed)
    return build_model(config).eval()


def run(model, inputs):
    with torch.no_grad():
        return model(**inputs)


def check_outputs(model, out, batch: int) -> None:
    cfg = model.config
    s = cfg.input_size_cells
    assert tuple(out) == model.output_names == cfg.head_names
    for name in cfg.decoders:
        assert out[name].shape == (batch, HEAD_CHANNELS[name], s, s)
        assert out[name].dtype == torch.float32
        signed = name == "o2r" and cfg.o2r_negative
        assert out[name].min() >= (-1.0 if signed else 0.0) and out[name].max() <= 1.0
        if cfg.architecture == "swin":
            sigma = out[f"{name}_log_sigma"]
            assert sigma.shape == (batch, 2 * HEAD_CHANNELS[name], s, s)
            assert sigma.abs().max() <= cfg.log_sigma_bound
        else:
            assert f"{name}_log_sigma" not in out


@pytest.mark.parametrize("name", ["tiny", "poni", "lrog-unet"])
def test_output_shapes(name):
    model = build(CONFIGS[name])
    assert model.config is CONFIGS[name]
    check_outputs(model, run(model, random_inputs(model.config, 2)), 2)


def test_base_output_shapes():
    # The paper's Swin-B widths at 384 x 384: about 10 s on one loaded CPU core.
    model = build(CONFIGS["base"])
    check_outputs(model, run(model, random_inputs(model.config, 1)), 1)


def test_wrong_map_shape_is_refused():
    model = build(CONFIGS["tiny"])
    inputs = random_inputs(model.config, 1)
    inputs["map"] = inputs["map"][:, :, :48, :48]
    with pytest.raises(ValueError, match=r"map must be \(B, 17, 96, 96\)"):
        model(**inputs)


# ---- channel-wise PE ------------------------------------------------------------------------
def test_channel_pe_differs_per_channel_and_marks_the_channels_a_patch_holds():
    model = build(CONFIGS["tiny"])
    embed = model.patch_embed
    rows = embed.channel_embeddings().detach()
    assert rows.shape == (N_MAP_CHANNELS, model.config.embed_dim)
    distance = torch.cdist(rows, rows) + torch.eye(N_MAP_CHANNELS)
    assert distance.min() > 1e-3  # every channel has its own vector
    # With the patch conv silenced, a token is exactly its channel PE: the occupancy-weighted
    # sum of the channel vectors.
    with torch.no_grad():
        embed.depthwise.weight.zero_()
        embed.depthwise.bias.zero_()
        embed.pointwise.weight.zero_()
        embed.pointwise.bias.zero_()
    s = model.config.input_size_cells

    def tokens_of(channel: int) -> torch.Tensor:
        x = torch.zeros(1, N_MAP_CHANNELS, s, s)
        x[0, channel] = 1.0
        x[0, 5, :2, :4] = 1.0  # half of the first patch also holds channel 5
        with torch.no_grad():
            return embed(x)[0]

    k, j = 3, 9
    tk, tj = tokens_of(k), tokens_of(j)
    assert torch.allclose(tk[1], rows[k], atol=1e-6)
    assert torch.allclose(tk[0], rows[k] + 0.5 * rows[5], atol=1e-6)
    assert not torch.allclose(tk[1], tj[1], atol=1e-3)


def test_channel_only_maps_give_different_predictions():
    model = build(CONFIGS["tiny"])
    base = random_inputs(model.config, 1)
    s = model.config.input_size_cells
    outs = []
    for channel in (3, 9):
        x = torch.zeros(1, N_MAP_CHANNELS, s, s)
        x[0, channel] = 1.0
        outs.append(run(model, {**base, "map": x})["object"])
    assert (outs[0] - outs[1]).abs().max() > 1e-4


# ---- multimodal tokens ----------------------------------------------------------------------
def test_modal_type_embeddings_differ_per_modality():
    model = build(CONFIGS["tiny"])
    tokens = model.token_embed
    rows = tokens.modal_type.detach()
    assert rows.shape == (len(TOKENS), model.config.embed_dim)
    assert (torch.cdist(rows, rows) + torch.eye(len(TOKENS))).min() > 1e-3
    # Content silenced, each token is its modality's row: they differ by modality alone.
    with torch.no_grad():
        for p in tokens.parameters():
            if p is not tokens.modal_type:
                p.zero_()
        inputs = random_inputs(model.config, 2)
        t = tokens(*(inputs[n] for n in TOKEN_INPUT_NAMES))
    assert t.shape == (2, len(TOKENS), model.config.embed_dim)
    assert torch.allclose(t[0], rows) and torch.allclose(t[1], rows)


def test_tokens_follow_eq_xt():
    cfg = model_config("tiny", "tokens-all", modal_type_embedding=False)
    model = build(cfg)
    te = model.token_embed
    inputs = random_inputs(cfg, 2)
    with torch.no_grad():
        t = te(*(inputs[n] for n in TOKEN_INPUT_NAMES))
        rooms = te.room_rows[inputs["room_index"]] * inputs["room_weight"][..., None]
        assert torch.allclose(t[:, 0], te.text_proj(rooms.sum(1) / 3), atol=1e-6)
        llm = te.room_rows[inputs["llm_room_index"]] * inputs["llm_room_weight"][..., None]
        assert torch.allclose(t[:, 1], te.text_proj(llm.mean(1)), atol=1e-6)
        target = te.object_rows[inputs["target_index"]]
        assert torch.allclose(t[:, 2], te.text_proj(target), atol=1e-6)


def test_room_index_changes_the_outputs_when_tokens_are_on():
    model = build(CONFIGS["tiny"])
    inputs = random_inputs(model.config, 2)
    a = run(model, inputs)
    b = run(model, {**inputs, "room_index": (inputs["room_index"] + 1) % 20})
    for name in model.output_names[:3]:
        assert (a[name] - b[name]).abs().max() > 1e-6, name


def test_tokens_off_outputs_do_not_depend_on_token_inputs():
    model = build(model_config("tiny", "tokens-none"))
    assert model.token_embed is None
    a = random_inputs(model.config, 2, seed=0)
    b = random_inputs(model.config, 2, seed=1)
    b["map"] = a["map"]
    out_a, out_b = run(model, a), run(model, b)
    for name in model.output_names:
        assert torch.equal(out_a[name], out_b[name]), name


def test_clip_table_is_frozen_and_set_from_outside():
    cfg = model_config("tiny", embedding_table="clip")
    model = build(cfg)
    te = model.token_embed
    assert te.room_table.shape == (20, 512) and not te.room_table.requires_grad
    assert all(p.shape != te.room_table.shape for p in model.parameters())
    g = torch.Generator().manual_seed(3)
    rooms, objects = torch.randn(20, 512, generator=g), torch.randn(15, 512, generator=g)
    inputs = random_inputs(cfg, 1)
    before = run(model, inputs)["object"]
    model.set_text_embeddings(rooms, objects)
    assert torch.equal(te.room_table, rooms) and torch.equal(te.object_table, objects)
    assert (run(model, inputs)["object"] - before).abs().max() > 1e-6
    assert "token_embed.room_table" in model.state_dict()  # ships with the weights
    with pytest.raises(ValueError, match=r"\(20, 512\)"):
        model.set_text_embeddings(rooms[:19], objects)
    with pytest.raises(ValueError, match="learned"):
        build(CONFIGS["tiny"]).set_text_embeddings(rooms, objects)


# ---- ablations ------------------------------------------------------------------------------
@pytest.mark.parametrize("ablation", sorted(ABLATIONS))
def test_every_ablation_builds_and_runs(ablation):
    model = build(model_config("tiny", ablation))
    check_outputs(model, run(model, random_inputs(model.config, 1)), 1)


def test_ablation_switches_reach_the_network():
    assert build(model_config("tiny", "pe-absolute")).ape is not None
    assert build(CONFIGS["tiny"]).ape is None
    relative = build(model_config("tiny", "pe-relative"))
    assert not relative.patch_embed.channel_pe and relative.token_embed.modal_type is None
    block = relative.stages[0][0]
    assert block.attn.rel_pos_bias
    assert not build(model_config("tiny", "pe-channel")).stages[0][0].attn.rel_pos_bias
    assert build(model_config("tiny", "o2r-positive")).decoders["o2r"].activation == "sigmoid"


# ---- ONNX -----------------------------------------------------------------------------------
def export_and_compare(model, tmp_path, batch: int = 2) -> list[str]:
    ort = pytest.importorskip("onnxruntime")
    inputs = random_inputs(model.config, batch, seed=5)
    path = export_goal_predictor(model, tmp_path / f"{model.config.name}.onnx", inputs)
    outputs = list(model.output_names)
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert not model.training  # exported in eval mode, left as it was
    fed = [i.name for i in session.get_inputs()]
    assert [o.name for o in session.get_outputs()] == outputs
    for b in (batch, 1):  # the batch axis is dynamic
        got = session.run(None, {n: inputs[n][:b].numpy() for n in fed})
        want = run(model, {n: t[:b] for n, t in inputs.items()})
        for name, value in zip(outputs, got, strict=True):
            assert value.shape == tuple(want[name].shape)
            diff = np.abs(value - want[name].numpy()).max()
            assert diff <= 1e-4, (name, diff)
    return fed


def test_onnx_parity_tiny(tmp_path):
    model = build(CONFIGS["tiny"])
    # Untrained uncertainty heads are zero; give them weights so the parity check means something.
    with torch.no_grad():
        for decoder in model.decoders.values():
            decoder.sigma_head.weight.normal_(0.0, 0.5)
    # every input but the room map, which tiny does not read
    assert export_and_compare(model, tmp_path) == [n for n in INPUT_NAMES if n != "room_map"]


def test_onnx_parity_tiny_rooms_reads_the_room_map(tmp_path):
    config = model_config("tiny-rooms", input_size_cells=48)
    model = build(config)
    assert config.input_names == INPUT_NAMES
    assert export_and_compare(model, tmp_path) == list(INPUT_NAMES)
    # the room map changes the output: the network reads it
    inputs = random_inputs(config, 2)
    with torch.no_grad():
        a = model(**inputs)["o2r"]
        inputs["room_map"] = torch.zeros_like(inputs["room_map"])
        b = model(**inputs)["o2r"]
    assert (a - b).abs().max() > 1e-4


def test_room_map_config_keeps_older_hashes_and_needs_its_input():
    tiny = CONFIGS["tiny"]
    assert tiny.input_channels == N_MAP_CHANNELS
    rooms = CONFIGS["tiny-rooms"]
    assert rooms.input_channels == N_MAP_CHANNELS + 19
    assert rooms.config_hash() != tiny.config_hash()
    # a field added later is hashed only when set: a shipped card's config keeps its hash
    body = tiny.to_dict()
    del body["room_map"], body["o2r_loss_pixels"]
    assert type(tiny).from_dict(body).config_hash() == tiny.config_hash()
    model = build(model_config("tiny-rooms", input_size_cells=48))
    inputs = random_inputs(model.config, 1)
    del inputs["room_map"]
    with pytest.raises(ValueError, match="reads room_map"):
        model(**inputs)


def test_onnx_parity_poni(tmp_path):
    model = build(CONFIGS["poni"])
    # The UNet ignores the tokens; the exporter drops inputs a graph does not read.
    assert export_and_compare(model, tmp_path) == ["map"]


def test_onnx_parity_lrog_unet(tmp_path):
    assert export_and_compare(build(CONFIGS["lrog-unet"]), tmp_path) == ["map"]


@pytest.mark.parametrize(
    ("ablation", "fed"),
    [
        # learned APE, no relative bias, all tokens (tiny reads no room map)
        ("pe-absolute", [n for n in INPUT_NAMES if n != "room_map"]),
        ("tokens-distdir", ["map", "distance", "direction"]),  # the others are never read
    ],
)
def test_onnx_parity_clip_and_ablations(tmp_path, ablation, fed):
    config = model_config("tiny", ablation, input_size_cells=48, embedding_table="clip")
    model = build(config)
    g = torch.Generator().manual_seed(4)
    model.set_text_embeddings(torch.randn(20, 512, generator=g), torch.randn(15, 512, generator=g))
    assert export_and_compare(model, tmp_path) == fed


def test_onnx_without_tokens_reads_only_the_map(tmp_path):
    onnx = pytest.importorskip("onnx")
    model = build_model(model_config("tiny", "tokens-none", input_size_cells=48))
    model.train()
    path = export_goal_predictor(model, tmp_path / "m.onnx", random_inputs(model.config, 1))
    assert model.training  # export_goal_predictor puts the mode back
    graph = onnx.load(str(path)).graph
    assert [i.name for i in graph.input] == ["map"]
    assert [o.name for o in graph.output] == list(model.output_names)


def test_export_needs_every_input(tmp_path):
    model = build(CONFIGS["poni"])
    inputs = random_inputs(model.config, 1)
    del inputs["distance"]
    with pytest.raises(ValueError, match="distance"):
        export_goal_predictor(model, tmp_path / "m.onnx", inputs)


def test_unet_file_fits_15_mb():
    for name in ("poni", "lrog-unet"):
        n = sum(p.numel() for p in build(CONFIGS[name]).state_dict().values())
        assert n * 4 <= 15e6, name


# ---- checkpoints and modes --------------------------------------------------------------------
@pytest.mark.parametrize("name", ["tiny", "lrog-unet"])
def test_state_dict_round_trip(name):
    a = build(CONFIGS[name], seed=0)
    b = build(CONFIGS[name], seed=1)
    inputs = random_inputs(a.config, 1)
    assert not torch.equal(run(a, inputs)["object"], run(b, inputs)["object"])
    b.load_state_dict(a.state_dict())
    for name_, value in run(a, inputs).items():
        assert torch.equal(value, run(b, inputs)[name_]), name_


def test_drop_path_only_in_training():
    model = build(CONFIGS["tiny"])
    inputs = random_inputs(model.config, 4)
    assert torch.equal(run(model, inputs)["object"], run(model, inputs)["object"])
    model.train()
    torch.manual_seed(1)
    first = run(model, inputs)["object"]
    torch.manual_seed(2)
    assert not torch.equal(first, run(model, inputs)["object"])


# ---- each modality reaches the outputs, and only when switched on ------------------------------
def changed(inputs: dict, name: str) -> dict:
    """``inputs`` with the input of one modality replaced by other valid values."""
    out = dict(inputs)
    if name == "room_index":
        out[name] = (inputs[name] + 1) % 20
    elif name == "llm_room_index":
        out[name] = (inputs[name] + 1) % 19
    elif name == "target_index":
        out[name] = (inputs[name] + 1) % 15
    else:
        out[name] = inputs[name] * 0.5 + 0.25
    return out


MODALITY_INPUTS = {
    "rooms": ("room_index", "room_weight"),
    "llm": ("llm_room_index", "llm_room_weight"),
    "target": ("target_index",),
    "distance": ("distance",),
    "direction": ("direction",),
}


@pytest.mark.parametrize("modality", sorted(MODALITY_INPUTS))
def test_each_modality_alone_reads_only_its_inputs(modality):
    model = build(model_config("tiny", input_size_cells=48, tokens=(modality,)))
    inputs = random_inputs(model.config, 2)
    base = run(model, inputs)["object"]
    for token, names in MODALITY_INPUTS.items():
        for name in names:
            diff = (run(model, changed(inputs, name))["object"] - base).abs().max()
            if token == modality:
                assert diff > 1e-6, name
            else:
                assert diff == 0, name


def test_log_sigma_stays_bounded():
    model = build(CONFIGS["tiny"])
    with torch.no_grad():
        for decoder in model.decoders.values():
            decoder.sigma_head.weight.normal_(0.0, 50.0)  # (fill_ would cancel: LN sums to 0)
    out = run(model, random_inputs(model.config, 1))
    bound = model.config.log_sigma_bound
    for name in model.config.decoders:
        sigma = out[f"{name}_log_sigma"]
        assert sigma.abs().max() <= bound and sigma.abs().max() > bound * 0.99


@pytest.mark.parametrize("ablation", ["tokens-all", "tokens-distdir", "tokens-target"])
def test_every_parameter_gets_a_gradient(ablation):
    # Unused parameters would stall DistributedDataParallel (and mean dead weights in a file).
    config = model_config("tiny", ablation, input_size_cells=48, ape=True)
    model = build_model(config)
    outputs = model(**random_inputs(config, 2))
    sum(v.sum() for v in outputs.values()).backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None]
    assert not missing
