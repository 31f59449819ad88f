"""Model cards inside ONNX files, and file digests for the cards beside them (no torch).

Every network's export (:mod:`lrognav.training.export`) and the room classifier's evaluation
(:mod:`lrognav.training.rooms`) write their card with :func:`write_card`; the run time reads it
back when it opens the model (:mod:`lrognav.inference.onnx_model`).
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

from lrognav.inference.onnx_model import MODEL_CARD_KEY, model_card_json

CARD_KEY = MODEL_CARD_KEY


def write_card(path: str | Path, card: dict[str, Any]) -> None:
    """Write ``card`` (JSON, sorted keys) into the model's metadata key :data:`CARD_KEY`,
    replacing whatever metadata was there."""
    import onnx

    proto = onnx.load(str(path))
    del proto.metadata_props[:]
    entry = proto.metadata_props.add()
    entry.key, entry.value = CARD_KEY, model_card_json(card)
    onnx.save(proto, str(path))


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
