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


class _Walks:
    """A scorer whose walk cost is a known sum: what each changed field of the schedule is worth."""

    def __init__(self, worth: dict[str, float], base: float):
        self.worth, self.base, self.calls = worth, base, []

    def score(self, items, seeds, seconds):
        start = GainSchedule().model_dump(mode="json")
        out = {}
        for key, sched in items:
            self.calls.append(key)
            gain = sum(w for f, w in self.worth.items()
                       if sched[f.split(".")[0]][f.split(".")[1]] != start[f.split(".")[0]][f.split(".")[1]])
            out[key] = [{"key": (key, s), "cost": self.base - gain, "hip_effort_nm_kg": 0.0} for s in seeds]
        return out


def _ranked(scorer, diff, best_cost):
    """`_rank` of ``diff`` (the best candidate's change, cost ``best_cost``; the start's is 20)."""
    from types import SimpleNamespace

    from controller.tune.space import SearchSpace
    from controller.tune.study import _rank

    start = GainSchedule()
    first = SimpleNamespace(value=20.0, user_attrs={"start": True, "hip_by_seed": {"0": 0.0}})
    best = SimpleNamespace(value=best_cost, user_attrs={})
    study = SimpleNamespace(best_trial=best, get_trials=lambda deepcopy=False: [first, best])
    return _rank(study, SearchSpace(start, "viscimp"), scorer, TuneOptions(**TINY), start, diff)


def test_the_changes_are_ranked_by_their_effect_and_those_worth_nothing_are_left_out():
    worth = {"state4.B": 3.0, "state1.K": 1.0, "state3.K": 0.01, "state1.B": 0.0}
    scorer = _Walks(worth, 20.0)
    diff = {"state1": {"K": 4.0, "B": 0.03}, "state3": {"K": 1.5}, "state4": {"B": 0.1}}
    proposal, changes = _ranked(scorer, diff, 20.0 - sum(worth.values()))
    assert [c["field"] for c in changes] == ["state4.B", "state1.K", "state3.K", "state1.B"]
    assert [c["effect_cost"] for c in changes] == [3.0, 1.0, 0.01, 0.0]
    assert [c["in_proposal"] for c in changes] == [True, True, False, False]
    assert proposal == {"state4": {"B": 0.1}, "state1": {"K": 4.0}}
    assert changes[0]["from"] == GainSchedule().state4.B and changes[0]["to"] == 0.1
    assert scorer.calls[-1] == "sparse"                 # the sparse proposal was walked before it was chosen


def test_a_sparse_proposal_that_loses_the_gain_is_not_made():
    class Together(_Walks):
        """Each change alone is worth little; the sparse proposal keeps none of the gain."""

        def score(self, items, seeds, seconds):
            out = super().score(items, seeds, seconds)
            for w in out.get("sparse", []):
                w["cost"] = 20.0
            return out

    diff = {"state1": {"K": 4.0}, "state2": {"K": 1.0}}
    proposal, changes = _ranked(Together({"state1.K": 4.0}, 20.0), diff, 16.0)
    assert [(c["field"], c["effect_cost"]) for c in changes] == [("state1.K", 4.0), ("state2.K", 0.0)]
    assert proposal == diff and all(c["in_proposal"] for c in changes)


def test_a_study_too_short_to_move_says_why_and_what_would_be_enough(tiny):
    r, _ = tiny
    if r["proposal"]:
        assert r["no_proposal"] is None and r["changes"] and {c["field"] for c in r["changes"] if c["in_proposal"]} \
            == {f"{s}.{f}" for s, fs in r["proposal"].items() for f in fs}
    else:
        n = r["no_proposal"]
        assert n["candidates"] == 8 and n["popsize"] == 4 and n["generations"] == 2
        assert n["minimum_evaluations"] == 13 and "at least 13 evaluations" in n["reason"]
