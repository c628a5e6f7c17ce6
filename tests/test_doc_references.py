"""Every test file and test that a text file of the repository names exists (docs, README, code, TOML,
the web UI, the CI script, the data files' provenance), so a moved or renamed test leaves no reference
behind."""

from __future__ import annotations

import re
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: A test file by its path under tests/ or by its bare name, optionally with ``::`` and a test function.
REFERENCE = re.compile(r"(?<![\w/.])((?:tests/[\w/]+/)?(test_\w+\.py))(?:::(test_\w+))?")


#: Text files by suffix (and the extension-less CI script); generated and vendored files are left out.
TEXT = {".py", ".md", ".toml", ".js", ".html", ".css", ".json", ".txt", ".cfg", ".ini", ".yml", ".yaml", ".sh"}
SKIPPED = {".git", "tests/artifacts", "web/vendor", "build", "dist", ".venv", ".mypy_cache", ".ruff_cache",
           ".pytest_cache", ".hypothesis"}


def _sources() -> list[Path]:
    out = []
    for p in ROOT.rglob("*"):
        rel = p.relative_to(ROOT).as_posix()
        if any(rel == s or rel.startswith(s + "/") for s in SKIPPED) or ".egg-info" in rel or "__pycache__" in rel:
            continue
        if p.is_file() and (p.suffix in TEXT or rel == ".ci/run"):
            out.append(p)
    return out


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
