"""Every test file and test that the docs, the README and the code's docstrings name exists, so a
moved or renamed test leaves no reference behind."""

from __future__ import annotations

import re
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: A test file by its path under tests/ or by its bare name, optionally with ``::`` and a test function.
REFERENCE = re.compile(r"(?<![\w/.])((?:tests/[\w/]+/)?(test_\w+\.py))(?:::(test_\w+))?")


def _sources() -> list[Path]:
    code = [p for d in ("controller", "server", "sessions", "tests") for p in (ROOT / d).rglob("*.py")]
    return [*ROOT.glob("*.md"), *(ROOT / "docs").glob("*.md"), *code]


def _broken_references() -> list[str]:
    by_name = defaultdict(list)
    for p in (ROOT / "tests").rglob("test_*.py"):
        by_name[p.name].append(p)
    broken = []
    for src in _sources():
        for ref, name, test in REFERENCE.findall(src.read_text(encoding="utf-8")):
            files = [ROOT / ref] if "/" in ref else by_name[name]
            files = [f for f in files if f.exists()]
            if not files:
                broken.append(f"{src.relative_to(ROOT)}: {ref} does not exist")
            elif test and not any(re.search(rf"^\s*(?:async )?def {test}\b", f.read_text(), re.M) for f in files):
                broken.append(f"{src.relative_to(ROOT)}: {ref} has no {test}")
    return broken


def test_every_named_test_file_and_test_exists():
    broken = _broken_references()
    assert not broken, "fix these references (the test moved or was renamed):\n" + "\n".join(broken)
