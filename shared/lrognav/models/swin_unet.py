"""The paper's multi-channel Swin-Unet goal predictor, with multimodal tokens and uncertainty heads.

Consumes the batched network inputs of :mod:`lrognav.inference.inputs` (``INPUT_NAMES``: the
17-channel map ``(B, 17, S, S)`` and the token inputs) and a :class:`~.config.ModelConfig`;
produces a dict of ``(B, C, S, S)`` potentials per decoder (``"object"``, ``"area"``, ``"o2r"``)
and their log-uncertainties ``"<decoder>_log_sigma"`` ``(B, 2C, S, S)``: photometric
channels first, then SSIM channels, bounded to ``+-log_sigma_bound`` by ``b*tanh(x/b)`` so an
early large step cannot send ``exp(-log_sigma)`` to 0 or infinity.

Patch partition (paper): a separable convolution, depthwise over the 17 channels with
kernel = stride = patch, then a pointwise 1x1 to ``embed_dim``, then LayerNorm. The depthwise
part keeps channels apart until the pointwise mix, so "which channels a patch holds" survives.

Channel-wise PE (Algorithm 1, read per channel). The release adds one learned vector to every
token (``Linear(17 -> C)`` of a learned 17-vector: a bias that cannot vary with the channel once
the patch conv has mixed channels). Here each input channel ``k`` has a learnable row ``p_k``
(17-dim, initialised to the one-hot of ``k``: Algorithm 1's "positions 0..16") and
``e_k = Linear(p_k)`` (17 -> C); a token adds ``sum_k occ_k * e_k``, ``occ_k`` = the fraction
of its patch where channel ``k`` is set. The PE therefore differs per channel and tells
attention which channels (floor, wall, which objects) the patch holds. Optional learned absolute
PE per token position (``ape``) and Swin's relative position bias (``rel_pos_bias``).

Multimodal tokens (eq. X_t). Rows of a room table (19 rooms + unknown, row 19) and an object
table (15), learned or frozen CLIP text features (``set_text_embeddings``) through a
``Linear(D -> C)``: rooms = (1/3) sum_i E_r[room_index_i] room_weight_i, llm = (1/k) sum_i
E_r[llm_room_index_i] llm_room_weight_i, target = E_o[target_index], distance = MLP(15 -> C),
direction = MLP(30 -> C), plus a learnable modal-type row per modality. How they enter the
network: the map tokens are the only queries; the T multimodal tokens are extra keys and values
appended to every window of every (S)W-MSA block, encoder and decoders. Each stage projects them
to its width with its own Linear (shared by the encoder and decoder blocks of that stage); each
block passes them through its pre-attention LayerNorm and its own key/value weights, as it does
its map tokens. Tokens are never queries, so they are not updated from block to block. The
relative position bias and the shifted-window mask are zero on the token columns, so every
window, shifted or not, attends to all tokens. With ``tokens=()`` no token
keys exist and the outputs do not depend on the token inputs.

Swin-Unet (Cao et al.): Swin blocks alternate W-MSA / SW-MSA (shift window//2, Swin's mask);
PatchMerging between encoder stages; each decoder: PatchExpand, then per stage concat the
encoder skip (the stage's input tokens), Linear(2C -> C), Swin blocks, PatchExpand; final
x``patch`` expand to one ``cell_dim``-vector per cell (Swin-Unet: C; the tiny config keeps it
small because everything at full resolution is a large share of a CPU step), then a 1x1 conv
mean head and a 1x1 conv uncertainty head. The two heads share the expand (the release gives
the uncertainty branch its own): the expand is most of a head's cost. The heads are held as
``Conv2d`` modules (the checkpoint layout) and run as matmuls over the cells.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from lrognav.inference.inputs import (
    HEAD_CHANNELS,
    N_BELIEF_ROOMS,
    N_MAP_CHANNELS,
    N_OBJECTS,
    N_ROOMS,
)
from lrognav.models.config import TOKENS, ModelConfig

N_ROOM_ROWS = N_ROOMS + 1  # + UNKNOWN_ROOM
# Swin's additive mask. Swin uses -100, but exp(-100) ~ 4e-44 is a float32 subnormal: the masked
# softmax weights came out subnormal and the attention-times-values matmuls of the shifted blocks
# ran 5-10x slower in onnxruntime (and in torch). exp(-1e4) underflows to exactly 0; -1e4 is
# still finite in float16, so AMP has no -inf NaN risk.
MASK_NEG = -1.0e4


def _init_weights(module: nn.Module) -> None:
    if isinstance(module, nn.Linear):
        nn.init.trunc_normal_(module.weight, std=0.02)
        if module.bias is not None:
            nn.init.zeros_(module.bias)
    elif isinstance(module, nn.LayerNorm):
        nn.init.ones_(module.weight)
        nn.init.zeros_(module.bias)


class DropPath(nn.Module):
    """Stochastic depth: drops a residual branch per sample in training."""

    def __init__(self, p: float) -> None:
        super().__init__()
        self.p = p

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.p == 0.0:
            return x
        keep = 1.0 - self.p
        mask = torch.rand((x.shape[0],) + (1,) * (x.dim() - 1), dtype=x.dtype, device=x.device)
        return x * ((mask < keep).to(x.dtype) / keep)  # scale the (B, 1, ..) mask, not x


class Mlp(nn.Sequential):
    def __init__(self, dim_in: int, dim_hidden: int, dim_out: int) -> None:
        super().__init__(nn.Linear(dim_in, dim_hidden), nn.GELU(), nn.Linear(dim_hidden, dim_out))


def window_partition(x: torch.Tensor, ws: int) -> torch.Tensor:
    """``(B, H, W, C)`` -> ``(B * nW, ws * ws, C)``, windows of one image consecutive."""
    _, h, w, c = x.shape
    x = x.reshape(-1, h // ws, ws, w // ws, ws, c).permute(0, 1, 3, 2, 4, 5)
    return x.reshape(-1, ws * ws, c)


def window_reverse(windows: torch.Tensor, ws: int, h: int, w: int) -> torch.Tensor:
    c = windows.shape[-1]
    x = windows.reshape(-1, h // ws, w // ws, ws, ws, c).permute(0, 1, 3, 2, 4, 5)
    return x.reshape(-1, h, w, c)


def shifted_window_mask(res: int, ws: int, shift: int) -> torch.Tensor:
    """Swin's ``(nW, N, N)`` additive mask keeping attention inside each pre-shift region."""
    img = torch.zeros(1, res, res, 1)
    regions = (slice(0, -ws), slice(-ws, -shift), slice(-shift, None))
    count = 0
    for rows in regions:
        for cols in regions:
            img[:, rows, cols, :] = count
            count += 1
    ids = window_partition(img, ws).squeeze(-1)
    diff = ids[:, None, :] - ids[:, :, None]
    return torch.where(diff != 0, torch.tensor(MASK_NEG), torch.tensor(0.0))


class WindowAttention(nn.Module):
    """Multi-head attention inside windows, with optional relative position bias and extra
    token keys/values shared by all windows of an image."""

    def __init__(self, dim: int, ws: int, heads: int, rel_pos_bias: bool) -> None:
        super().__init__()
        self.dim, self.ws, self.heads = dim, ws, heads
        self.head_dim = dim // heads
        self.scale = self.head_dim**-0.5
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        self.rel_pos_bias = rel_pos_bias
        if rel_pos_bias:
            self.bias_table = nn.Parameter(torch.zeros((2 * ws - 1) ** 2, heads))
            nn.init.trunc_normal_(self.bias_table, std=0.02)
            coords = torch.stack(torch.meshgrid(torch.arange(ws), torch.arange(ws), indexing="ij"))
            coords = coords.flatten(1)
            rel = (coords[:, :, None] - coords[:, None, :]).permute(1, 2, 0) + (ws - 1)
            self.register_buffer(
                "bias_index", rel[..., 0] * (2 * ws - 1) + rel[..., 1], persistent=False
            )

    def token_kv(self, tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(B, T, C)`` normalised tokens -> keys and values ``(B, 1, heads, T, d)``."""
        w = self.qkv.weight[self.dim :]
        bias = self.qkv.bias[self.dim :]
        kv = F.linear(tokens, w, bias).unflatten(-1, (2, self.heads, self.head_dim))
        kv = kv.permute(2, 0, 3, 1, 4).unsqueeze(2)
        return kv[0], kv[1]

    def forward(
        self,
        x: torch.Tensor,
        n_windows: int,
        mask: torch.Tensor | None,
        token_kv: tuple[torch.Tensor, torch.Tensor] | None,
    ) -> torch.Tensor:
        """``x`` ``(B * nW, N, C)`` windows; ``mask`` ``(nW, N, N)``; returns the same shape."""
        # Sizes from the module, not x.shape: traced shapes become Shape/Gather/Concat chains in
        # the ONNX graph, a few microseconds each per call in onnxruntime.
        n, c = self.ws * self.ws, self.dim
        qkv = self.qkv(x).reshape(-1, n_windows, n, 3, self.heads, self.head_dim)
        qkv = qkv.permute(3, 0, 1, 4, 2, 5)  # 3, B, nW, heads, N, d
        q, k, v = qkv[0] * self.scale, qkv[1], qkv[2]
        attn = q @ k.transpose(-2, -1)  # B, nW, heads, N, N
        if self.rel_pos_bias:
            bias = self.bias_table[self.bias_index.reshape(-1)].reshape(n, n, self.heads)
            attn = attn + bias.permute(2, 0, 1)[None, None]
        if mask is not None:
            attn = attn + mask[None, :, None]
        if token_kv is None:
            out = attn.softmax(dim=-1) @ v
        else:
            k_t, v_t = token_kv  # B, 1, heads, T, d: broadcast over the windows
            attn = torch.cat([attn, q @ k_t.transpose(-2, -1)], dim=-1)
            attn = attn.softmax(dim=-1)
            out = attn[..., :n] @ v + attn[..., n:] @ v_t
        out = out.permute(0, 1, 3, 2, 4).reshape(-1, n, c)
        return self.proj(out)


class SwinBlock(nn.Module):
    def __init__(
        self,
        dim: int,
        res: int,
        heads: int,
        ws: int,
        shift: bool,
        mlp_ratio: float,
        drop_path: float,
        rel_pos_bias: bool,
    ) -> None:
        super().__init__()
        # A grid no larger than the window is one window: nothing to shift (Swin does the same).
        self.ws = min(ws, res)
        self.shift = self.ws // 2 if shift and res > ws else 0
        self.res = res
        self.n_windows = (res // self.ws) ** 2
        self.norm1 = nn.LayerNorm(dim)
        self.attn = WindowAttention(dim, self.ws, heads, rel_pos_bias)
        self.drop_path = DropPath(drop_path)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = Mlp(dim, int(dim * mlp_ratio), dim)
        mask = shifted_window_mask(res, self.ws, self.shift) if self.shift else None
        self.register_buffer("attn_mask", mask, persistent=False)
        # The cyclic shift and the window partition are one fixed permutation of the grid's
        # cells: one gather each way instead of roll + reshape/permute. Same numbers; the ONNX
        # graph loses four Slices, two Concats and a Transpose per roll (measured in
        # benchmarks/predictor.py).
        order = torch.arange(res * res).reshape(1, res, res, 1)
        if self.shift:
            order = torch.roll(order, shifts=(-self.shift, -self.shift), dims=(1, 2))
        order = window_partition(order, self.ws).reshape(-1)
        self.register_buffer("window_order", order, persistent=False)
        self.register_buffer("grid_order", torch.argsort(order), persistent=False)

    def forward(self, x: torch.Tensor, tokens: torch.Tensor | None) -> torch.Tensor:
        """``x`` ``(B, L, C)`` tokens of a ``res x res`` grid; ``tokens`` ``(B, T, C)`` or None."""
        n, c = self.ws * self.ws, self.attn.dim
        windows = self.norm1(x).index_select(1, self.window_order).reshape(-1, n, c)
        token_kv = None if tokens is None else self.attn.token_kv(self.norm1(tokens))
        y = self.attn(windows, self.n_windows, self.attn_mask, token_kv)
        y = y.reshape(-1, self.res * self.res, c).index_select(1, self.grid_order)
        x = x + self.drop_path(y)
        return x + self.drop_path(self.mlp(self.norm2(x)))


class PatchMerging(nn.Module):
    """``(B, H*W, C)`` -> ``(B, H*W/4, 2C)``: concat each 2x2, LayerNorm, Linear(4C -> 2C)."""

    def __init__(self, res: int, dim: int) -> None:
        super().__init__()
        self.res, self.dim = res, dim
        self.norm = nn.LayerNorm(4 * dim)
        self.reduction = nn.Linear(4 * dim, 2 * dim, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        res, c = self.res, self.dim
        x = x.reshape(-1, res, res, c)
        x = torch.cat([x[:, 0::2, 0::2], x[:, 1::2, 0::2], x[:, 0::2, 1::2], x[:, 1::2, 1::2]], -1)
        return self.reduction(self.norm(x.reshape(-1, (res // 2) ** 2, 4 * c)))


class PatchExpand(nn.Module):
    """``(B, H*W, C)`` -> ``(B, (fH)*(fW), C_out)``: Linear(C -> f^2 C_out), pixel shuffle, LN."""

    def __init__(self, res: int, dim: int, factor: int, dim_out: int) -> None:
        super().__init__()
        self.res, self.factor, self.dim_out = res, factor, dim_out
        self.expand = nn.Linear(dim, factor * factor * dim_out, bias=False)
        self.norm = nn.LayerNorm(dim_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        res, f, d = self.res, self.factor, self.dim_out
        x = self.expand(x).reshape(-1, res, res, f, f, d).permute(0, 1, 3, 2, 4, 5)
        return self.norm(x.reshape(-1, (res * f) ** 2, d))


class Stage(nn.ModuleList):
    """Swin blocks at one resolution, W-MSA and SW-MSA alternating."""

    def __init__(self, config: ModelConfig, stage: int, depth: int, drop_path: list[float]) -> None:
        super().__init__(
            SwinBlock(
                dim=config.stage_dim(stage),
                res=config.stage_resolution(stage),
                heads=config.heads[stage],
                ws=config.window_size,
                shift=i % 2 == 1,
                mlp_ratio=config.mlp_ratio,
                drop_path=drop_path[i],
                rel_pos_bias=config.rel_pos_bias,
            )
            for i in range(depth)
        )

    def forward(self, x: torch.Tensor, tokens: torch.Tensor | None) -> torch.Tensor:
        for block in self:
            x = block(x, tokens)
        return x


class PatchEmbed(nn.Module):
    """Separable patch partition: depthwise ``patch x patch`` stride-``patch`` conv per channel,
    pointwise 1x1 to ``embed_dim``, LayerNorm; plus the channel-wise PE (module doc)."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        p, c, n = config.patch_size, config.embed_dim, config.input_channels
        self.patch = p
        self.depthwise = nn.Conv2d(n, n, p, stride=p, groups=n)
        self.pointwise = nn.Conv2d(n, c, 1)
        self.norm = nn.LayerNorm(c)
        self.channel_pe = config.channel_pe
        if self.channel_pe:
            # Algorithm 1's positions 0..16 (0..35 with the room map) as one-hot rows,
            # learnable, expanded per channel.
            self.channel_pos = nn.Parameter(torch.eye(n))
            self.channel_expand = nn.Linear(n, c)

    def channel_embeddings(self) -> torch.Tensor:
        """``(channels, C)``: the PE vector of each input channel."""
        return self.channel_expand(self.channel_pos)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, channels, S, S)`` -> ``(B, (S/p)^2, C)``."""
        t = self.norm(self.pointwise(self.depthwise(x)).flatten(2).transpose(1, 2))
        if self.channel_pe:
            occupancy = F.avg_pool2d(x, self.patch).flatten(2).transpose(1, 2)  # B, L, channels
            t = t + occupancy @ self.channel_embeddings()
        return t


def map_input(
    config: ModelConfig, map: torch.Tensor, room_map: torch.Tensor | None
) -> torch.Tensor:
    """The map planes a network reads: ``map``, with ``room_map`` after it when the config says
    so (shapes checked unless tracing)."""
    size = config.input_size_cells
    if not torch.jit.is_tracing() and tuple(map.shape[1:]) != (N_MAP_CHANNELS, size, size):
        raise ValueError(
            f"map must be (B, {N_MAP_CHANNELS}, {size}, {size}), got {tuple(map.shape)}"
        )
    if not config.room_map:
        return map
    if room_map is None:
        raise ValueError(f"config {config.name!r} reads room_map, and none was given")
    if not torch.jit.is_tracing() and tuple(room_map.shape[1:]) != (N_ROOMS, size, size):
        raise ValueError(
            f"room_map must be (B, {N_ROOMS}, {size}, {size}), got {tuple(room_map.shape)}"
        )
    return torch.cat([map, room_map], dim=1)


class TokenEmbedding(nn.Module):
    """The multimodal tokens of eq. X_t, ``(B, T, C)`` in ``config.tokens`` order."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        c, d = config.embed_dim, config.text_embedding_dim
        self.tokens = config.tokens
        self.clip = config.embedding_table == "clip"
        if self.clip:
            # Frozen text features: buffers, so the optimiser never sees them and they ship in
            # the exported graph as constants.
            self.register_buffer("room_table", torch.zeros(N_ROOM_ROWS, d))
            self.register_buffer("object_table", torch.zeros(N_OBJECTS, d))
        # Only what the switched-on tokens read has parameters: an unused parameter has no
        # gradient, which DistributedDataParallel refuses by default.
        text = any(t in self.tokens for t in ("rooms", "llm", "target"))
        if not self.clip and text:
            if "rooms" in self.tokens or "llm" in self.tokens:
                self.room_rows = nn.Parameter(torch.randn(N_ROOM_ROWS, d) * 0.02)
            if "target" in self.tokens:
                self.object_rows = nn.Parameter(torch.randn(N_OBJECTS, d) * 0.02)
        if text:
            self.text_proj = nn.Linear(d, c)
        if "distance" in self.tokens:
            self.distance_mlp = Mlp(N_OBJECTS, c, c)
        if "direction" in self.tokens:
            self.direction_mlp = Mlp(2 * N_OBJECTS, c, c)
        self.modal_type = None
        if config.modal_type_embedding:
            # One row per modality of eq. X_t, the switched-off ones included, so that a row
            # means the same modality in every ablation's checkpoint.
            self.modal_type = nn.Parameter(torch.zeros(len(TOKENS), c))
            nn.init.trunc_normal_(self.modal_type, std=0.02)

    def set_text_embeddings(self, rooms: torch.Tensor, objects: torch.Tensor) -> None:
        if not self.clip:
            raise ValueError(
                "set_text_embeddings needs embedding_table='clip'; this table is learned"
            )
        for name, value, table in (
            ("rooms", rooms, self.room_table),
            ("objects", objects, self.object_table),
        ):
            if tuple(value.shape) != tuple(table.shape):
                raise ValueError(
                    f"{name} embeddings must be {tuple(table.shape)}, got {tuple(value.shape)}"
                )
            table.copy_(value.detach().to(table.dtype))

    def forward(
        self,
        room_index: torch.Tensor,
        room_weight: torch.Tensor,
        llm_room_index: torch.Tensor,
        llm_room_weight: torch.Tensor,
        target_index: torch.Tensor,
        distance: torch.Tensor,
        direction: torch.Tensor,
    ) -> torch.Tensor:
        out = []
        for name in self.tokens:
            if name in ("rooms", "llm"):
                rooms = self.room_table if self.clip else self.room_rows
            if name == "target":
                objects = self.object_table if self.clip else self.object_rows
            if name == "rooms":
                t = (rooms[room_index] * room_weight.unsqueeze(-1)).sum(1) / N_BELIEF_ROOMS
                t = self.text_proj(t)
            elif name == "llm":
                t = (rooms[llm_room_index] * llm_room_weight.unsqueeze(-1)).mean(1)
                t = self.text_proj(t)
            elif name == "target":
                t = self.text_proj(objects[target_index])
            elif name == "distance":
                t = self.distance_mlp(distance)
            else:
                t = self.direction_mlp(direction.flatten(1))
            if self.modal_type is not None:
                t = t + self.modal_type[TOKENS.index(name)]
            out.append(t)
        return torch.stack(out, dim=1)


class SwinDecoder(nn.Module):
    """One Swin-Unet decoder: up from the bottleneck through the skips to a mean map and a
    log-uncertainty map at input resolution."""

    def __init__(
        self, config: ModelConfig, n_out: int, activation: str, dpr: list[list[float]]
    ) -> None:
        super().__init__()
        n = len(config.depths)
        self.n_out, self.activation = n_out, activation
        self.bound = config.log_sigma_bound
        self.up0 = PatchExpand(
            config.stage_resolution(n - 1), config.stage_dim(n - 1), 2, config.stage_dim(n - 2)
        )
        self.concat = nn.ModuleList()
        self.stages = nn.ModuleList()
        self.ups = nn.ModuleList()
        for i in range(n - 2, -1, -1):
            dim = config.stage_dim(i)
            self.concat.append(nn.Linear(2 * dim, dim))
            self.stages.append(Stage(config, i, config.decoder_depths[i], dpr[i]))
            if i > 0:
                self.ups.append(
                    PatchExpand(config.stage_resolution(i), dim, 2, config.stage_dim(i - 1))
                )
        c, cell = config.embed_dim, config.cell_feature_dim
        self.norm = nn.LayerNorm(c)
        self.final = PatchExpand(config.token_grid, c, config.patch_size, cell)
        self.size = config.input_size_cells
        self.mean_head = nn.Conv2d(cell, n_out, 1, bias=False)
        self.sigma_head = nn.Conv2d(cell, 2 * n_out, 1)

    def forward(
        self, x: torch.Tensor, skips: list[torch.Tensor], tokens: list[torch.Tensor | None]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.up0(x)
        n = len(skips)
        for j, (concat, stage) in enumerate(zip(self.concat, self.stages, strict=True)):
            i = n - 2 - j
            x = stage(concat(torch.cat([x, skips[i]], dim=-1)), tokens[i])
            if i > 0:
                x = self.ups[j](x)
        # The 1x1 heads as matmuls on the channels-first cells: the same per-cell sums as
        # Conv2d(1x1), without the blocked-layout reorders onnxruntime wraps around a Conv
        # (they cost more than the heads themselves; benchmarks/predictor.py).
        x = self.final(self.norm(x)).transpose(1, 2)  # B, cell, S*S
        shape = (-1, self.n_out, self.size, self.size)
        mean = torch.matmul(self.mean_head.weight.flatten(1), x).reshape(shape)
        sigma = torch.matmul(self.sigma_head.weight.flatten(1), x) + self.sigma_head.bias[:, None]
        sigma = sigma.reshape(-1, 2 * self.n_out, self.size, self.size)
        mean = torch.tanh(mean) if self.activation == "tanh" else torch.sigmoid(mean)
        log_sigma = self.bound * torch.tanh(sigma / self.bound)
        return mean, log_sigma


class SwinUnet(nn.Module):
    """The LROGNav goal predictor (module doc). ``forward`` takes ``INPUT_NAMES`` in order."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        if config.architecture != "swin":
            raise ValueError(f"SwinUnet needs architecture 'swin', got {config.architecture!r}")
        self.config = config
        self.output_names = config.head_names
        n = len(config.depths)
        self.patch_embed = PatchEmbed(config)
        self.ape = None
        if config.ape:
            self.ape = nn.Parameter(torch.zeros(1, config.token_grid**2, config.embed_dim))
            nn.init.trunc_normal_(self.ape, std=0.02)
        rates = torch.linspace(0, config.drop_path, sum(config.depths)).tolist()
        starts = [sum(config.depths[:i]) for i in range(n)]
        dpr = [rates[s : s + d] for s, d in zip(starts, config.depths, strict=True)]
        # Decoders reuse each stage's drop rates (the released Swin-Unet does the same).
        dec_dpr = [
            (dpr[i] * config.decoder_depths[i])[: config.decoder_depths[i]] for i in range(n - 1)
        ]
        self.stages = nn.ModuleList(Stage(config, i, config.depths[i], dpr[i]) for i in range(n))
        self.merges = nn.ModuleList(
            PatchMerging(config.stage_resolution(i), config.stage_dim(i)) for i in range(n - 1)
        )
        self.norm = nn.LayerNorm(config.stage_dim(n - 1))
        self.token_embed = TokenEmbedding(config) if config.tokens else None
        self.token_proj = None
        if config.tokens:
            self.token_proj = nn.ModuleList(
                nn.Linear(config.embed_dim, config.stage_dim(i)) for i in range(n)
            )
        self.decoders = nn.ModuleDict()
        for name in config.decoders:
            activation = "tanh" if name == "o2r" and config.o2r_negative else "sigmoid"
            self.decoders[name] = SwinDecoder(config, HEAD_CHANNELS[name], activation, dec_dpr)
        self.apply(_init_weights)
        # Start every uncertainty at sigma = 1: the loss begins as the plain L1 + SSIM sum.
        for decoder in self.decoders.values():
            nn.init.zeros_(decoder.sigma_head.weight)
            nn.init.zeros_(decoder.sigma_head.bias)

    def set_text_embeddings(self, rooms: torch.Tensor, objects: torch.Tensor) -> None:
        """Fill the frozen CLIP tables: ``rooms`` ``(20, D)`` (row 19 = unknown room),
        ``objects`` ``(15, D)``, D = ``config.text_embedding_dim``."""
        if self.token_embed is None:
            raise ValueError("this model has no tokens (config.tokens is empty)")
        self.token_embed.set_text_embeddings(rooms, objects)

    def forward(
        self,
        map: torch.Tensor,
        room_index: torch.Tensor,
        room_weight: torch.Tensor,
        llm_room_index: torch.Tensor,
        llm_room_weight: torch.Tensor,
        target_index: torch.Tensor,
        distance: torch.Tensor,
        direction: torch.Tensor,
        room_map: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        x = self.patch_embed(map_input(self.config, map, room_map))
        if self.ape is not None:
            x = x + self.ape
        tokens: list[torch.Tensor | None] = [None] * len(self.stages)
        if self.token_embed is not None:
            base = self.token_embed(
                room_index,
                room_weight,
                llm_room_index,
                llm_room_weight,
                target_index,
                distance,
                direction,
            )
            tokens = [proj(base) for proj in self.token_proj]
        skips = []
        for i, stage in enumerate(self.stages):
            skips.append(x)
            x = stage(x, tokens[i])
            if i < len(self.merges):
                x = self.merges[i](x)
        x = self.norm(x)
        means, sigmas = {}, {}
        for name, decoder in self.decoders.items():
            means[name], sigmas[f"{name}_log_sigma"] = decoder(x, skips, tokens)
        return {**means, **sigmas}
