"""A tuning study: CMA-ES over one model's per-state gains on the virtual patient, stored by optuna.

`run_study` scores the start schedule, then asks optuna's CMA-ES sampler for one generation of
candidates at a time, scores each candidate on ``seeds`` walks (the patient scaled across the
+-5 % band of height and mass, `controller.tune.objective.body_factors`), and tells the mean
cost back. The best candidate's changes are then ranked by what each one alone is worth (the
best candidate without it, on the tuning seeds), those worth nothing are left out when the rest
keep most of the gain, and the proposal and the start are re-scored on held-out seeds; that is
the prediction a therapist sees. Candidates are asked and told in this process in a fixed order,
so a study's trials are the same whichever engine ran the walks.
"""

from __future__ import annotations

import contextlib
import math
import time
import warnings
from collections.abc import Callable
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from ..errors import ParameterError
from ..law.params import CONTROL_MODES, GainSchedule, field_bounds, merge_schedule, parse
from ..sim.patient.plant import SUBJECTS, PatientOptions
from ..sim.patient.walk import config_for
from .engines import engine
from .objective import HELDOUT_SEED0, add_hip_excess, walk_task
from .space import MIN_GENERATIONS, SearchSpace, check_within_bounds, default_popsize

#: the cost of a candidate the schedule's validation refused (never scored)
REFUSED_COST = 1e3
#: a change is left out of the proposal when dropping it costs less than this share of the gain
#: and the changes kept still give `SPARSE_KEEP` of the best candidate's gain on the tuning seeds
NEGLIGIBLE_SHARE = 0.05
SPARSE_KEEP = 0.75
Progress = Callable[[int, int, float | None], None]


class TuneOptions(BaseModel):
    """One tuning study: who, which mode, how many evaluations, where they run and are stored."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    subject: Literal["S1", "S2", "A"] | None = Field(default=None, description="a subject of the paper")
    height_m: float | None = Field(default=None, ge=1.4, le=2.1, description="body height, m (without subject)")
    mass_kg: float | None = Field(default=None, ge=40, le=150, description="body mass, kg (without subject)")
    mode: Literal["viscimp", "neurimp", "viscimp+humrac", "neurimp+humrac"] = "neurimp"
    evaluations: int = Field(default=200, ge=2, le=10_000, description="candidates scored")
    seeds: int = Field(default=2, ge=1, le=20, description="tuning walks per candidate (seeds 0..K-1)")
    heldout_seeds: int = Field(default=3, ge=1, le=20, description="held-out walks for the start and the proposal")
    seconds: float = Field(default=30.0, ge=2, le=600, description="walking time of a tuning walk, s")
    heldout_seconds: float = Field(default=60.0, ge=2, le=600, description="walking time of a held-out walk, s")
    thresholds: bool = Field(default=False, description="also vary set-points and exit thresholds")
    popsize: int | None = Field(default=None, ge=4, le=200, description="candidates per CMA-ES generation")
    sigma0: float = Field(default=0.2, gt=0, le=1, description="CMA-ES initial step, unit-cube coordinates")
    sampler_seed: int = Field(default=0, ge=0)
    start: dict[str, Any] | None = Field(default=None, description="a GainSchedule (change) as JSON; None: Table I")
    workers: int | None = Field(default=None, ge=1, le=512, description="local processes (None: all cores)")
    ray_address: str | None = Field(default=None, max_length=300, description="a Ray cluster, or 'local'")
    nice: int = Field(default=0, ge=0, le=19, description="niceness of the local worker processes")
    storage: str | None = Field(default=None, max_length=1000, description="optuna storage URL (None: in memory)")
    study_name: str | None = Field(default=None, min_length=1, max_length=120)

    @model_validator(mode="after")
    def _body(self) -> TuneOptions:
        if self.subject is None and (self.height_m is None or self.mass_kg is None):
            raise ValueError("give a subject (S1, S2, A) or both height_m and mass_kg")
        if self.subject is not None and (self.height_m is not None or self.mass_kg is not None):
            raise ValueError("give a subject or height_m and mass_kg, not both")
        return self

    def body(self) -> tuple[float, float]:
        """Height m and mass kg of the patient tuned for."""
        return SUBJECTS[self.subject] if self.subject else (self.height_m, self.mass_kg)

    def identity(self) -> dict[str, Any]:
        """What makes two studies the same study (a resumed study must match it)."""
        return self.model_dump(mode="json", include={"subject", "height_m", "mass_kg", "mode", "seeds", "seconds",
                                                     "thresholds", "popsize", "sigma0", "sampler_seed", "start"})


def tune_options(**kw) -> TuneOptions:
    """`TuneOptions` from keywords; `controller.errors.ParameterError` naming each bad field."""
    return parse(TuneOptions, kw)


def _start_schedule(opts: TuneOptions) -> GainSchedule:
    base, start = GainSchedule(), opts.start or {}
    sched = parse(GainSchedule, merge_schedule(base, start, start.get("version", base.version)))  # as it ran
    config_for(opts.mode, sched.model_dump(mode="json"))  # the start must run in this mode
    return sched


def _clamped(h: float, m: float) -> tuple[float, float]:
    """The band's body kept inside the virtual patient's range."""
    (h0, h1), (m0, m1) = field_bounds(PatientOptions, "height_m"), field_bounds(PatientOptions, "mass_kg")
    return min(max(h, h0), h1), min(max(m, m0), m1)


class _Scorer:
    """Builds the walk tasks of a set of schedules and folds their results per schedule."""

    def __init__(self, opts: TuneOptions, run):
        self.opts = opts
        self.h, self.m = opts.body()
        self.run = run

    def tasks(self, key, schedule: dict, seeds: list[int], seconds: float) -> list[dict]:
        out = []
        for s in seeds:
            t = walk_task(self.opts.mode, self.h, self.m, s, seconds, schedule, key=(key, s))
            t["height_m"], t["mass_kg"] = _clamped(t["height_m"], t["mass_kg"])
            out.append(t)
        return out

    def score(self, items: list[tuple[Any, dict]], seeds: list[int], seconds: float) -> dict[Any, list[dict]]:
        """Walk every (key, schedule JSON) on ``seeds``; key -> that schedule's walk results."""
        tasks = [t for key, sched in items for t in self.tasks(key, sched, seeds, seconds)]
        out: dict[Any, list[dict]] = {key: [] for key, _ in items}
        for r in self.run(tasks):
            out[r["key"][0]].append(r)
        return out


def summary(walks: list[dict]) -> dict[str, Any]:
    """Mean and spread of the scored walks of one schedule (the prediction shown to the therapist)."""

    def ms(key: str) -> dict[str, float | None]:
        v = [w[key] for w in walks if w[key] is not None]
        if not v:
            return {"mean": None, "sd": None}
        return {"mean": round(float(np.mean(v)), 3), "sd": round(float(np.std(v, ddof=1)) if len(v) > 1 else 0.0, 3)}

    out = {k: ms(k) for k in ("stance_rmse_deg", "full_cycle_fraction", "hip_effort_nm_kg", "hip_time_at_limit_pct",
                              "knee_torque_peak_nm", "torque_limited_pct", "cost")}
    out["falls"] = {**ms("falls"), "total": int(sum(w["falls"] for w in walks))}
    out["walks"] = len(walks)
    out["seeds"] = [w["key"][1] for w in walks]
    return out


def _mean_cost(walks: list[dict]) -> float:
    return float(np.mean([w["cost"] for w in walks]))


def _open_study(opts: TuneOptions, space: SearchSpace):
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    popsize = opts.popsize or default_popsize(len(space.coords))
    with warnings.catch_warnings():
        # x0 and sigma0 are deprecated in optuna 4.9 (kept until 6.0, the pin's upper end): the
        # search must start at the running schedule, not at the centre of the window
        warnings.simplefilter("ignore", FutureWarning)
        sampler = optuna.samplers.CmaEsSampler(x0=space.x0(), sigma0=opts.sigma0, seed=opts.sampler_seed,
                                               popsize=popsize, n_startup_trials=0,
                                               warn_independent_sampling=False)
    who = opts.subject or f"{opts.height_m:g}m-{opts.mass_kg:g}kg"
    name = opts.study_name or f"{who}-{opts.mode}-{time.strftime('%Y%m%dT%H%M%S')}"
    study = optuna.create_study(study_name=name, storage=opts.storage, sampler=sampler, direction="minimize",
                                load_if_exists=True)
    known = study.user_attrs.get("identity")
    if known is None:
        study.set_user_attr("identity", opts.identity())
        study.set_user_attr("space", space.describe())
    elif known != opts.identity():
        raise ParameterError([{"field": "study_name", "value": name, "bound": None,
                               "message": "a study of this name exists with other options; choose another name"}])
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        study.tell(t.number, state=optuna.trial.TrialState.FAIL)  # left by an interrupted run
    return study, popsize


def _start_trial(study):
    """The trial that walked the start schedule (the first enqueued one), or None."""
    return next((t for t in study.get_trials(deepcopy=False) if t.user_attrs.get("start")), None)


def _generation(study, space: SearchSpace, scorer: _Scorer, n: int, seeds: list[int]) -> None:
    trials, items = [], []
    for _ in range(n):
        t = study.ask()
        u = {c.key: t.suggest_float(c.key, 0.0, 1.0) for c in space.coords}
        change = space.change(u)
        try:
            sched = space.schedule(change)
        except ParameterError as exc:
            t.set_user_attr("refused", str(exc))
            study.tell(t, REFUSED_COST)
            continue
        trials.append(t)
        items.append((t.number, sched.model_dump(mode="json")))
    scored = scorer.score(items, seeds, scorer.opts.seconds)
    first = _start_trial(study)
    start_hip = {int(k): v for k, v in (first.user_attrs.get("hip_by_seed", {}) if first else {}).items()}
    for t in trials:
        walks = scored[t.number]
        if t.user_attrs.get("start"):
            t.set_user_attr("hip_by_seed", {str(w["key"][1]): w["hip_effort_nm_kg"] for w in walks})
        else:
            add_hip_excess(walks, start_hip)
        s = summary(walks)
        t.set_user_attr("stance_rmse_deg", s["stance_rmse_deg"]["mean"])
        t.set_user_attr("falls", s["falls"]["total"])
        t.set_user_attr("full_cycle_fraction", s["full_cycle_fraction"]["mean"])
        t.set_user_attr("hip_effort_nm_kg", s["hip_effort_nm_kg"]["mean"])
        study.tell(t, _mean_cost(walks))


def run_study(opts: TuneOptions, progress: Progress | None = None,
              should_stop: Callable[[], bool] | None = None) -> dict[str, Any]:
    """Search ``opts.evaluations`` candidates and return the proposal with its predicted effect.

    Parameters
    ----------
    opts : TuneOptions
    progress : callable, optional
        ``progress(done, total, best_cost)`` after every generation, and once more (``done ==
        total``) when the held-out walks are scored.
    should_stop : callable, optional
        Polled between generations; True ends the study early (``cancelled``, no proposal).

    Returns
    -------
    dict
        ``proposal`` (the schedule change ``PUT /api/gains`` takes: the changes that matter),
        ``changes`` (every change of the best candidate, ranked: ``field``, ``from``, ``to``,
        ``effect_cost`` in deg, ``in_proposal``), ``no_proposal`` (when the proposal is empty: the
        candidates, generations, ``minimum_evaluations`` and the ``reason`` in words),
        ``put_body``, ``start``, ``predicted`` (held-out summaries of the start and the proposal),
        ``improved``, ``history``, ``study``, ``options``, ``cancelled``.

    Raises
    ------
    controller.errors.ParameterError
        If the start schedule is refused, or a stored study of this name has other options.
    """
    import optuna

    t0 = time.monotonic()
    start = _start_schedule(opts)
    space = SearchSpace(start, CONTROL_MODES[opts.mode][0], opts.thresholds)
    study, popsize = _open_study(opts, space)
    tuning_seeds = list(range(opts.seeds))
    done = lambda: len(study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,)))  # noqa: E731
    cancelled = False
    with engine(opts.workers, opts.ray_address, opts.nice) as eng:
        scorer = _Scorer(opts, eng.map)
        if not done():  # the start is trial 0: it gives CMA-ES its search space and the baseline cost
            study.enqueue_trial(space.x0(), user_attrs={"start": True})
            _generation(study, space, scorer, 1, tuning_seeds)
        while done() < opts.evaluations:
            if should_stop is not None and should_stop():
                cancelled = True
                break
            _generation(study, space, scorer, min(popsize, opts.evaluations - done()), tuning_seeds)
            if progress is not None:
                progress(done(), opts.evaluations, study.best_value)
        result: dict[str, Any] = {"start": start.model_dump(mode="json"), "cancelled": cancelled,
                                  "proposal": None, "changes": [], "no_proposal": None, "put_body": None,
                                  "predicted": None, "improved": False}
        if not cancelled:
            result.update(_propose(study, space, scorer, opts, start, popsize))
            if progress is not None:
                progress(opts.evaluations, opts.evaluations, study.best_value)
        workers, engine_name = eng.workers, eng.name
    trials = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
    first = _start_trial(study)
    result["history"] = [{"number": t.number, "cost": round(t.value, 4), **t.user_attrs} for t in trials]
    result["study"] = {"name": study.study_name, "storage": opts.storage, "evaluations_done": len(trials),
                       "best_cost": round(study.best_value, 4) if trials else None,
                       "start_cost": round(first.value, 4) if first and first.value is not None else None,
                       "popsize": popsize,
                       "sampler": "optuna CmaEsSampler", "engine": engine_name, "workers": workers,
                       "space": space.describe(), "elapsed_s": round(time.monotonic() - t0, 1)}
    result["options"] = opts.model_dump(mode="json")
    return result


def _keys(change: dict[str, dict[str, float]]) -> list[tuple[str, str]]:
    return [(st, f) for st, fields in change.items() for f in fields]


def _subset(change: dict[str, dict[str, float]], keep) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for st, f in keep:
        out.setdefault(st, {})[f] = change[st][f]
    return out


def _rank(study, space: SearchSpace, scorer: _Scorer, opts: TuneOptions, start: GainSchedule,
          diff: dict[str, dict[str, float]]) -> tuple[dict[str, dict[str, float]], list[dict[str, Any]]]:
    """The changes of ``diff`` ranked by their effect, and the (possibly sparser) proposal.

    The effect of a change is the tuning cost of the best candidate without it minus the best
    cost (deg; positive: the change helps), on the tuning seeds. A change whose removal the
    schedule refuses (a threshold order) is kept, its effect unknown.
    """
    best = study.best_trial
    first = _start_trial(study)
    gain = (first.value - best.value) if first is not None and first.value is not None else 0.0
    keys = _keys(diff)
    seeds = list(range(opts.seeds))
    start_hip = {int(k): v for k, v in (first.user_attrs.get("hip_by_seed", {}) if first else {}).items()}
    effect: dict[tuple[str, str], float | None] = dict.fromkeys(keys)
    if len(keys) == 1:   # without it, the candidate is the start
        effect[keys[0]] = round(gain, 4)
    else:
        items = []
        for k in keys:
            try:
                items.append((k, space.schedule(_subset(diff, [j for j in keys if j != k])).model_dump(mode="json")))
            except ParameterError:
                continue
        for k, walks in scorer.score(items, seeds, opts.seconds).items():
            add_hip_excess(walks, start_hip)
            effect[k] = round(_mean_cost(walks) - best.value, 4)
    order = sorted(keys, key=lambda k: -math.inf if effect[k] is None else -effect[k])
    keep = [k for k in order if effect[k] is None or effect[k] > NEGLIGIBLE_SHARE * gain]
    proposal = _subset(diff, order)   # the one worth most first
    if keep and len(keep) < len(keys):
        sparse = _subset(diff, keep)
        with contextlib.suppress(ParameterError):   # a threshold order the sparse change breaks: keep them all
            walks = scorer.score([("sparse", space.schedule(sparse).model_dump(mode="json"))], seeds,
                                 opts.seconds)["sparse"]
            add_hip_excess(walks, start_hip)
            if gain > 0 and first.value - _mean_cost(walks) >= SPARSE_KEEP * gain:
                proposal = sparse
    # the start schedule's pydantic fields, read by the state and field names the search changed
    changes = [{"field": f"{st}.{f}", "state": st, "name": f, "from": getattr(getattr(start, st), f),
                "to": diff[st][f], "effect_cost": effect[(st, f)], "in_proposal": f in proposal.get(st, {})}
               for st, f in order]
    return proposal, changes


def _no_proposal(study, opts: TuneOptions, popsize: int) -> dict[str, Any]:
    """Why the proposal is empty: the candidates, their CMA-ES generations, and the minimum, with words."""
    candidates = sum(1 for t in study.get_trials(deepcopy=False) if t.value is not None) - 1
    generations = math.ceil(max(0, candidates) / popsize)
    minimum = 1 + MIN_GENERATIONS * popsize
    text = (f"none of the {candidates} candidates scored below the start schedule ({generations} CMA-ES "
            f"generation{'s' if generations != 1 else ''} of {popsize})")
    text += (f"; a search needs at least {minimum} evaluations ({MIN_GENERATIONS} generations) before it can move "
             f"from the start" if opts.evaluations < minimum else "; more evaluations may still find one")
    return {"candidates": candidates, "generations": generations, "popsize": popsize,
            "minimum_evaluations": minimum, "reason": text}


def _propose(study, space: SearchSpace, scorer: _Scorer, opts: TuneOptions, start: GainSchedule,
             popsize: int) -> dict[str, Any]:
    best = study.best_trial
    change = space.change(best.params)
    check_within_bounds(change)
    diff: dict[str, dict[str, float]] = {}
    for s, fields in change.items():
        for f, v in fields.items():
            if v != getattr(getattr(start, s), f):   # the start's value of the field, by its names
                diff.setdefault(s, {})[f] = v
    proposal, changes = _rank(study, space, scorer, opts, start, diff) if diff else ({}, [])
    sched = space.schedule(proposal)
    heldout = list(range(HELDOUT_SEED0, HELDOUT_SEED0 + opts.heldout_seeds))
    items = [("start", start.model_dump(mode="json"))]
    if proposal:
        items.append(("proposal", sched.model_dump(mode="json")))
    walks = scorer.score(items, heldout, opts.heldout_seconds)
    if proposal:
        add_hip_excess(walks["proposal"], {w["key"][1]: w["hip_effort_nm_kg"] for w in walks["start"]})
    pred = {k: summary(v) for k, v in walks.items()}
    pred.setdefault("proposal", pred["start"])  # the start was the best candidate
    who = opts.subject or f"{opts.height_m:g} m / {opts.mass_kg:g} kg"
    return {"proposal": proposal, "changes": changes, "predicted": pred,
            "no_proposal": None if proposal else _no_proposal(study, opts, popsize),
            "improved": pred["proposal"]["cost"]["mean"] < pred["start"]["cost"]["mean"],
            "put_body": {"schedule": proposal, "reason": f"suggested by kneetune tune ({opts.mode}, {who}, study "
                                                         f"{study.study_name}, trial {best.number})"}}
