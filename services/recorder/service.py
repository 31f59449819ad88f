"""The recorder process (``python -m services.recorder``, ``lrognav-recorder``); see README.md."""

from __future__ import annotations

import sys

from lrognav.tools.record import RecorderConfig, run_recorder
from lrognav.transport.service import service_main


def main(argv: list[str] | None = None) -> int:
    return service_main("recorder", RecorderConfig, argv=argv, run=run_recorder)


if __name__ == "__main__":
    sys.exit(main())
