"""PONI's UNet goal predictor and the release's three-decoder variant (lrog_spec 4.1).

Consumes the 17-channel map ``(B, 17, S, S)`` (S a multiple of 16) and a
:class:`~.config.ModelConfig`; produces ``"object"`` ``(B, 15, S, S)`` and ``"area"``
``(B, 1, S, S)`` (sigmoid) and, for ``"lrog-unet"``, ``"o2r"`` ``(B, 15, S, S)`` (tanh, or a
sigmoid for the positive-only O2R ablation). The forward takes the same inputs as the Swin-Unet
(``INPUT_NAMES``) so a trainer and the runtime call every model alike; the token inputs are
ignored, as in the release (the exported ONNX graph then has only the ``map`` input).

Structure as PONI: ``double_conv`` = [3x3 conv, BN, ReLU] x 2; a 1x1 conv 17 -> embedding,
``inc`` double_conv -> nsf, four max-pool downs (nsf, 2, 4, 8, 8 nsf), and per decoder four
bilinear (align_corners) ups with skip concatenation and a 1x1 conv out. PONI's object decoder
has 17 channels and its loss skips floor and wall; ours predicts the 15 object channels only.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from lrognav.inference.inputs import HEAD_CHANNELS, N_MAP_CHANNELS
from lrognav.models.config import ModelConfig
from lrognav.models.swin_unet import map_input


class DoubleConv(nn.Sequential):
    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__(
            nn.Conv2d(c_in, c_out, 3, padding=1),
            nn.BatchNorm2d(c_out),
            nn.ReLU(inplace=True),
            nn.Conv2d(c_out, c_out, 3, padding=1),
            nn.BatchNorm2d(c_out),
            nn.ReLU(inplace=True),
        )


class Down(nn.Sequential):
    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__(nn.MaxPool2d(2), DoubleConv(c_in, c_out))


class Up(nn.Module):
    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        self.conv = DoubleConv(c_in, c_out)

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        x = F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=True)
        return self.conv(torch.cat([skip, x], dim=1))


class UNetEncoder(nn.Module):
    def __init__(self, nsf: int, embedding: int, channels: int = N_MAP_CHANNELS) -> None:
        super().__init__()
        self.embed = nn.Conv2d(channels, embedding, 1)
        self.inc = DoubleConv(embedding, nsf)
        self.downs = nn.ModuleList(
            [
                Down(nsf, 2 * nsf),
                Down(2 * nsf, 4 * nsf),
                Down(4 * nsf, 8 * nsf),
                Down(8 * nsf, 8 * nsf),
            ]
        )

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        features = [self.inc(self.embed(x))]
        for down in self.downs:
            features.append(down(features[-1]))
        return features


class UNetDecoder(nn.Module):
    def __init__(self, nsf: int, n_out: int) -> None:
        super().__init__()
        self.ups = nn.ModuleList(
            [Up(16 * nsf, 4 * nsf), Up(8 * nsf, 2 * nsf), Up(4 * nsf, nsf), Up(2 * nsf, nsf)]
        )
        self.out = nn.Conv2d(nsf, n_out, 1)

    def forward(self, features: list[torch.Tensor]) -> torch.Tensor:
        x = features[-1]
        for up, skip in zip(self.ups, reversed(features[:-1]), strict=True):
            x = up(x, skip)
        return self.out(x)


class PoniUNet(nn.Module):
    """PONI's UNet with one decoder per ``config.decoders``; ``forward`` takes ``INPUT_NAMES``."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        if config.architecture != "unet":
            raise ValueError(f"PoniUNet needs architecture 'unet', got {config.architecture!r}")
        self.config = config
        self.output_names = config.head_names
        self.encoder = UNetEncoder(config.unet_nsf, config.unet_embedding, config.input_channels)
        self.decoders = nn.ModuleDict(
            {name: UNetDecoder(config.unet_nsf, HEAD_CHANNELS[name]) for name in config.decoders}
        )

    def forward(
        self,
        map: torch.Tensor,
        room_index: torch.Tensor | None = None,
        room_weight: torch.Tensor | None = None,
        llm_room_index: torch.Tensor | None = None,
        llm_room_weight: torch.Tensor | None = None,
        target_index: torch.Tensor | None = None,
        distance: torch.Tensor | None = None,
        direction: torch.Tensor | None = None,
        room_map: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        features = self.encoder(map_input(self.config, map, room_map))
        out = {}
        for name, decoder in self.decoders.items():
            y = decoder(features)
            tanh = name == "o2r" and self.config.o2r_negative
            out[name] = torch.tanh(y) if tanh else torch.sigmoid(y)
        return out
