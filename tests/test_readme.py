"""The README stays true: its topic table is the table in topics.py, CI runs its test command."""

from __future__ import annotations

import re
from pathlib import Path

from lrognav.topics import markdown_table

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _commands() -> list[str]:
    return re.findall(r"```bash\n(.+?)\n```", README, re.S)


def test_readme_topic_table_matches_topics_py():
    table = README.split("<!-- topics:begin -->")[1].split("<!-- topics:end -->")[0].strip()
    assert table == markdown_table("<robot>")


def test_ci_runs_the_readme_test_command():
    test_cmd = next(c for c in _commands() if c.endswith("pytest"))
    assert test_cmd in (ROOT / ".ci" / "run").read_text().splitlines()


def test_readme_lists_every_service():
    for card in (ROOT / "services").glob("*/README.md"):
        assert f"services/{card.parent.name}/README.md" in README
