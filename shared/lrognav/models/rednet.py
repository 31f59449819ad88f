"""RedNet (Jiang et al. 2018): the RGB-D encoder-decoder segmenter and its checkpoints.

Consumes RGB (N, 3, H, W) float in [0, 255] and metric depth (N, 1, H, W) in metres (0 = no
reading); produces per-class logits (N, C, H, W). Torch only: training and export use it, the
runtime runs the graph :func:`lrognav.training.export.export_rednet` writes
(:mod:`lrognav.perception.rednet`).

Architecture, as RedNet publishes it: two ResNet encoders, one for RGB and one for depth; after
the stem and after each of the four stages the depth features are added into the RGB stream
(the depth stream itself runs on unfused). The decoder upsamples with transposed-convolution
residual blocks; before each upsampling stage the fused encoder features of the same scale come
in as skips through 1x1 "agant" convolutions. Heads: the final transposed convolution (full
resolution) and, for training only, four 1x1 side outputs at 1/16 .. 1/2 (deep supervision).

Two configs (:data:`REDNET_CONFIGS`):
- ``published``: ResNet-50 (bottleneck) encoders at 640x480, exactly the published layout, so
  the published checkpoints load: the original repository's (``{"state_dict": ...}``) and the
  SemExp / PONI-derived ones (``{"model_state": ...}``, DataParallel ``module.`` prefixes, heads
  named ``*_custom``); :func:`load_rednet` reads all of them, and our own.
- ``small``: basic blocks at reduced widths and 128x96 input, trainable on a CPU
  (``lrognav train-segmenter``).

Classes. Our segmenter output is the label convention of :mod:`lrognav.categories`: channel
``c`` is label ``c`` (0 no category, ``LABEL_OFFSET + k`` Gibson object ``k``), 16 channels. A
published checkpoint has its own classes (MP3D's); :data:`CLASS_MAPS` maps its channels to our
labels, and the export writes that map into the model card so the runtime needs no table.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from lrognav.categories import GIBSON_OBJECTS, LABEL_NONE, LABEL_OFFSET, object_index
from lrognav.errors import LrognavError

N_LABELS = LABEL_OFFSET + len(GIBSON_OBJECTS)  # 16: "none" + the 15 Gibson objects
LABEL_NAMES: tuple[str, ...] = ("none", *GIBSON_OBJECTS)
CHECKPOINT_FORMAT = "lrognav.rednet/1"
MODEL_VERSION = "lrognav.rednet/1"
BLOCKS = ("bottleneck", "basic")


def _label(name: str) -> int:
    return LABEL_OFFSET + object_index(name)


# Output channel -> our label for the class sets of published checkpoints (unlisted: LABEL_NONE).
# ``thda29``: PONI's MP3D RedNet (29 channels: 0 background, 1..21 the ObjectNav-21 categories in
# PONI's task order, 22..28 THDA extras). ``mpcat40``: the 40-channel Habitat RedNets, channel
# k = MPCAT40 id k (their wrappers return argmax + 1 and read, e.g., stairs 16 as 17).
# ``sunrgbd37``: the original repository's SUN RGB-D model (channel k = class k + 1 of the
# 37-class list: its inference adds 1 to the argmax).
# Only the categories both vocabularies name the same way map; a "table" is every table, not a
# dining table, so it stays unmapped.
CLASS_MAPS: dict[str, dict[int, int]] = {
    "lrognav16": {c: c for c in range(N_LABELS)},
    "thda29": {
        1: _label("chair"),
        6: _label("couch"),
        7: _label("bed"),
        9: _label("potted plant"),
        10: _label("sink"),
        11: _label("toilet"),
        14: _label("tv"),
    },
    "sunrgbd37": {
        3: _label("bed"),
        4: _label("chair"),
        5: _label("couch"),
        22: _label("book"),
        23: _label("refrigerator"),
        24: _label("tv"),
        32: _label("toilet"),
        33: _label("sink"),
    },
    "mpcat40": {
        3: _label("chair"),
        10: _label("couch"),
        11: _label("bed"),
        14: _label("potted plant"),
        15: _label("sink"),
        18: _label("toilet"),
        22: _label("tv"),
    },
}
CLASS_MAP_CHANNELS = {"lrognav16": N_LABELS, "thda29": 29, "sunrgbd37": 37, "mpcat40": 40}


class RedNetCheckpointError(LrognavError, ValueError):
    """A file that is not a RedNet checkpoint this code reads; the message says what it lacks."""


@dataclass(frozen=True)
class RedNetConfig:
    """One RedNet. ``layers`` / ``widths``: the four encoder stages (blocks, planes);
    ``decoder_blocks``: transposed residual blocks of the four upsampling stages; ``final_blocks``:
    of the full-width block before the head. Normalisation (in the graph): ``rgb / 255`` then
    ``(x - rgb_mean) / rgb_std``; depth ``clip(d / depth_max_m, 0, 1)`` (no reading reads as
    ``depth_max_m``) then ``(x - depth_mean) / depth_std``; the published values are PONI's."""

    name: str = "custom"
    block: str = "bottleneck"
    layers: tuple[int, int, int, int] = (3, 4, 6, 3)
    widths: tuple[int, int, int, int] = (64, 128, 256, 512)
    stem: int = 64
    decoder_blocks: tuple[int, int, int, int] = (6, 4, 3, 3)
    final_blocks: int = 3
    num_classes: int = N_LABELS
    class_map: str = "lrognav16"
    input_width: int = 640
    input_height: int = 480
    rgb_mean: tuple[float, float, float] = (0.493, 0.468, 0.438)
    rgb_std: tuple[float, float, float] = (0.544, 0.521, 0.499)
    depth_max_m: float = 10.0
    depth_mean: float = 0.213
    depth_std: float = 0.285
    # A second depth-stream channel: each pixel's height above the floor, from its depth and
    # the known camera (height, horizontal field of view, image aspect H / W, level pitch).
    # How high a surface is separates a bed from a couch and a toilet from a sink better than
    # its colour does in a small network.
    height_channel: bool = False
    camera_height_m: float = 0.88
    hfov_deg: float = 79.0
    camera_aspect: float = 0.75

    def __post_init__(self) -> None:
        for f in ("layers", "widths", "decoder_blocks", "rgb_mean", "rgb_std"):
            object.__setattr__(self, f, tuple(getattr(self, f)))
        if self.block not in BLOCKS:
            raise ValueError(f"block must be one of {BLOCKS}, got {self.block!r}")
        if len(self.layers) != 4 or len(self.widths) != 4 or len(self.decoder_blocks) != 4:
            raise ValueError("layers, widths and decoder_blocks need four stages each")
        if min(self.layers) < 1 or min(self.decoder_blocks) < 1 or self.final_blocks < 1:
            raise ValueError("every stage needs at least one block")
        if min(self.widths) < 1 or self.stem < 1 or self.num_classes < 2:
            raise ValueError("widths, stem and num_classes must be positive (classes >= 2)")
        if self.input_width % 32 or self.input_height % 32:
            raise ValueError(
                f"input {self.input_width}x{self.input_height} must be a multiple of 32 "
                "(five stride-2 stages)"
            )
        if self.class_map not in CLASS_MAPS:
            raise ValueError(
                f"class_map must be one of {tuple(CLASS_MAPS)}, got {self.class_map!r}"
            )
        if CLASS_MAP_CHANNELS[self.class_map] != self.num_classes:
            raise ValueError(
                f"class map {self.class_map!r} has {CLASS_MAP_CHANNELS[self.class_map]} channels, "
                f"the network {self.num_classes}"
            )
        if self.depth_max_m <= 0 or self.depth_std <= 0 or min(self.rgb_std) <= 0:
            raise ValueError("depth_max_m and the standard deviations must be positive")
        if not 0.0 < self.hfov_deg < 180.0 or self.camera_aspect <= 0:
            raise ValueError("hfov_deg must be in (0, 180) and camera_aspect positive")

    @property
    def depth_channels(self) -> int:
        return 2 if self.height_channel else 1

    @property
    def expansion(self) -> int:
        return 4 if self.block == "bottleneck" else 1

    def labels(self) -> list[int]:
        """Our label for each output channel."""
        table = CLASS_MAPS[self.class_map]
        return [table.get(c, LABEL_NONE) for c in range(self.num_classes)]

    def to_dict(self) -> dict[str, Any]:
        values = {
            k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()
        }
        if not self.height_channel:
            # the camera only matters to the height channel; leaving it out keeps the configs
            # (and hashes) of the networks without one as they were
            for key in _HEIGHT_FIELDS:
                values.pop(key)
        return values

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> RedNetConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ValueError(f"unknown RedNet config fields {unknown}")
        return cls(**dict(values))

    def config_hash(self) -> str:
        text = json.dumps({"version": MODEL_VERSION, **self.to_dict()}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:12]


_HEIGHT_FIELDS = ("height_channel", "camera_height_m", "hfov_deg", "camera_aspect")
# height above the floor, normalised: the floor at about -1.5, a bed top at 0, a tall shelf at +3
HEIGHT_MEAN_M = 0.5
HEIGHT_STD_M = 0.35
HEIGHT_RANGE_M = (-0.5, 2.5)

REDNET_CONFIGS: dict[str, RedNetConfig] = {
    "published": RedNetConfig(name="published"),
    "small": RedNetConfig(
        name="small",
        block="basic",
        layers=(2, 2, 2, 2),
        widths=(16, 32, 64, 128),
        stem=16,
        decoder_blocks=(1, 1, 1, 1),
        final_blocks=1,
        input_width=128,
        input_height=96,
        # our renderer reads at most 5 m (lrognav.world.render); full range, PONI's statistics
        depth_max_m=5.0,
    ),
}
# ``small`` with the height channel: the second segmenter trained here (the camera is the
# simulator's and the Kobuki's: 0.88 m, 79 deg, 4:3)
REDNET_CONFIGS["small-height"] = dataclasses.replace(
    REDNET_CONFIGS["small"], name="small-height", height_channel=True
)
# ``small-height`` at the camera's width (160x120 read as 160x128, the nearest multiple of 32):
# a tv or a toilet across the room is a few pixels wide at 128x96
REDNET_CONFIGS["small-height-160"] = dataclasses.replace(
    REDNET_CONFIGS["small-height"], name="small-height-160", input_width=160, input_height=128
)
# what may differ between two configs whose weights are interchangeable (convolutions only)
SIZE_FIELDS = ("name", "input_width", "input_height")


def same_weights(a: RedNetConfig, b: RedNetConfig) -> bool:
    """True when ``a``'s weights load into ``b``: every field but the name and input size equal."""
    da, db = a.to_dict(), b.to_dict()
    for key in SIZE_FIELDS:
        da.pop(key, None)
        db.pop(key, None)
    return da == db


def rednet_config(name: str, **overrides: Any) -> RedNetConfig:
    """A preset of :data:`REDNET_CONFIGS` with fields replaced."""
    if name not in REDNET_CONFIGS:
        raise ValueError(f"unknown RedNet config {name!r}; known: {', '.join(REDNET_CONFIGS)}")
    return dataclasses.replace(REDNET_CONFIGS[name], **overrides)


# ---- blocks -----------------------------------------------------------------------------------


def _conv3x3(cin: int, cout: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, kernel_size=3, stride=stride, padding=1, bias=False)


class Bottleneck(nn.Module):
    """ResNet-50's block (1x1, 3x3, 1x1 x4), key names as torchvision and RedNet spell them."""

    expansion = 4

    def __init__(self, cin: int, planes: int, stride: int = 1, downsample: nn.Module | None = None):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, planes, kernel_size=1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = _conv3x3(planes, planes, stride)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = nn.Conv2d(planes, planes * 4, kernel_size=1, bias=False)
        self.bn3 = nn.BatchNorm2d(planes * 4)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        skip = x if self.downsample is None else self.downsample(x)
        return self.relu(out + skip)


class BasicBlock(nn.Module):
    """ResNet-18's block (two 3x3)."""

    expansion = 1

    def __init__(self, cin: int, planes: int, stride: int = 1, downsample: nn.Module | None = None):
        super().__init__()
        self.conv1 = _conv3x3(cin, planes, stride)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = _conv3x3(planes, planes)
        self.bn2 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        skip = x if self.downsample is None else self.downsample(x)
        return self.relu(out + skip)


class TransBasicBlock(nn.Module):
    """RedNet's decoder block: 3x3, then a 3x3 (stride 1) or a 3x3 transposed (stride 2, which
    doubles the size), with a residual that is upsampled the same way when the shape changes."""

    def __init__(self, cin: int, planes: int, stride: int = 1, upsample: nn.Module | None = None):
        super().__init__()
        self.conv1 = _conv3x3(cin, cin)
        self.bn1 = nn.BatchNorm2d(cin)
        self.relu = nn.ReLU(inplace=True)
        if upsample is not None and stride != 1:
            self.conv2: nn.Module = nn.ConvTranspose2d(
                cin, planes, kernel_size=3, stride=stride, padding=1, output_padding=1, bias=False
            )
        else:
            self.conv2 = _conv3x3(cin, planes, stride)
        self.bn2 = nn.BatchNorm2d(planes)
        self.upsample = upsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        skip = x if self.upsample is None else self.upsample(x)
        return self.relu(out + skip)


def _encoder_stage(block: type, cin: int, planes: int, blocks: int, stride: int) -> nn.Sequential:
    cout = planes * block.expansion
    down = None
    if stride != 1 or cin != cout:
        down = nn.Sequential(
            nn.Conv2d(cin, cout, kernel_size=1, stride=stride, bias=False), nn.BatchNorm2d(cout)
        )
    layers = [block(cin, planes, stride, down)]
    layers += [block(cout, planes) for _ in range(1, blocks)]
    return nn.Sequential(*layers)


def _decoder_stage(cin: int, planes: int, blocks: int, stride: int) -> nn.Sequential:
    up = None
    if stride != 1:
        up = nn.Sequential(
            nn.ConvTranspose2d(cin, planes, kernel_size=2, stride=stride, bias=False),
            nn.BatchNorm2d(planes),
        )
    elif cin != planes:
        up = nn.Sequential(
            nn.Conv2d(cin, planes, kernel_size=1, bias=False), nn.BatchNorm2d(planes)
        )
    layers = [TransBasicBlock(cin, cin) for _ in range(1, blocks)]
    layers.append(TransBasicBlock(cin, planes, stride, up))
    return nn.Sequential(*layers)


def _agant(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, kernel_size=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)
    )


# ---- the network ------------------------------------------------------------------------------


class RedNet(nn.Module):
    """The network of ``config``; ``forward(rgb, depth)`` takes *normalised* inputs and returns
    the full-resolution logits; :meth:`forward_train` also the four side outputs (coarse
    first: 1/16, 1/8, 1/4, 1/2). Parameter names are the published ones (``conv1``,
    ``layer1_d``, ``agant0``, ``deconv1``, ``final_deconv``, ``out5_conv``, ...)."""

    def __init__(self, config: RedNetConfig) -> None:
        super().__init__()
        self.config = config
        block = Bottleneck if config.block == "bottleneck" else BasicBlock
        e, (w1, w2, w3, w4), s, c = config.expansion, config.widths, config.stem, config.num_classes
        self.conv1 = nn.Conv2d(3, s, kernel_size=7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(s)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        self.conv1_d = nn.Conv2d(
            config.depth_channels, s, kernel_size=7, stride=2, padding=3, bias=False
        )
        self.bn1_d = nn.BatchNorm2d(s)
        for suffix in ("", "_d"):
            cin = s
            for i, (planes, blocks) in enumerate(zip(config.widths, config.layers, strict=True)):
                stage = _encoder_stage(block, cin, planes, blocks, 1 if i == 0 else 2)
                setattr(self, f"layer{i + 1}{suffix}", stage)
                cin = planes * e
        d1, d2, d3, d4 = config.decoder_blocks
        self.deconv1 = _decoder_stage(w4, w3, d1, 2)
        self.deconv2 = _decoder_stage(w3, w2, d2, 2)
        self.deconv3 = _decoder_stage(w2, w1, d3, 2)
        self.deconv4 = _decoder_stage(w1, s, d4, 2)
        self.agant0 = _agant(s, s)
        self.agant1 = _agant(w1 * e, w1)
        self.agant2 = _agant(w2 * e, w2)
        self.agant3 = _agant(w3 * e, w3)
        self.agant4 = _agant(w4 * e, w4)
        self.final_conv = _decoder_stage(s, s, config.final_blocks, 1)
        self.final_deconv = nn.ConvTranspose2d(s, c, kernel_size=2, stride=2, bias=True)
        self.out5_conv = nn.Conv2d(w3, c, kernel_size=1, bias=True)
        self.out4_conv = nn.Conv2d(w2, c, kernel_size=1, bias=True)
        self.out3_conv = nn.Conv2d(w1, c, kernel_size=1, bias=True)
        self.out2_conv = nn.Conv2d(s, c, kernel_size=1, bias=True)
        self._init_weights()

    def _init_weights(self) -> None:
        for m in self.modules():
            if isinstance(m, nn.Conv2d | nn.ConvTranspose2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def _encode(self, rgb: torch.Tensor, depth: torch.Tensor) -> list[torch.Tensor]:
        x = self.relu(self.bn1(self.conv1(rgb)))
        d = self.relu(self.bn1_d(self.conv1_d(depth)))
        fused = [x + d]
        x, d = self.maxpool(fused[0]), self.maxpool(d)
        for i in range(1, 5):
            x = getattr(self, f"layer{i}")(x if i == 1 else fused[-1])
            d = getattr(self, f"layer{i}_d")(d)
            fused.append(x + d)
        return fused  # 1/2 (stem), 1/4, 1/8, 1/16, 1/32

    def _decode(self, fused: list[torch.Tensor], side: bool) -> tuple[torch.Tensor, ...]:
        f0, f1, f2, f3, f4 = fused
        sides = []
        x = self.deconv1(self.agant4(f4))
        if side:
            sides.append(self.out5_conv(x))
        x = self.deconv2(x + self.agant3(f3))
        if side:
            sides.append(self.out4_conv(x))
        x = self.deconv3(x + self.agant2(f2))
        if side:
            sides.append(self.out3_conv(x))
        x = self.deconv4(x + self.agant1(f1))
        if side:
            sides.append(self.out2_conv(x))
        out = self.final_deconv(self.final_conv(x + self.agant0(f0)))
        return (out, *sides)

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        return self._decode(self._encode(rgb, depth), side=False)[0]

    def forward_train(self, rgb: torch.Tensor, depth: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """(full-resolution logits, side logits at 1/16, 1/8, 1/4, 1/2)."""
        return self._decode(self._encode(rgb, depth), side=True)


class RedNetSegmenter(nn.Module):
    """What is exported: raw inputs in, logits out. ``rgb`` (N, 3, H, W) float in [0, 255],
    ``depth_m`` (N, 1, H, W) metres with 0 = no reading, H x W the config's input size;
    normalisation inside the graph, so the runtime and the trainer cannot disagree on it."""

    def __init__(self, net: RedNet) -> None:
        super().__init__()
        self.net = net
        c = net.config
        self.register_buffer(
            "rgb_mean", torch.tensor(c.rgb_mean).view(1, 3, 1, 1), persistent=False
        )
        self.register_buffer("rgb_std", torch.tensor(c.rgb_std).view(1, 3, 1, 1), persistent=False)
        # per input row, how far below the optical axis a pixel at 1 m depth is (metres): the
        # row's normalised image coordinate times tan(vfov / 2); the resize to the input keeps
        # rows proportional, so the camera's aspect gives the vertical field of view
        rows = (torch.arange(c.input_height, dtype=torch.float32) + 0.5) / c.input_height
        tan_half_v = math.tan(math.radians(c.hfov_deg) / 2.0) * c.camera_aspect
        self.register_buffer(
            "drop_per_m", ((2.0 * rows - 1.0) * tan_half_v).view(1, 1, -1, 1), persistent=False
        )

    def normalise(
        self, rgb: torch.Tensor, depth_m: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        c = self.net.config
        rgb = (rgb / 255.0 - self.rgb_mean) / self.rgb_std
        # "No reading" is mostly "too far" in a house: read it as the far end of the range,
        # as Habitat's clipped sensor (which the published weights saw) does.
        d = torch.where(depth_m > 0, depth_m, torch.full_like(depth_m, c.depth_max_m))
        depth = (torch.clamp(d / c.depth_max_m, 0.0, 1.0) - c.depth_mean) / c.depth_std
        if not c.height_channel:
            return rgb, depth
        height = c.camera_height_m - torch.clamp(d, 0.0, c.depth_max_m) * self.drop_per_m
        height = torch.clamp(height, *HEIGHT_RANGE_M)
        return rgb, torch.cat([depth, (height - HEIGHT_MEAN_M) / HEIGHT_STD_M], dim=1)

    def forward(self, rgb: torch.Tensor, depth_m: torch.Tensor) -> torch.Tensor:
        return self.net(*self.normalise(rgb, depth_m))

    def forward_train(self, rgb: torch.Tensor, depth_m: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return self.net.forward_train(*self.normalise(rgb, depth_m))


def build_rednet(config: RedNetConfig | str) -> RedNet:
    return RedNet(rednet_config(config) if isinstance(config, str) else config)


def deep_supervision_loss(
    outputs: tuple[torch.Tensor, ...], labels: torch.Tensor, weight: torch.Tensor | None = None
) -> torch.Tensor:
    """RedNet's training loss: the mean of the cross-entropies of the full-resolution logits and
    of each side output against the labels resized (nearest) to its size."""
    losses = []
    for out in outputs:
        target = labels
        if out.shape[-2:] != labels.shape[-2:]:
            target = F.interpolate(labels[:, None].float(), size=out.shape[-2:], mode="nearest")
            target = target[:, 0].long()
        losses.append(F.cross_entropy(out, target, weight=weight))
    return torch.stack(losses).mean()


def lovasz_softmax_loss(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """The Lovasz-softmax loss (Berman et al. 2018): a convex surrogate of 1 - IoU per class,
    averaged over the classes present in the batch's labels. Cross-entropy rewards pixels, so
    the large classes win; this rewards each class's IoU alike, which is what a small target
    needs to be mapped at all."""
    probs = F.softmax(logits, dim=1).permute(0, 2, 3, 1).reshape(-1, logits.shape[1])
    flat = labels.reshape(-1)
    losses = []
    for c in torch.unique(flat):
        fg = (flat == c).float()
        errors = (fg - probs[:, c]).abs()
        errors_sorted, order = torch.sort(errors, descending=True)
        fg_sorted = fg[order]
        # gradient of the Lovasz extension of the Jaccard loss at the sorted errors
        gts = fg_sorted.sum()
        intersection = gts - fg_sorted.cumsum(0)
        union = gts + (1.0 - fg_sorted).cumsum(0)
        jaccard = 1.0 - intersection / union
        jaccard = torch.cat([jaccard[:1], jaccard[1:] - jaccard[:-1]])
        losses.append(torch.dot(errors_sorted, jaccard))
    return torch.stack(losses).mean()


def segmenter_loss(
    outputs: tuple[torch.Tensor, ...],
    labels: torch.Tensor,
    weight: torch.Tensor | None = None,
    lovasz_weight: float = 0.0,
) -> torch.Tensor:
    """The training loss: :func:`deep_supervision_loss`, plus ``lovasz_weight`` times the
    Lovasz-softmax of the full-resolution logits."""
    loss = deep_supervision_loss(outputs, labels, weight)
    if lovasz_weight > 0.0:
        loss = loss + lovasz_weight * lovasz_softmax_loss(outputs[0], labels)
    return loss


# ---- checkpoints ------------------------------------------------------------------------------

_DATAPARALLEL = "module."
# SemExp / PONI-derived checkpoints renamed the heads when they retrained them on MP3D classes.
_HEAD_RENAMES = {
    "final_deconv_custom.": "final_deconv.",
    "out5_conv_custom.": "out5_conv.",
    "out4_conv_custom.": "out4_conv.",
    "out3_conv_custom.": "out3_conv.",
    "out2_conv_custom.": "out2_conv.",
}
# Checkpoints written by torch before 0.4.1 have no BatchNorm step counters; they are not
# weights (only momentum=None reads them), so their absence is allowed.
_OPTIONAL_SUFFIX = ".num_batches_tracked"


def published_key(key: str) -> str:
    """A published checkpoint's parameter name in our naming (no ``module.``, no ``_custom``)."""
    while key.startswith(_DATAPARALLEL):
        key = key[len(_DATAPARALLEL) :]
    for old, new in _HEAD_RENAMES.items():
        if key.startswith(old):
            return new + key[len(old) :]
    return key


def _fail(path: Path, problem: str) -> RedNetCheckpointError:
    return RedNetCheckpointError(f"RedNet checkpoint {path}: {problem}")


def read_checkpoint(path: str | Path) -> tuple[str, dict[str, torch.Tensor], dict[str, Any]]:
    """``(format, state_dict in our naming, the rest of the file)`` of a RedNet checkpoint:
    ``ours`` (``format``, ``config``, ``model``), ``semexp`` (``model_state``, as PONI and the
    Habitat ObjectNav code ship it), ``original`` (``state_dict``, the RedNet repository's
    ``save_ckpt``) or ``state_dict`` (a bare state dict); one :class:`RedNetCheckpointError` for anything else."""
    path = Path(path)
    if not path.is_file():
        raise _fail(path, "no such file")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise _fail(path, f"not a torch checkpoint ({type(exc).__name__}: {first[:200]})") from None
    if not isinstance(data, Mapping):
        raise _fail(path, f"holds a {type(data).__name__}, expected a dict")
    if data.get("format") == CHECKPOINT_FORMAT:
        fmt, state = "ours", data.get("model")
    elif "model_state" in data:
        fmt, state = "semexp", data["model_state"]
    elif "state_dict" in data:
        fmt, state = "original", data["state_dict"]
    elif data and all(isinstance(v, torch.Tensor) for v in data.values()):
        fmt, state = "state_dict", data
    else:
        keys = ", ".join(sorted(map(str, data))[:8])
        raise _fail(
            path,
            f"has no weights: expected a 'model_state' (SemExp / PONI), 'state_dict' (RedNet) "
            f"or lrognav checkpoint, found keys {keys or 'none'}",
        )
    if not isinstance(state, Mapping) or not all(
        isinstance(v, torch.Tensor) for v in state.values()
    ):
        raise _fail(path, f"its {fmt} weights are not a mapping of names to tensors")
    renamed: dict[str, torch.Tensor] = {}
    for key, value in state.items():
        new = published_key(str(key))
        if new in renamed:
            raise _fail(path, f"two tensors map to {new!r}")
        renamed[new] = value
    rest = {k: v for k, v in data.items() if k not in ("model", "model_state", "state_dict")}
    return fmt, renamed, rest


def _num_classes(path: Path, state: Mapping[str, torch.Tensor]) -> int:
    head = state.get("final_deconv.weight")
    if head is None or head.dim() != 4:
        raise _fail(path, "no final_deconv(_custom).weight of rank 4: not a RedNet")
    return int(head.shape[1])  # ConvTranspose2d weights are (in, out, kH, kW)


def _class_map_for(num_classes: int) -> str:
    for name, channels in CLASS_MAP_CHANNELS.items():
        if channels == num_classes:
            return name
    known = ", ".join(f"{n} ({c})" for n, c in CLASS_MAP_CHANNELS.items())
    raise ValueError(f"no class map for {num_classes} classes; known: {known}")


def load_rednet(
    path: str | Path, config: RedNetConfig | str | None = None, class_map: str | None = None
) -> tuple[RedNet, dict[str, Any]]:
    """The network in a checkpoint file, and what the file says about itself.

    ``config``: for a published file, the config to build (default ``published``; its class
    count comes from the file's head, its class map from ``class_map`` or the count); ours
    carries its config. Every tensor of the file must be used and fit, and every parameter of
    the network must come from the file: a :class:`RedNetCheckpointError` lists what does not.
    """
    path = Path(path)
    fmt, state, rest = read_checkpoint(path)
    if fmt == "ours":
        try:
            cfg = RedNetConfig.from_dict(rest["config"])
        except (KeyError, TypeError, ValueError) as exc:
            raise _fail(path, f"its config is not a RedNet config ({exc})") from None
    else:
        n = _num_classes(path, state)
        try:
            base = (
                rednet_config(config or "published")
                if not isinstance(config, RedNetConfig)
                else config
            )
            cfg = dataclasses.replace(base, num_classes=n, class_map=class_map or _class_map_for(n))
        except ValueError as exc:
            raise _fail(path, str(exc)) from None
    net = RedNet(cfg)
    want = net.state_dict()
    missing = [k for k in want if k not in state and not k.endswith(_OPTIONAL_SUFFIX)]
    unexpected = [k for k in state if k not in want]
    if missing or unexpected:
        parts = []
        if missing:
            parts.append(
                f"{len(missing)} missing ({', '.join(missing[:4])}{' ...' * (len(missing) > 4)})"
            )
        if unexpected:
            parts.append(
                f"{len(unexpected)} unexpected ({', '.join(unexpected[:4])}{' ...' * (len(unexpected) > 4)})"
            )
        raise _fail(
            path, f"its {fmt} weights do not fit RedNet config {cfg.name!r}: " + "; ".join(parts)
        )
    wrong = [
        f"{k} {tuple(state[k].shape)} != {tuple(v.shape)}"
        for k, v in want.items()
        if k in state and state[k].shape != v.shape
    ]
    if wrong:
        raise _fail(
            path,
            f"{len(wrong)} tensors have the wrong shape for config {cfg.name!r}: "
            + "; ".join(wrong[:3]),
        )
    full = {k: state.get(k, v) for k, v in want.items()}
    net.load_state_dict(full, strict=True)
    info = {
        "format": fmt,
        "tensors": len(state),
        "epoch": rest.get("epoch"),
        "config": cfg,
        **({"meta": rest} if fmt == "ours" else {}),
    }
    return net, info


def save_checkpoint(path: str | Path, net: RedNet, **extra: Any) -> Path:
    """Our checkpoint: ``format``, ``config``, ``model`` (the state dict) and ``extra``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(
        {
            "format": CHECKPOINT_FORMAT,
            "config": net.config.to_dict(),
            "model": net.state_dict(),
            **extra,
        },
        tmp,
    )
    tmp.replace(path)
    return path


def parameter_count(net: nn.Module) -> int:
    return sum(p.numel() for p in net.parameters())


def onnx_size_estimate_mb(net: nn.Module) -> float:
    """float32 weights in MB (what the .onnx will weigh, within a few percent)."""
    return 4 * sum(t.numel() for t in net.state_dict().values() if t.is_floating_point()) / 1e6


__all__ = [
    "CLASS_MAPS",
    "N_LABELS",
    "REDNET_CONFIGS",
    "SIZE_FIELDS",
    "RedNet",
    "RedNetCheckpointError",
    "RedNetConfig",
    "RedNetSegmenter",
    "build_rednet",
    "deep_supervision_loss",
    "lovasz_softmax_loss",
    "load_rednet",
    "read_checkpoint",
    "rednet_config",
    "same_weights",
    "save_checkpoint",
    "segmenter_loss",
]
