"""service_main for a service that owns its loop (``run=``): its config from flags, its status,
and one line on stderr with status 1 for a setup fault (a bad config, one of ``errors``)."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from lrognav.config import BusConfig
from lrognav.recording import RecordingError
from lrognav.transport.service import service_main


@dataclass(frozen=True)
class _Config:
    """A service that owns its loop."""

    steps: int = field(default=1, metadata={"help": "how many"})

    def __post_init__(self) -> None:
        if self.steps < 0:
            raise ValueError(f"steps must not be negative, got {self.steps}")


def test_run_gets_the_config_and_its_status_is_the_exit_status():
    seen: list[tuple[_Config, BusConfig]] = []

    def run(cfg: _Config, bus_cfg: BusConfig) -> int:
        seen.append((cfg, bus_cfg))
        return 3

    assert service_main("looper", _Config, argv=["--steps", "5", "--robot", "r7"], run=run) == 3
    assert seen[0][0] == _Config(steps=5) and seen[0][1].robot == "r7"


def test_a_setup_fault_is_one_line_and_status_1(capsys):
    def run(_cfg: _Config, _bus_cfg: BusConfig) -> int:
        raise RecordingError("cannot record to /nowhere/x.mcap: Permission denied")

    assert service_main("looper", _Config, argv=["--steps", "-1"], run=run) == 1
    assert capsys.readouterr().err == "looper: steps must not be negative, got -1\n"
    # Every lrognav error is one line: RecordingError has the common root.
    assert service_main("looper", _Config, argv=[], run=run) == 1
    assert capsys.readouterr().err == (
        "looper: cannot record to /nowhere/x.mcap: Permission denied\n"
    )


def test_errors_names_what_else_is_a_setup_fault(capsys):
    def run(_cfg: _Config, _bus_cfg: BusConfig) -> int:
        raise FileNotFoundError("no house file /nowhere/house.npz")

    status = service_main("looper", _Config, argv=[], run=run, errors=(FileNotFoundError,))
    assert status == 1
    assert capsys.readouterr().err == "looper: no house file /nowhere/house.npz\n"
    with pytest.raises(FileNotFoundError):  # not one of its errors: a traceback, as before
        service_main("looper", _Config, argv=[], run=run)


def test_service_main_takes_one_of_build_and_run():
    with pytest.raises(TypeError):
        service_main("looper", _Config, argv=[])
    with pytest.raises(TypeError):
        service_main("looper", _Config, lambda cfg, svc: None, [], run=lambda cfg, bus: 0)
