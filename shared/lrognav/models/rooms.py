"""RoomNet: the small CNN of the ``trained`` room classifier (torch; training and export only).

Consumes RGB ``(N, 3, H, W)`` float in [0, 1] (the frames resized as the runtime resizes them,
:func:`lrognav.perception.rooms_onnx.image_input`); produces 19 logits, one per
``GIBSON_ROOMS`` entry. Normalised inside the graph, then five (or ``len(channels)``) 3x3
stride-2 conv + batch-norm + ReLU blocks, global average pooling, dropout, a linear layer.
Trained by :mod:`lrognav.training.rooms`, exported by
:func:`lrognav.training.export.export_room_net`.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from lrognav.categories import GIBSON_ROOMS

N_ROOMS = len(GIBSON_ROOMS)
# ImageNet statistics: the frames are rendered, so any fixed normalisation serves; these are
# the ones every torchvision backbone expects.
MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)


class RoomNet(nn.Module):
    def __init__(self, channels: Sequence[int], dropout: float) -> None:
        super().__init__()
        self.register_buffer("mean", torch.tensor(MEAN).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(STD).view(1, 3, 1, 1))
        layers: list[nn.Module] = []
        c_in = 3
        for c in channels:
            layers += [
                nn.Conv2d(c_in, c, 3, stride=2, padding=1, bias=False),
                nn.BatchNorm2d(c),
                nn.ReLU(inplace=True),
            ]
            c_in = c
        self.features = nn.Sequential(*layers)
        self.head = nn.Sequential(nn.Dropout(dropout), nn.Linear(c_in, N_ROOMS))

    def forward(self, rgb: torch.Tensor) -> torch.Tensor:
        x = (rgb - self.mean) / self.std
        x = self.features(x).mean(dim=(2, 3))
        return self.head(x)
