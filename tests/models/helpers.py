"""Random but fixed network inputs and labels for the model tests."""

from __future__ import annotations

import torch

from lrognav.inference.inputs import N_MAP_CHANNELS, N_OBJECTS, N_ROOMS, UNKNOWN_ROOM
from lrognav.models import ModelConfig


def random_inputs(config: ModelConfig, batch: int, seed: int = 0) -> dict[str, torch.Tensor]:
    """Inputs shaped and typed as ``inference.inputs.stack_inputs`` builds them."""
    g = torch.Generator().manual_seed(seed)
    s, k = config.input_size_cells, config.top_k_rooms
    present = torch.rand(batch, N_OBJECTS, generator=g) > 0.5
    angle = torch.rand(batch, N_OBJECTS, generator=g) * 6.283
    return {
        "map": (torch.rand(batch, N_MAP_CHANNELS, s, s, generator=g) > 0.8).float(),
        "room_index": torch.randint(0, UNKNOWN_ROOM + 1, (batch, 3), generator=g),
        "room_weight": torch.rand(batch, 3, generator=g),
        "llm_room_index": torch.randint(0, UNKNOWN_ROOM, (batch, k), generator=g),
        "llm_room_weight": torch.rand(batch, k, generator=g),
        "target_index": torch.randint(0, N_OBJECTS, (batch,), generator=g),
        "distance": torch.where(present, torch.rand(batch, N_OBJECTS, generator=g), -1.0),
        "direction": torch.stack([angle.cos(), angle.sin()], -1) * present[..., None],
        "room_map": torch.rand(batch, N_ROOMS, s, s, generator=g)
        * (torch.rand(batch, 1, s, s, generator=g) > 0.5),
    }


def learnable_labels(inputs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Labels that are a smooth function of the map, so a network can fit them."""
    m = inputs["map"]
    blur = torch.nn.functional.avg_pool2d(m, 5, stride=1, padding=2, count_include_pad=False)
    obj = blur[:, 2:]
    return {
        "object": obj,
        "area": blur[:, :1],
        "o2r": (obj * 2.0 - blur[:, 1:2]).clamp(-1.0, 1.0),
        "loss_mask": (m[:, 0] + m[:, 1]) > 0,
        "support": m[:, 0] > 0,
    }
