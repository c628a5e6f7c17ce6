"""One German word per thing in every text a user reads (docs/dashboard.md, "German terms")."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: Variants the glossary refuses, with the word to use instead.
REFUSED = {r"Schwungbeugung": "Schwungflexion", r"Not-Aus|NOT-AUS": "Not-Halt", r"Abstimmung": "Optimierung",
           r"Grösse": "Größe", r"(virtuell|simuliert)e[nr]? Patient": "virtuelle / simulierte Person",
           r"über Schritte|pro Schritt\b": "Doppelschritt"}


def _german_texts() -> dict[str, str]:
    from sessions.report_text import CATALOGUE

    messages = (ROOT / "web" / "messages.js").read_text()
    de = messages[messages.index("const de = {"):]
    out = {"web/messages.js (de)": de, "sessions/report_text.py (de)": "\n".join(CATALOGUE["de"].values())}
    for folder in ("protocols", "instruments"):
        for f in sorted((ROOT / "sessions" / folder).glob("*.json")):
            out[f"sessions/{folder}/{f.name}"] = json.dumps(json.loads(f.read_text()).get("translations", {}),
                                                            ensure_ascii=False)
    return out


@pytest.mark.parametrize("where", sorted(_german_texts()))
def test_german_texts_use_the_glossarys_words(where):
    text = _german_texts()[where]
    for refused, use in REFUSED.items():
        found = re.findall(rf"[^\n]{{0,40}}(?:{refused})[^\n]{{0,40}}", text)
        assert not found, f"{where}: {found[:3]}: use {use!r}"


def test_every_shipped_protocol_and_questionnaire_speaks_german():
    from sessions.instruments import load_instruments
    from sessions.protocol import load_protocols

    for p in load_protocols(None).values():
        assert set(p.translations.get("de", {})) == {"title", "description"}, p.id
    for inst in load_instruments().values():
        english = {k for k in inst.text_keys() if not re.fullmatch(r"[^.]+\.choices\.(first|second)", k)}
        assert set(inst.translations.get("de", {})) == english, (inst.id, english - set(inst.translations["de"]))
