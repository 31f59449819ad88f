"""Swin-Unet building blocks: windows, the shift mask, attention to the multimodal tokens."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")

from lrognav.models import CONFIGS, build_model  # noqa: E402
from lrognav.models.swin_unet import (  # noqa: E402
    MASK_NEG,
    PatchExpand,
    PatchMerging,
    SwinBlock,
    WindowAttention,
    shifted_window_mask,
    window_partition,
    window_reverse,
)

torch.set_num_threads(1)


def test_window_partition_round_trip_and_order():
    x = torch.arange(2 * 4 * 4 * 3, dtype=torch.float32).reshape(2, 4, 4, 3)
    windows = window_partition(x, 2)
    assert windows.shape == (8, 4, 3)
    # Window 1 of image 0 is rows 0-1, columns 2-3, row-major inside.
    assert torch.equal(windows[1], x[0, 0:2, 2:4].reshape(4, 3))
    assert torch.equal(windows[4], x[1, 0:2, 0:2].reshape(4, 3))
    assert torch.equal(window_reverse(windows, 2, 4, 4), x)


@pytest.mark.parametrize("shift", [False, True])
def test_a_blocks_gather_is_swins_roll_and_window_partition(shift):
    """The block's precomputed cell order gives what torch.roll + window_partition and
    window_reverse + the roll back give (Swin's formulation), with and without tokens."""
    torch.manual_seed(0)
    block = SwinBlock(8, 8, 2, 4, shift, 2.0, 0.0, True).eval()
    x, tokens = torch.randn(2, 64, 8), torch.randn(2, 3, 8)
    s = block.shift
    assert s == (2 if shift else 0)

    def reference(x, tokens):
        y = block.norm1(x).reshape(-1, 8, 8, 8)
        y = torch.roll(y, shifts=(-s, -s), dims=(1, 2))
        kv = None if tokens is None else block.attn.token_kv(block.norm1(tokens))
        y = block.attn(window_partition(y, 4), block.n_windows, block.attn_mask, kv)
        y = torch.roll(window_reverse(y, 4, 8, 8), shifts=(s, s), dims=(1, 2))
        x = x + y.reshape(-1, 64, 8)
        return x + block.mlp(block.norm2(x))

    with torch.no_grad():
        for t in (None, tokens):
            torch.testing.assert_close(block(x, t), reference(x, t), rtol=0, atol=1e-6)


def test_shifted_window_mask_by_hand():
    # 4x4 grid, window 2, shift 1: the top-left window holds one region (nothing masked), the
    # bottom-right one four (each token sees only itself).
    mask = shifted_window_mask(4, 2, 1)
    assert mask.shape == (4, 4, 4)
    assert torch.equal(mask[0], torch.zeros(4, 4))
    expected = torch.full((4, 4), MASK_NEG)
    expected.fill_diagonal_(0.0)
    assert torch.equal(mask[3], expected)
    # Top-right window: columns 2|3 are different regions; rows are one region.
    row = torch.tensor([[0.0, MASK_NEG], [MASK_NEG, 0.0]])
    assert torch.equal(mask[1], row.repeat(2, 2))


def test_blocks_alternate_w_msa_and_sw_msa():
    model = build_model(CONFIGS["tiny"])
    stage0 = model.stages[0]
    assert [b.shift for b in stage0] == [0, 3]
    assert stage0[0].attn_mask is None and stage0[1].attn_mask is not None
    # The last tiny stage is 6x6 = one window: nothing to shift.
    assert [b.shift for b in model.stages[2]] == [0, 0] and model.stages[2][0].n_windows == 1


def test_every_window_attends_to_the_tokens_even_where_the_shift_mask_blocks():
    torch.manual_seed(0)
    attn = WindowAttention(dim=8, ws=2, heads=2, rel_pos_bias=True)
    mask = shifted_window_mask(4, 2, 1)
    x = torch.randn(2 * 4, 4, 8)
    k_t, v_t = attn.token_kv(torch.randn(2, 3, 8))
    assert k_t.shape == v_t.shape == (2, 1, 2, 3, 4)  # (B, one for all windows, heads, T, d)
    with_tokens = attn(x, 4, mask, (k_t, v_t))
    without = attn(x, 4, mask, None)
    assert with_tokens.shape == without.shape == (8, 4, 8)
    # In the bottom-right window the mask lets each position see only itself; the token columns
    # carry no mask, so every position there (and in every other window) mixes in the tokens.
    assert ((with_tokens - without).abs().amax(-1) > 1e-6).all()


def test_token_values_reach_every_window():
    torch.manual_seed(0)
    attn = WindowAttention(dim=8, ws=2, heads=2, rel_pos_bias=False)
    mask = shifted_window_mask(4, 2, 1)
    x = torch.randn(8, 4, 8)
    tokens = torch.randn(2, 3, 8, requires_grad=True)
    attn(x, 4, mask, attn.token_kv(tokens))[:4].sum().backward()  # image 0's windows
    grad = tokens.grad
    assert grad[0].abs().sum() > 0 and grad[1].abs().sum() == 0  # tokens stay per image


def test_patch_merging_and_expand_shapes():
    x = torch.randn(2, 16, 6)
    assert PatchMerging(4, 6)(x).shape == (2, 4, 12)
    assert PatchExpand(4, 6, 2, 3)(x).shape == (2, 64, 3)
    assert PatchExpand(4, 6, 4, 5)(x).shape == (2, 256, 5)


def test_masked_attention_weights_are_zero_not_subnormal():
    """Swin's -100 mask left exp(-100) ~ 4e-44 in the softmax: float32 subnormals, which made
    the shifted blocks' attention-times-values matmuls several times slower. Masked weights must
    be exactly 0 and no weight subnormal."""
    mask = shifted_window_mask(12, 6, 3)
    scores = torch.randn(4, mask.shape[0], 2, 36, 36) * 3.0
    weights = (scores + mask[None, :, None]).softmax(-1)
    blocked = (mask != 0)[None, :, None].expand_as(weights)
    assert torch.equal(weights[blocked], torch.zeros(int(blocked.sum())))
    tiny = torch.finfo(torch.float32).tiny  # the smallest normal float32
    assert not ((weights > 0) & (weights < tiny)).any()


def test_the_decoder_heads_are_1x1_convolutions_of_the_final_cells():
    """The heads run as matmuls on the final expansion's cells (onnxruntime wraps a Conv in
    layout reorders); they must equal Conv2d(1x1) heads on the same cells."""
    torch.manual_seed(0)
    model = build_model(CONFIGS["tiny"]).eval()
    decoder = model.decoders["object"]
    with torch.no_grad():
        decoder.sigma_head.weight.normal_(0.0, 0.5)
        decoder.sigma_head.bias.normal_(0.0, 0.5)
    size, grid, n = CONFIGS["tiny"].input_size_cells, CONFIGS["tiny"].token_grid, 15
    x = torch.randn(2, (grid // 4) ** 2, model.config.stage_dim(2))
    skips = [torch.randn(2, (grid >> i) ** 2, model.config.stage_dim(i)) for i in range(3)]
    with torch.no_grad():
        mean, log_sigma = decoder(x, skips, [None] * 3)
        # The same decoder body, then the reference tail: PatchExpand, channels-first, Conv2d.
        y = decoder.up0(x)
        for j, (concat, stage) in enumerate(zip(decoder.concat, decoder.stages, strict=True)):
            i = 1 - j
            y = stage(concat(torch.cat([y, skips[i]], dim=-1)), None)
            if i > 0:
                y = decoder.ups[j](y)
        cells = decoder.final(decoder.norm(y)).transpose(1, 2).reshape(2, -1, size, size)
        want_mean = torch.sigmoid(decoder.mean_head(cells))
        want_sigma = decoder.bound * torch.tanh(decoder.sigma_head(cells) / decoder.bound)
    assert mean.shape == (2, n, size, size) and log_sigma.shape == (2, 2 * n, size, size)
    torch.testing.assert_close(mean, want_mean, rtol=0, atol=1e-5)
    torch.testing.assert_close(log_sigma, want_sigma, rtol=0, atol=1e-5)
    assert log_sigma.std() > 0.01  # the sigma head is not zero here: the test can tell
