"""The shipped small RedNet: present, small, described by its card, and a segmenter that finds
objects in real renders of the random-look world (no torch needed)."""

from __future__ import annotations

import hashlib
import re

import numpy as np

from lrognav import stages
from lrognav.perception.rednet import default_model_path
from lrognav.stages import Frame, StageKind
from lrognav.world.procedural import generate_house
from lrognav.world.render import Renderer

MAX_BYTES = 15 * 1024 * 1024


def test_the_shipped_file_matches_its_card():
    path = default_model_path()
    assert path.is_file(), f"{path} is not shipped"
    assert path.stat().st_size <= MAX_BYTES
    card = path.with_suffix(".md").read_text()
    assert hashlib.sha256(path.read_bytes()).hexdigest() in card
    assert re.search(r"mIoU over the six goal categories 0\.\d+", card)
    assert "development floors" in card and "closed loop" in card.lower()


def test_the_default_rednet_backend_finds_objects_in_renders_it_never_saw():
    """Procedural house 4321 (never a training house: those are 0-199) in the default random
    look, at the default min_score: over frames that face objects, a good share of the object
    pixels are called objects and nearly no background pixel is (measured: recall 0.42, false
    0.007). Saying 'none' everywhere scores recall 0, 'object' everywhere a false rate of 1."""
    seg = stages.build(StageKind.SEGMENTER, "rednet", {"threads": 1})  # the shipped file
    house = generate_house(4321)
    rng = np.random.default_rng(0)
    cells = np.argwhere(house.navigable)
    hits = truth_px = called = false_px = background_px = frames = 0
    with Renderer(house, 160, 120) as r:
        for _ in range(300):
            row, col = cells[rng.integers(len(cells))]
            x, y = house.cell_to_world(row, col)
            f = r.render(x, y, float(rng.uniform(-np.pi, np.pi)))
            if (f.labels > 0).mean() < 0.1:
                continue
            labels = seg.segment(Frame(frames, depth_m=f.depth_m, rgb=f.rgb))
            assert labels.shape == f.labels.shape and labels.dtype == f.labels.dtype
            obj, pred = f.labels > 0, labels > 0
            hits += int((obj & pred).sum())
            truth_px += int(obj.sum())
            called += int(pred.sum())
            false_px += int((pred & ~obj).sum())
            background_px += int((~obj).sum())
            frames += 1
            if frames == 12:
                break
    assert frames == 12
    recall, false_rate = hits / truth_px, false_px / background_px
    print(f"object recall {recall:.2f}, false objects {false_rate:.3f} of background")
    assert recall > 0.25 and false_rate < 0.05
