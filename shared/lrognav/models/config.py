"""Goal-predictor network settings: the named configurations, the paper's ablations, their hash.

Consumes nothing (no torch, so the runtime can read a shipped model's config without it);
produces :class:`ModelConfig`, the presets :data:`CONFIGS`, the ablation overrides
:data:`ABLATIONS` and :func:`model_config`, which combines them. :func:`lrognav.models.build_model`
turns a config into a network. Spec: lrog_spec 4.1-4.2, the paper's "Network architecture" and
its ablation study (decoders, O2R sign, modalities, position embeddings).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, fields

from lrognav.inference.inputs import INPUT_NAMES, N_MAP_CHANNELS, N_ROOMS, InputSpec

ARCHITECTURES = ("swin", "unet")
DECODERS: tuple[str, ...] = ("object", "area", "o2r")
TOKENS: tuple[str, ...] = ("rooms", "llm", "target", "distance", "direction")
EMBEDDING_TABLES = ("learned", "clip")
# Which cells the Swin-Unet's L1 + SSIM terms average over (training only; lrognav.models.losses).
LOSS_PIXELS = ("mapped", "frontier", "balanced")
# The O2R head's loss cells: those of loss_pixels, or only the frontier-support cells that have a
# room label (issue 24.1: O2R is defined where a frontier lies in a room, not on the zeros around).
O2R_LOSS_PIXELS = ("same", "room-support")
PHOTOMETRIC_LOSSES = ("l1", "l2")
# Which prompt of the LLM O2R matrix the O2R labels (and the llm tokens) come from: the score
# positive - negative (the release), the positive prompt alone, or the negative one as -negative
# (lrognav.learning.o2r_labels; a cache built with `lrognav dataset cache --o2r-labels`).
O2R_LABELS = ("score", "positive", "negative")
CLIP_TEXT_DIM = 512  # ViT-B/32 text features
# Bumped whenever a change to the network code changes what a config builds.
MODEL_VERSION = "lrognav.models/1"


def _canonical(name: str, values: tuple[str, ...], known: tuple[str, ...]) -> tuple[str, ...]:
    values = tuple(values)
    unknown = [v for v in values if v not in known]
    if unknown or len(set(values)) != len(values):
        raise ValueError(f"{name} must be distinct names from {known}, got {values}")
    # Decoder and token order is fixed (it is the output and token order of the network), so
    # ("area", "object") and ("object", "area") are the same model.
    return tuple(v for v in known if v in values)


@dataclass(frozen=True)
class ModelConfig:
    """One goal-predictor network.

    ``architecture`` ``"swin"`` is the paper's multi-channel Swin-Unet (:mod:`.swin_unet`),
    ``"unet"`` the PONI / released UNet (:mod:`.unet`, which reads only ``unet_*``,
    ``decoders``, ``o2r_negative`` and ``input_size_cells``). ``decoders``: the heads, always
    including ``"object"``. ``o2r_negative``: O2R labels and output in [-1, 1] with tanh (the
    release); ``False`` clamps the labels to >= 0 and uses a sigmoid (the paper's positive-only
    ablation). ``tokens``: which multimodal tokens of eq. X_t the attention sees; ``()`` turns
    them off. ``embedding_table``: ``"learned"`` room/object rows, or ``"clip"``: frozen text
    features of width ``text_embedding_dim`` set by ``model.set_text_embeddings``.
    ``text_embedding_dim`` 0 means the default (``embed_dim`` learned, 512 CLIP).
    ``decoder_depths[i]``: Swin blocks of decoder stage ``i`` (stage 0 = full token grid; the
    bottleneck stage ``len(depths) - 1`` has none, as in Swin-Unet). ``cell_dim``: per-cell width
    after the final x``patch`` expand that feeds the 1x1 heads (0: ``embed_dim``, as Swin-Unet).
    ``loss_pixels`` (training only, not part of :meth:`config_hash`): the cells the Swin-Unet's
    loss averages over: ``"mapped"`` (the release's mask), ``"frontier"`` (the paper's valid
    pixels V: the label-support cells only) or ``"balanced"`` (half the weight on the support
    cells, half on the other cells of the release's mask; :mod:`.losses` says why).
    ``photometric_loss`` (training only, not hashed either): the error of the photometric term,
    ``"l1"`` (the paper's equation) or ``"l2"`` (its text: "MSE-based"; :mod:`.losses`).
    ``loss_sigma_floor`` (training only, not hashed): the loss reads ``max(sigma, floor)``
    (0: the network's own bound only; :mod:`.losses`).
    ``o2r_labels`` (training data, not hashed: the network is the same): which prompt's O2R
    labels (:data:`O2R_LABELS`) the training cache must hold; ``negative`` labels are <= 0 and
    need ``o2r_negative``.
    ``room_map``: the network also reads the ``room_map`` input (19 more map channels: per cell,
    the room belief of the view that first saw it; :mod:`lrognav.inference.inputs`).
    ``o2r_loss_pixels`` (training only, not hashed): :data:`O2R_LOSS_PIXELS`.
    """

    name: str = "custom"
    architecture: str = "swin"
    input_size_cells: int = 96
    patch_size: int = 4
    embed_dim: int = 48
    depths: tuple[int, ...] = (2, 2, 2)
    heads: tuple[int, ...] = (2, 4, 8)
    decoder_depths: tuple[int, ...] = (1, 1)
    window_size: int = 6
    cell_dim: int = 0
    mlp_ratio: float = 4.0
    drop_path: float = 0.1
    decoders: tuple[str, ...] = DECODERS
    o2r_negative: bool = True
    tokens: tuple[str, ...] = TOKENS
    ape: bool = False
    rel_pos_bias: bool = True
    channel_pe: bool = True
    modal_type_embedding: bool = True
    embedding_table: str = "learned"
    text_embedding_dim: int = 0
    log_sigma_bound: float = 6.0
    unet_nsf: int = 24
    unet_embedding: int = 48
    top_k_rooms: int = 3
    loss_pixels: str = "mapped"
    photometric_loss: str = "l1"
    loss_sigma_floor: float = 0.0
    o2r_labels: str = "score"
    room_map: bool = False
    o2r_loss_pixels: str = "same"

    def __post_init__(self) -> None:
        setattr_ = object.__setattr__  # frozen: normalise in place once
        if self.architecture not in ARCHITECTURES:
            raise ValueError(
                f"architecture must be one of {ARCHITECTURES}, got {self.architecture!r}"
            )
        decoders = _canonical("decoders", self.decoders, DECODERS)
        if "object" not in decoders:
            raise ValueError(f"decoders must include 'object' (the goal potential), got {decoders}")
        setattr_(self, "decoders", decoders)
        setattr_(self, "tokens", _canonical("tokens", self.tokens, TOKENS))
        for name in ("depths", "heads", "decoder_depths"):
            setattr_(self, name, tuple(int(v) for v in getattr(self, name)))
        if self.embedding_table not in EMBEDDING_TABLES:
            raise ValueError(
                f"embedding_table must be one of {EMBEDDING_TABLES}, got {self.embedding_table!r}"
            )
        if self.loss_pixels not in LOSS_PIXELS:
            raise ValueError(f"loss_pixels must be one of {LOSS_PIXELS}, got {self.loss_pixels!r}")
        if self.photometric_loss not in PHOTOMETRIC_LOSSES:
            raise ValueError(
                f"photometric_loss must be one of {PHOTOMETRIC_LOSSES}, "
                f"got {self.photometric_loss!r}"
            )
        if self.o2r_loss_pixels not in O2R_LOSS_PIXELS:
            raise ValueError(
                f"o2r_loss_pixels must be one of {O2R_LOSS_PIXELS}, got {self.o2r_loss_pixels!r}"
            )
        if self.o2r_labels not in O2R_LABELS:
            raise ValueError(f"o2r_labels must be one of {O2R_LABELS}, got {self.o2r_labels!r}")
        if self.o2r_labels == "negative" and not self.o2r_negative:
            raise ValueError("o2r_labels 'negative' are <= 0: they need o2r_negative (tanh)")
        if not 0.0 <= self.loss_sigma_floor < 1.0:
            raise ValueError(f"loss_sigma_floor must be in [0, 1), got {self.loss_sigma_floor}")
        if self.text_embedding_dim == 0:
            default = self.embed_dim if self.embedding_table == "learned" else CLIP_TEXT_DIM
            setattr_(self, "text_embedding_dim", default)
        if self.text_embedding_dim < 1:
            raise ValueError(f"text_embedding_dim must be positive, got {self.text_embedding_dim}")
        InputSpec(input_size_cells=self.input_size_cells, top_k_rooms=self.top_k_rooms)
        if self.cell_dim < 0:
            raise ValueError(f"cell_dim must be >= 0 (0: embed_dim), got {self.cell_dim}")
        if not 0.0 <= self.drop_path < 1.0:
            raise ValueError(f"drop_path must be in [0, 1), got {self.drop_path}")
        if not self.log_sigma_bound > 0:
            raise ValueError(f"log_sigma_bound must be positive, got {self.log_sigma_bound}")
        if self.architecture == "swin":
            self._check_swin()
        elif self.input_size_cells % 16:
            raise ValueError(
                f"the UNet halves its input 4 times: input_size_cells must be a multiple of 16, "
                f"got {self.input_size_cells}"
            )
        if self.unet_nsf < 1 or self.unet_embedding < 1:
            raise ValueError("unet_nsf and unet_embedding must be positive")

    def _check_swin(self) -> None:
        n = len(self.depths)
        if n < 2 or len(self.heads) != n or len(self.decoder_depths) != n - 1:
            raise ValueError(
                f"need >= 2 stages with one head count each and n-1 decoder depths, got depths "
                f"{self.depths}, heads {self.heads}, decoder_depths {self.decoder_depths}"
            )
        if min(self.depths) < 1 or min(self.decoder_depths) < 1:
            raise ValueError("every stage needs at least one Swin block")
        if self.input_size_cells % self.patch_size:
            raise ValueError(
                f"input_size_cells {self.input_size_cells} is not a multiple of patch_size "
                f"{self.patch_size}"
            )
        grid = self.token_grid
        if grid % 2 ** (n - 1):
            raise ValueError(
                f"the {grid}x{grid} token grid cannot be halved {n - 1} times (patch merging)"
            )
        for i, heads in enumerate(self.heads):
            dim = self.stage_dim(i)
            if heads < 1 or dim % heads:
                raise ValueError(f"stage {i} width {dim} is not divisible by {heads} heads")
            res = self.stage_resolution(i)
            # Swin shrinks the window to the grid when the grid is smaller; otherwise it must tile.
            if res > self.window_size and res % self.window_size:
                raise ValueError(
                    f"window_size {self.window_size} does not tile the {res}x{res} grid of "
                    f"stage {i}"
                )

    # ---- derived sizes ---------------------------------------------------------------------
    @property
    def token_grid(self) -> int:
        """Side of the patch-token grid of the first stage."""
        return self.input_size_cells // self.patch_size

    def stage_dim(self, stage: int) -> int:
        return self.embed_dim * 2**stage

    def stage_resolution(self, stage: int) -> int:
        return self.token_grid // 2**stage

    @property
    def input_channels(self) -> int:
        """Map channels the network reads: the 17 object-map channels, then the 19 room-map
        channels when ``room_map``."""
        return N_MAP_CHANNELS + (N_ROOMS if self.room_map else 0)

    @property
    def input_names(self) -> tuple[str, ...]:
        """The inputs the network reads (a subset of ``INPUT_NAMES``, in that order)."""
        return tuple(n for n in INPUT_NAMES if n != "room_map" or self.room_map)

    @property
    def cell_feature_dim(self) -> int:
        return self.cell_dim or self.embed_dim

    @property
    def head_names(self) -> tuple[str, ...]:
        """The network's output keys, in order (``model.output_names``)."""
        names = list(self.decoders)
        if self.architecture == "swin":
            names += [f"{d}_log_sigma" for d in self.decoders]
        return tuple(names)

    def input_spec(self, **kwargs: object) -> InputSpec:
        """The :class:`InputSpec` whose inputs this network reads."""
        return InputSpec(
            input_size_cells=self.input_size_cells, top_k_rooms=self.top_k_rooms, **kwargs
        )

    # ---- (de)serialisation -----------------------------------------------------------------
    def to_dict(self) -> dict:
        return {
            f.name: list(v) if isinstance(v := getattr(self, f.name), tuple) else v
            for f in fields(self)
        }

    @classmethod
    def from_dict(cls, data: dict) -> ModelConfig:
        known = {f.name: f for f in fields(cls)}
        unknown = sorted(set(data) - set(known))
        if unknown:
            raise ValueError(f"unknown ModelConfig fields {unknown}; known: {sorted(known)}")
        values = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
        return cls(**values)

    def config_hash(self) -> str:
        """16 hex digits naming what this config builds (neither the name nor the training-only
        settings ``loss_pixels``, ``photometric_loss``, ``loss_sigma_floor`` and ``o2r_labels``
        are part of it)."""
        body = {
            k: v
            for k, v in self.to_dict().items()
            if k not in _NOT_HASHED and not (k in _ADDED_LATER and v == _ADDED_LATER[k])
        }
        text = json.dumps({"version": MODEL_VERSION, "config": body}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


_NOT_HASHED = frozenset(
    {"name", "loss_pixels", "photometric_loss", "loss_sigma_floor", "o2r_labels", "o2r_loss_pixels"}
)
# Fields added after models shipped: hashed only when set, so a shipped model's hash stays.
_ADDED_LATER = {"room_map": False}

CONFIGS: dict[str, ModelConfig] = {
    # One CPU core, about an hour of training: 24 m at 0.25 m cells, 24x24 tokens of 48, three
    # stages (24, 12, 6 tokens a side; window 6, so the last stage is one global window), one
    # decoder block per stage, 16 features per cell after the final x4 expand (everything at
    # full resolution is a large share of a CPU step). 2.1 M parameters, 8.4 MB fp32.
    # Training step, batch 16, forward + backward + loss + Adam, torch.set_num_threads(1), on the
    # 2-core dev box while other sessions kept its load average near 6 (MEASURED_STEP_S): 1.46 s
    # of CPU (2.2 s wall), about 0.8 s network and 0.65 s loss (the SSIM and uncertainty terms
    # over 31 channels at 96 x 96); PONI's UNet at the same size took 1.53 s. That is well above
    # the ~0.4 s aimed for: about 2 500 steps (40 000 samples) per CPU hour.
    # Squared photometric error on balanced cells: the first tiny model, trained with the L1 of
    # the paper's equation over every mapped cell, predicted flat zeros on the frontiers (the
    # median of labels that are mostly 0 there; stop 9). lrognav.models.losses says why.
    "tiny": ModelConfig(name="tiny", cell_dim=16, loss_pixels="balanced", photometric_loss="l2"),
    # tiny that also reads the room map, its O2R head trained on the frontier cells in rooms
    # (issue 24.1). Built below from tiny, so the two differ only there.
    # The paper's Swin-B widths at 384x384 (96x96 tokens of 128, window 12), two blocks per
    # decoder stage (Swin-Unet's decoder depths; mirroring the encoder's 18 would double the
    # size): 123.2 M parameters, 493 MB fp32.
    "base": ModelConfig(
        name="base",
        input_size_cells=384,
        patch_size=4,
        embed_dim=128,
        depths=(2, 2, 18, 2),
        heads=(4, 8, 16, 32),
        decoder_depths=(2, 2, 2),
        window_size=12,
        drop_path=0.2,
        loss_pixels="balanced",
        photometric_loss="l2",
    ),
    # PONI's UNet (object + area, sigmoid). Widths 3/4 of PONI's (nsf 32, embedding 64) so the
    # fp32 file ships under 15 MB: 2.46 M parameters, 9.9 MB.
    "poni": ModelConfig(
        name="poni",
        architecture="unet",
        decoders=("object", "area"),
        tokens=(),
        channel_pe=False,
        modal_type_embedding=False,
        rel_pos_bias=False,
    ),
    # The release's UNet: PONI plus the O2R decoder (tanh), same widths: 3.02 M, 12.1 MB.
    "lrog-unet": ModelConfig(
        name="lrog-unet",
        architecture="unet",
        decoders=DECODERS,
        tokens=(),
        channel_pe=False,
        modal_type_embedding=False,
        rel_pos_bias=False,
    ),
}

CONFIGS["tiny-rooms"] = dataclasses.replace(
    CONFIGS["tiny"], name="tiny-rooms", room_map=True, o2r_loss_pixels="room-support"
)

# CPU seconds per training step (batch 16, one thread, loaded dev box; see the "tiny" comment).
MEASURED_STEP_S: dict[str, float] = {"tiny": 1.46, "poni": 1.53, "lrog-unet": 2.05}

_PE_OFF = {"ape": False, "rel_pos_bias": False, "channel_pe": False, "modal_type_embedding": False}

ABLATIONS: dict[str, dict] = {
    # Decoders (paper ablation): object only, object + area, all three.
    "decoders-o": {"decoders": ("object",)},
    "decoders-oa": {"decoders": ("object", "area")},
    "decoders-oar": {"decoders": DECODERS},
    # O2R prompts (paper ablation): the positive prompt's labels alone (sigmoid), the negative
    # prompt's alone (as -negative, tanh), and positive - negative (the release's [-1, 1], tanh).
    # The first two need a cache built with `lrognav dataset cache --o2r-labels positive|negative`.
    "o2r-pos": {"o2r_labels": "positive", "o2r_negative": False},
    "o2r-neg": {"o2r_labels": "negative", "o2r_negative": True},
    "o2r-posneg": {"o2r_labels": "score", "o2r_negative": True},
    # Not a prompt ablation: positive - negative clamped to >= 0, with a sigmoid.
    "o2r-clamped": {"o2r_negative": False},
    # The name o2r-clamped was trained under for the models README's 2026-12-18 row.
    "o2r-positive": {"o2r_negative": False},
    # Modalities: which tokens of eq. X_t the attention sees.
    "tokens-none": {"tokens": ()},
    "tokens-rooms": {"tokens": ("rooms",)},
    "tokens-llm": {"tokens": ("llm",)},
    "tokens-target": {"tokens": ("target",)},
    "tokens-distdir": {"tokens": ("distance", "direction")},
    "tokens-all": {"tokens": TOKENS},
    # Position embeddings: each turns on only the one it names.
    "pe-absolute": {**_PE_OFF, "ape": True},  # learned per-token-position vector only
    "pe-relative": {**_PE_OFF, "rel_pos_bias": True},  # Swin's relative position bias only
    "pe-channel": {**_PE_OFF, "channel_pe": True},  # channel-wise PE (Algorithm 1) only
    "pe-modal-type": {**_PE_OFF, "modal_type_embedding": True},  # modal-type embedding only
}


def model_config(name: str, ablation: str | None = None, **overrides: object) -> ModelConfig:
    """Preset ``name`` with the ``ablation`` overrides, then ``overrides``, applied.

    The result is named ``"<name>+<ablation>"`` unless ``overrides`` names it.
    """
    if name not in CONFIGS:
        raise ValueError(f"unknown model config {name!r}; known: {sorted(CONFIGS)}")
    if ablation is not None and ablation not in ABLATIONS:
        raise ValueError(f"unknown ablation {ablation!r}; known: {sorted(ABLATIONS)}")
    known = {f.name for f in fields(ModelConfig)}
    bad = sorted(set(overrides) - known)
    if bad:
        raise ValueError(f"unknown ModelConfig fields {bad}; known: {sorted(known)}")
    changes: dict = dict(ABLATIONS[ablation]) if ablation else {}
    changes.update(overrides)
    if ablation and "name" not in changes:
        changes["name"] = f"{name}+{ablation}"
    # The table width follows embed_dim / the table kind unless it is set explicitly.
    if "text_embedding_dim" not in changes and {"embed_dim", "embedding_table"} & set(changes):
        changes["text_embedding_dim"] = 0
    return dataclasses.replace(CONFIGS[name], **changes)


__all__ = [
    "ABLATIONS",
    "CONFIGS",
    "DECODERS",
    "O2R_LABELS",
    "TOKENS",
    "ModelConfig",
    "model_config",
]
