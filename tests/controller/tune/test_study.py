"""A small tuning study end to end on the virtual patient (in-process and in a local pool)."""

import math

import pytest

from controller.errors import ParameterError
from controller.law.params import GainSchedule
from controller.tune import TuneOptions, run_study, tune_options
from controller.tune.space import check_within_bounds

TINY = dict(subject="S2", mode="viscimp", evaluations=9, seeds=1, heldout_seeds=1, seconds=3.0,
            heldout_seconds=3.0, popsize=4, workers=1)


@pytest.fixture(scope="module")
def tiny():
    seen = []
    r = run_study(TuneOptions(**TINY), progress=lambda d, n, b: seen.append((d, n, b)))
    return r, seen


def test_the_start_is_trial_zero_and_the_proposal_stays_in_bounds(tiny):
    r, seen = tiny
    assert [h["number"] for h in r["history"]] == list(range(9))
    assert r["history"][0]["start"] is True and "start" not in r["history"][1]
    assert r["history"][0]["hip_by_seed"] == {"0": r["history"][0]["hip_effort_nm_kg"]}
    assert r["study"]["start_cost"] == r["history"][0]["cost"]
    assert r["study"]["best_cost"] == min(h["cost"] for h in r["history"])
    check_within_bounds(r["proposal"])
    start = GainSchedule().model_dump(mode="json")
    for state, fields in r["proposal"].items():
        assert set(fields) <= {"K", "B"}  # ViscImp's gains only
        for f, v in fields.items():
            assert v != start[state][f]  # only what changed
    assert r["put_body"]["schedule"] == r["proposal"] and "suggested by" in r["put_body"]["reason"]
    for side in ("start", "proposal"):
        p = r["predicted"][side]
        assert p["seeds"] == [1000] and p["walks"] == 1 and math.isfinite(p["cost"]["mean"])
    assert r["improved"] == (r["predicted"]["proposal"]["cost"]["mean"] < r["predicted"]["start"]["cost"]["mean"])
    assert seen[-1][0] == seen[-1][1] == 9 and [d for d, _, _ in seen] == sorted(d for d, _, _ in seen)


def test_a_local_pool_gives_the_same_study(tiny):
    r, _ = tiny
    r2 = run_study(TuneOptions(**{**TINY, "workers": 2}))
    assert r2["study"]["engine"] == "local" and r2["study"]["workers"] == 2
    assert [h["cost"] for h in r2["history"]] == [h["cost"] for h in r["history"]]
    assert r2["proposal"] == r["proposal"] and r2["predicted"] == r["predicted"]


def test_a_stopped_study_makes_no_proposal_and_resumes_from_its_storage(tmp_path):
    url = f"sqlite:///{tmp_path / 'tuning.db'}"
    opts = {**TINY, "storage": url, "study_name": "resume"}
    calls = []
    r = run_study(TuneOptions(**opts), should_stop=lambda: calls.append(1) or len(calls) > 1)
    assert r["cancelled"] and r["proposal"] is None and r["predicted"] is None
    assert r["study"]["evaluations_done"] == 5  # trial 0 (the start) + one generation of 4
    r2 = run_study(TuneOptions(**opts))
    assert not r2["cancelled"] and r2["study"]["evaluations_done"] == 9
    assert r2["history"][:5] == r["history"]
    with pytest.raises(ParameterError, match="exists with other options"):
        run_study(TuneOptions(**{**opts, "seeds": 2}))


def test_bad_options_are_refused_naming_the_field():
    with pytest.raises(ParameterError, match="subject"):
        tune_options(mode="neurimp")
    with pytest.raises(ParameterError) as e:
        tune_options(height_m=2.5, mass_kg=80)
    assert e.value.problems[0]["field"] == "height_m"
    with pytest.raises(ParameterError, match=r"state1\.K"):
        run_study(TuneOptions(**{**TINY, "start": {"state1": {"K": 40}}}))
