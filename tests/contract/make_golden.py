"""Write the golden payloads: ``python tests/contract/make_golden.py`` (only for a NEW version).

Golden files pin the wire format: once a version ships, its file must never change. A breaking
change gets a new message version and a new golden file beside the old one.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from samples import sample_messages

from lrognav import codec

GOLDEN = Path(__file__).parent.parent / "data" / "golden"

if __name__ == "__main__":
    GOLDEN.mkdir(parents=True, exist_ok=True)
    for schema_id, msg in sample_messages().items():
        path = GOLDEN / (schema_id.replace("/", "_") + ".msgpack")
        if path.exists() and "--force" not in sys.argv:
            print(f"keep {path.name}")
            continue
        path.write_bytes(codec.encode(msg))
        print(f"wrote {path.name}")
