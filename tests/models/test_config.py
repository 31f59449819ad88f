"""ModelConfig presets, ablations, (de)serialisation and validation (no torch needed)."""

from __future__ import annotations

import dataclasses

import pytest

from lrognav.models import ABLATIONS, CONFIGS, ModelConfig, model_config
from lrognav.models.config import DECODERS, TOKENS

PAPER_ABLATIONS = {
    "decoders-o",
    "decoders-oa",
    "decoders-oar",
    "o2r-positive",
    "o2r-posneg",
    "tokens-none",
    "tokens-rooms",
    "tokens-llm",
    "tokens-target",
    "tokens-distdir",
    "tokens-all",
    "pe-absolute",
    "pe-relative",
    "pe-channel",
    "pe-modal-type",
}


def test_presets_exist_and_base_is_swin_b():
    assert set(CONFIGS) == {"tiny", "tiny-rooms", "base", "poni", "lrog-unet"}
    base = CONFIGS["base"]
    assert (base.embed_dim, base.depths, base.heads) == (128, (2, 2, 18, 2), (4, 8, 16, 32))
    assert (base.input_size_cells, base.patch_size, base.window_size) == (384, 4, 12)
    tiny = CONFIGS["tiny"]
    assert tiny.input_size_cells == 96 and tiny.decoders == DECODERS
    assert CONFIGS["poni"].decoders == ("object", "area")
    assert CONFIGS["lrog-unet"].decoders == DECODERS and CONFIGS["lrog-unet"].o2r_negative
    for name, cfg in CONFIGS.items():
        assert cfg.name == name


def test_every_paper_ablation_is_a_preset():
    assert set(ABLATIONS) >= PAPER_ABLATIONS
    for name in ABLATIONS:
        cfg = model_config("tiny", name)
        assert cfg.name == f"tiny+{name}"


@pytest.mark.parametrize("name", ["pe-absolute", "pe-relative", "pe-channel", "pe-modal-type"])
def test_pe_ablations_turn_on_one_embedding(name):
    cfg = model_config("tiny", name)
    flags = {
        "pe-absolute": cfg.ape,
        "pe-relative": cfg.rel_pos_bias,
        "pe-channel": cfg.channel_pe,
        "pe-modal-type": cfg.modal_type_embedding,
    }
    assert [k for k, on in flags.items() if on] == [name]


def test_token_and_decoder_ablations():
    assert model_config("tiny", "tokens-none").tokens == ()
    assert model_config("tiny", "tokens-distdir").tokens == ("distance", "direction")
    assert model_config("tiny", "tokens-all").tokens == TOKENS
    assert model_config("tiny", "decoders-o").decoders == ("object",)
    assert not model_config("tiny", "o2r-positive").o2r_negative


def test_round_trip_and_hash():
    for cfg in [*CONFIGS.values(), model_config("tiny", "tokens-llm", embedding_table="clip")]:
        again = ModelConfig.from_dict(cfg.to_dict())
        assert again == cfg
        assert again.config_hash() == cfg.config_hash()
    assert CONFIGS["tiny"].config_hash() != model_config("tiny", "decoders-o").config_hash()
    # The name labels a config; it does not change what it builds.
    renamed = dataclasses.replace(CONFIGS["tiny"], name="other")
    assert renamed.config_hash() == CONFIGS["tiny"].config_hash()


def test_text_embedding_dim_follows_the_table():
    assert CONFIGS["tiny"].text_embedding_dim == CONFIGS["tiny"].embed_dim
    assert model_config("tiny", embedding_table="clip").text_embedding_dim == 512
    assert model_config("tiny", embed_dim=64, heads=(2, 4, 8)).text_embedding_dim == 64
    assert (
        model_config("tiny", embedding_table="clip", text_embedding_dim=768).text_embedding_dim
        == 768
    )


def test_order_is_canonical():
    cfg = model_config("tiny", decoders=("o2r", "object"), tokens=("target", "rooms"))
    assert cfg.decoders == ("object", "o2r")
    assert cfg.tokens == ("rooms", "target")
    assert cfg.head_names == ("object", "o2r", "object_log_sigma", "o2r_log_sigma")
    assert CONFIGS["poni"].head_names == ("object", "area")


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"decoders": ("area",)}, "must include 'object'"),
        ({"decoders": ("object", "rooms")}, "decoders must be"),
        ({"tokens": ("rooms", "rooms")}, "tokens must be"),
        ({"architecture": "vit"}, "architecture"),
        ({"window_size": 5}, "does not tile"),
        ({"patch_size": 5}, "not a multiple of patch_size"),
        ({"heads": (5, 4, 8)}, "not divisible"),
        ({"depths": (2, 2)}, "decoder depths"),
        ({"embedding_table": "glove"}, "embedding_table"),
    ],
)
def test_bad_configs_say_what_is_wrong(overrides, message):
    with pytest.raises(ValueError, match=message):
        model_config("tiny", **overrides)


def test_unknown_names_list_the_known_ones():
    with pytest.raises(ValueError, match="known:.*tiny"):
        model_config("huge")
    with pytest.raises(ValueError, match="known:.*pe-channel"):
        model_config("tiny", "pe-everything")
    with pytest.raises(ValueError, match="unknown ModelConfig fields"):
        model_config("tiny", widht=3)
    with pytest.raises(ValueError, match="unknown ModelConfig fields"):
        ModelConfig.from_dict({**CONFIGS["tiny"].to_dict(), "extra": 1})


def test_unet_input_must_halve_four_times():
    with pytest.raises(ValueError, match="multiple of 16"):
        model_config("poni", input_size_cells=100)


def test_input_spec_matches_the_learning_defaults():
    from lrognav.inference.inputs import InputSpec

    for name in ("tiny", "poni", "lrog-unet"):
        assert CONFIGS[name].input_spec() == InputSpec()  # 96 cells over 24 m, top-3 LLM rooms
    spec = CONFIGS["base"].input_spec()
    assert spec.input_size_cells == 384 and spec.cell_m == pytest.approx(24.0 / 384)
    assert model_config("tiny", top_k_rooms=5).input_spec().top_k_rooms == 5
