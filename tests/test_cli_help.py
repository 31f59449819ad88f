"""Every command's help renders (argparse formats help lazily, so a bad string only fails here)."""

from __future__ import annotations

import pytest

from lrognav.cli import build_parser, main


def _commands() -> list[list[str]]:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    out = [[]]
    for name, p in sub.choices.items():
        out.append([name])
        for a in p._actions:
            if a.__class__.__name__ == "_SubParsersAction":
                out += [[name, child] for child in a.choices]
    return out


@pytest.mark.parametrize("argv", _commands(), ids=lambda a: " ".join(a) or "lrognav")
def test_help_renders(argv, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main([*argv, "--help"])
    assert exit_info.value.code == 0
    assert "usage:" in capsys.readouterr().out
