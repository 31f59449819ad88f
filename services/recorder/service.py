"""The recorder process (``python -m services.recorder``, ``lrognav-recorder``); see README.md."""

from __future__ import annotations

import sys

from lrognav.config import load_config
from lrognav.recording import RecordingError
from lrognav.tools.record import RecorderConfig, run_recorder
from lrognav.transport.bus import BusError
from lrognav.transport.service import configure_logging


def main(argv: list[str] | None = None) -> int:
    configure_logging()
    try:
        cfg, bus_cfg = load_config(
            RecorderConfig, "recorder", sys.argv[1:] if argv is None else argv
        )
        return run_recorder(cfg, bus_cfg)
    except (BusError, RecordingError, ValueError) as exc:
        print(f"recorder: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
