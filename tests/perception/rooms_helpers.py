"""Room models made here for the tests: a RoomNet trained a few steps on frames (exported the
way ``lrognav train-rooms`` exports it), and frames of synthetic colour fields."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lrognav.categories import GIBSON_ROOMS
from lrognav.learning.rooms_frames import RoomFrames


def colour_frames(n: int = 64, seed: int = 0, height: int = 48, width: int = 64) -> RoomFrames:
    """Frames whose room is written in their colour (room r: a field of hue r / 19 with noise):
    a classifier that learns anything learns these."""
    rng = np.random.default_rng(seed)
    room = rng.integers(0, len(GIBSON_ROOMS), n)
    base = np.stack(
        [
            128 + 100 * np.cos(2 * np.pi * room / len(GIBSON_ROOMS)),
            128 + 100 * np.sin(2 * np.pi * room / len(GIBSON_ROOMS)),
            40 + 10 * (room % 4),
        ],
        axis=1,
    )
    rgb = base[:, None, None, :] + rng.normal(0, 8, (n, height, width, 3))
    return RoomFrames(
        rgb=np.clip(rgb, 0, 255).astype(np.uint8),
        room=room.astype(np.int64),
        agent_room=room.astype(np.int64),
        house=np.array([f"synthetic-{i % 4}" for i in range(n)]),
        pose=np.zeros((n, 3)),
        meta={"synthetic": True},
    )


def trained_model(path: Path, frames: RoomFrames | None = None, steps: int = 5):
    """A RoomNet trained ``steps`` steps and exported with its card to ``path``; returns the
    path and the training result (its ``model`` is the torch network)."""
    import torch

    from lrognav.training import rooms as tr
    from lrognav.training.export import export_room_net

    torch.set_num_threads(1)
    frames = frames if frames is not None else colour_frames()
    config = tr.RoomTrainConfig(
        height=24, width=32, channels=(8, 16, 16), steps=steps, batch_size=16, log_every_steps=5
    )
    result = tr.train(frames, config, log=lambda _s: None)
    card = export_room_net(result, path, frames, {"note": "test model"})
    assert card["parity_max_abs"] <= 1e-4
    return path, result
