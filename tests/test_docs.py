"""The repository carries its own docs: nothing points outside it, and every section the
code cites exists."""

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _tracked_text_files() -> list[Path]:
    listed = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True,
                            check=True).stdout.split()
    paths = [ROOT / p for p in listed
             if p.endswith((".py", ".md", ".toml", ".sh", ".txt", ".json", ".xml"))]
    return [p for p in paths if p.is_file()]


@pytest.mark.process
def test_no_file_refers_outside_the_repository():
    # The checkout's neighbour folder of the project's planning notes is not in a clone.
    neighbour = ".." + "/shared"   # spelt in two so that this file does not match itself
    outside = [str(p.relative_to(ROOT)) for p in _tracked_text_files()
               if neighbour in p.read_text(encoding="utf-8", errors="replace")]
    assert outside == []


@pytest.mark.process
def test_every_cited_reference_section_exists():
    sections = set(re.findall(r"^## (\d+)\. ", (ROOT / "docs" / "reference.md").read_text(),
                              re.M))
    cited = {}
    for path in _tracked_text_files():
        for number in re.findall(r"docs/reference\.md §(\d+)", path.read_text(
                encoding="utf-8", errors="replace")):
            cited.setdefault(number, str(path.relative_to(ROOT)))
    assert cited and set(cited) <= sections, {n: f for n, f in cited.items()
                                              if n not in sections}
