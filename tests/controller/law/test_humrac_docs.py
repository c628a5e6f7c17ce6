"""The HuMRAC and CLME docs state the defaults the code has: read from the docs, compared with the code."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from controller.law import clme
from controller.law.params import HumracParams, Limits

DOCS = Path(__file__).resolve().parents[3] / "docs"


def _section(text: str, title: str) -> str:
    start = text.index(f"## {title}")
    end = text.find("\n## ", start + 1)
    return text[start:] if end < 0 else text[start:end]


def _defaults_table() -> dict[str, object]:
    rows = re.findall(r"^\| `(\w+)` \| `([^`]*)` \|", _section((DOCS / "humrac.md").read_text(), "Defaults"), re.M)
    return {name: ast.literal_eval(value) for name, value in rows}


def _mismatches(table: dict[str, object]) -> list[str]:
    code = HumracParams()
    return [name for name, value in table.items() if getattr(code, name) != value]


def test_humrac_defaults_table_lists_every_field_with_the_codes_default():
    table = _defaults_table()
    assert set(table) == set(HumracParams.model_fields), "docs/humrac.md ## Defaults: add or remove rows"
    assert _mismatches(table) == [], "docs/humrac.md ## Defaults disagrees with controller.law.params.HumracParams"


def test_defaults_comparison_tells_a_wrong_row_apart():
    table = _defaults_table()
    assert _mismatches({**table, "leakage_per_s": 0.0}) == ["leakage_per_s"]
    assert _mismatches({**table, "clme_model": "linear"}) == ["clme_model"]


def test_prose_states_the_leakage_and_adaptive_bound_defaults():
    text = (DOCS / "humrac.md").read_text()
    leak = HumracParams().leakage_per_s
    assert f"`leakage_per_s`, {leak:g}/s by default" in text
    assert f"{Limits().adaptive_torque_max_nm:g} Nm by default" in text
    assert "0 by default" not in _section(text, "Choices the paper leaves open")


def test_clme_doc_names_the_default_estimator_and_its_held_out_error():
    text = (DOCS / "clme.md").read_text()
    default = HumracParams().clme_model
    assert clme.load().features == default
    m = re.search(r"default estimator: `(\w+)`, held-out angle RMSE ([0-9.]+) deg", text, re.I)
    assert m, "docs/clme.md must state 'default estimator: `NAME`, held-out angle RMSE X deg'"
    assert m.group(1) == default
    assert float(m.group(2)) == pytest.approx(clme.load().training.held_out_angle_rmse_deg, abs=0.005)
