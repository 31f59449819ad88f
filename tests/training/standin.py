"""A small stand-in for lrognav.models (same entry points), used until the real package lands."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, replace
from types import SimpleNamespace

import torch
from torch import nn

from lrognav.learning.inputs import N_OBJECTS, N_ROOMS


@dataclass(frozen=True)
class ModelConfig:
    name: str = "tiny"
    architecture: str = "swin"
    input_size_cells: int = 96
    top_k_rooms: int = 3
    width: int = 4

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> ModelConfig:
        return cls(**data)

    def config_hash(self) -> str:
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()[:12]


CONFIGS = {
    "tiny": ModelConfig(),
    "base": ModelConfig(name="base", width=16),
    "poni": ModelConfig(name="poni", architecture="unet"),
    "lrog-unet": ModelConfig(name="lrog-unet", architecture="unet"),
}
ABLATIONS = {"no-tokens": {}}


def model_config(name: str, ablation: str | None = None, **overrides) -> ModelConfig:
    return replace(CONFIGS[name], **overrides)


class StandIn(nn.Module):
    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        w = config.width
        self.body = nn.Sequential(nn.Conv2d(17, w, 3, padding=1), nn.ReLU())
        self.heads = nn.Conv2d(w, 2 * N_OBJECTS + 1, 1)
        self.swin = config.architecture == "swin"
        if self.swin:
            self.room_embedding = nn.Embedding(N_ROOMS + 1, w)
            self.object_embedding = nn.Embedding(N_OBJECTS, w)
            self.log_sigma = nn.Conv2d(w, 3, 1)
        names = ["object", "area", "o2r"]
        self.output_names = [*names, *(f"{n}_log_sigma" for n in names)] if self.swin else names

    def forward(
        self,
        map,
        room_index,
        room_weight,
        llm_room_index,
        llm_room_weight,
        target_index,
        distance,
        direction,
    ):  # noqa: ANN001, A002
        x = self.body(map)
        if self.swin:
            room = (self.room_embedding(room_index) * room_weight[..., None]).sum(1)
            x = x + (room + self.object_embedding(target_index))[..., None, None]
            x = x + distance.sum(1)[:, None, None, None] * 0.01
        y = self.heads(x)
        out = {
            "object": torch.sigmoid(y[:, :N_OBJECTS]),
            "area": torch.sigmoid(y[:, N_OBJECTS : N_OBJECTS + 1]),
            "o2r": torch.tanh(y[:, N_OBJECTS + 1 :]),
        }
        if self.swin:
            s = self.log_sigma(x)
            out.update(
                object_log_sigma=s[:, 0:1], area_log_sigma=s[:, 1:2], o2r_log_sigma=s[:, 2:3]
            )
        return out


def build_model(config: ModelConfig) -> StandIn:
    return StandIn(config)


def loss_for(outputs: dict, labels: dict, config: ModelConfig):  # noqa: ANN201
    mask = labels["loss_mask"].float()[:, None]
    terms = {}
    for name in ("object", "o2r"):
        err = (outputs[name] - labels[name]) ** 2 * mask
        terms[name] = (err.sum((2, 3)) / (mask.sum((2, 3)) + 1e-16)).mean()
    terms["area"] = ((outputs["area"] - labels["area"]) ** 2).mean()
    total = sum(terms.values())
    return total, terms


def api() -> SimpleNamespace:
    return SimpleNamespace(
        build_model=build_model,
        ModelConfig=ModelConfig,
        CONFIGS=CONFIGS,
        ABLATIONS=ABLATIONS,
        model_config=model_config,
        loss_for=loss_for,
    )
