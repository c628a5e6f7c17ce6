"""Protocols (Table III built in, custom ones as data), plans with randomised order, progress; instruments."""

from __future__ import annotations

import json
import types
from pathlib import Path

import pytest

import sessions
from sessions.instruments import InstrumentError, latest, load_instruments, validate_answers
from sessions.models import TrialMarks
from sessions.protocol import ProtocolError, builtin_protocols, load_protocols, make_plan, progress


def test_built_in_protocol_is_table_iii():
    p = builtin_protocols()["pagel2017"]
    assert [(c.label, c.modes) for c in p.conditions] == [
        ("1", ("viscimp", "neurimp")), ("2", ("neurimp", "neurimp+humrac")), ("3", ("viscimp", "viscimp+humrac"))]
    assert p.speed_m_s == pytest.approx(2.7 / 3.6, abs=0.01) and p.mode_min_s >= 120
    assert p.familiarisation == ("viscimp", "neurimp") and 2 * p.familiarisation_min_s >= 600
    plan = make_plan(p)
    kinds = [(s.kind, s.condition, s.slot, s.mode) for s in plan.steps]
    assert kinds == [("walk", "F", 0, "viscimp"), ("walk", "F", 0, "neurimp"),
                     ("walk", "1", 1, "viscimp"), ("walk", "1", 2, "neurimp"), ("questionnaire", "1", 0, None),
                     ("walk", "2", 1, "neurimp"), ("walk", "2", 2, "neurimp+humrac"), ("questionnaire", "2", 0, None),
                     ("walk", "3", 1, "viscimp"), ("walk", "3", 2, "viscimp+humrac"), ("questionnaire", "3", 0, None)]


def test_randomised_plan_is_seeded_recorded_and_complete():
    p = builtin_protocols()["pagel2017"]
    orders = set()
    for seed in range(20):
        a = make_plan(p, randomise=True, seed=seed)
        assert a == make_plan(p, randomise=True, seed=seed)   # the seed reproduces the order
        assert a.seed == seed and sorted(a.condition_order) == ["1", "2", "3"]
        for q in (s for s in a.steps if s.kind == "questionnaire"):
            walks = [s for s in a.steps if s.kind == "walk" and s.condition == q.condition]
            assert q.presented == tuple(w.mode for w in walks) and {w.slot for w in walks} == {1, 2}
            assert walks[-1].index == q.index - 1
        orders.add((a.condition_order, tuple(s.slot for s in a.steps)))
    assert len(orders) > 5
    drawn = make_plan(p, randomise=True)
    assert drawn.seed is not None


def test_custom_protocol_file_and_its_errors(tmp_path):
    (tmp_path / "protocols").mkdir()
    doc = {"id": "mine", "version": 2, "title": "two modes", "conditions": [{"label": "A", "modes": ["neurimp",
                                                                                                     "neurimp+humrac"]}]}
    (tmp_path / "protocols" / "mine.json").write_text(json.dumps(doc))
    assert load_protocols(tmp_path)["mine"].version == 2
    doc["conditions"][0]["modes"] = ["neurimp", "fast"]
    (tmp_path / "protocols" / "mine.json").write_text(json.dumps(doc))
    with pytest.raises(ProtocolError, match=r"mine.json: conditions\.0\.modes\.1"):
        load_protocols(tmp_path)


def _t(step, status="done", dur=200.0, tid=1):
    return types.SimpleNamespace(id=tid, step_index=step, status=status, started_at=0.0, ended_at=dur,
                                 marks=TrialMarks(), accepted_by=None)


def test_progress_needs_the_minimum_walking_time():
    plan = make_plan(builtin_protocols()["pagel2017"])
    assert progress(plan, [], [])["current"] == 0
    done_fam = [_t(0, dur=300), _t(1, dur=300)]
    assert progress(plan, done_fam, [])["current"] == 2
    short = [*done_fam, _t(2, dur=60)]           # < 2 min: the walk is due again
    assert progress(plan, short, [])["current"] == 2
    running = [*done_fam, _t(2, status="running", dur=None, tid=7)]
    p = progress(plan, running, [])
    assert p["running_trial"] == 7 and p["next"] == 3
    ok = [*done_fam, _t(2), _t(3)]
    assert progress(plan, ok, [])["current"] == 4   # the questionnaire
    resp = [types.SimpleNamespace(step_index=4)]
    assert progress(plan, ok, resp)["current"] == 5


def test_instruments_are_versioned_data_with_validation(tmp_path):
    inst = latest(load_instruments(), "pagel2017-table5")
    a = inst.item("A1")
    assert (a.min, a.max, a.anchors["1"], a.anchors["5"]) == (1, 5, "too easy", "too difficult")
    assert inst.item("B").anchors == {"1": "not at all", "5": "absolutely"}
    assert inst.item("C").anchors == {"1": "much worse", "5": "much better"}
    assert [c.value for c in inst.item("D").choices] == ["first", "second", "none"]
    vas = latest(load_instruments(), "comfort-vas")
    assert validate_answers(vas, {"comfort": 55.5, "handrails": "no"}) == []
    for bad in (float("nan"), float("inf"), True, "50"):
        assert [q["field"] for q in validate_answers(vas, {"comfort": bad, "handrails": "no"})] == ["answers.comfort"]
    pagel = latest(load_instruments(), "pagel2017-table5")
    for bad in (float("nan"), float("-inf"), 2.5, False, "3", 1e300):
        p = validate_answers(pagel, {"A1": bad, "A2": 1, "C": 3, "D": "none"}, humrac_in_pair=False)
        assert [q["field"] for q in p] == ["answers.A1"], bad
    p = validate_answers(vas, {"comfort": 101, "handrails": "no", "remarks": "x" * 3000})
    assert [q["field"] for q in p] == ["answers.comfort", "answers.remarks"]
    (tmp_path / "instruments").mkdir()
    changed = json.loads(vas.model_dump_json())
    changed["title"] = "changed without a new version"
    (tmp_path / "instruments" / "v.json").write_text(json.dumps(changed))
    with pytest.raises(InstrumentError, match="raise the version"):
        load_instruments(tmp_path)
    changed["version"] = 2
    (tmp_path / "instruments" / "v.json").write_text(json.dumps(changed))
    assert latest(load_instruments(tmp_path), "comfort-vas").version == 2


def test_a_translation_of_a_text_the_file_does_not_have_is_refused(tmp_path):
    inst = json.loads((Path(sessions.__file__).parent / "instruments" / "comfort-vas.json").read_text())
    inst.update(id="typo", translations={"de": {"comfort.txt": "Wie angenehm?"}})
    (tmp_path / "instruments").mkdir()
    (tmp_path / "instruments" / "typo.json").write_text(json.dumps(inst))
    with pytest.raises(InstrumentError, match=r"comfort\.txt"):
        load_instruments(tmp_path)
    de = latest(load_instruments(None), "comfort-vas").in_language("de")
    assert de.item("handrails").choices[1].label == "manchmal" and de.item("remarks").text == "Anmerkungen"
    assert latest(load_instruments(None), "comfort-vas").in_language("en").item("remarks").text == "Remarks"
