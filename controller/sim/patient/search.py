"""Offline search of the human controller's parameters (CMA-ES) for the cohort on Table I.

Every candidate walks under all four control modes (Table I unscaled); each generation draws
its subject from the cohort (S1, S2, A in turn) and a fresh seed, so the parameters are not
fitted to one seed, subject or mode. The cost of one walk (lower is better)::

    100 (share of the walk lost to falls) + 30 (1 - full-cycle fraction)
    + max(0, stance RMSE - 5 deg) + 2 (% time at the hip limit) / 5 + (handrail % BW) / 2
    + 10 (1 - heel-first fraction) + 40 |mean speed - treadmill speed| (m/s)
    + (55 - prosthetic stance % of the stride, if positive) + 20 (1 s - mean stride, if positive)
    + 2 (mean hip drop - 4 cm, if positive) + 2 (|mean trunk lean| - 5 deg, if positive)

Run (needs the ``train`` extra, ``pip install -e .[train]``)::

    nice -n 10 python -m controller.sim.patient.search --minutes 9 --workers 2

It writes ``controller/sim/patient/human_params.json`` (``--out`` to change) with the best
mean cost, the settings and the date as provenance.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

from .human import HumanParams

#: The searched fields (the others keep their defaults): name -> (low, high) of the search box.
SEARCHED = ("theta0", "c_d", "c_v", "kp_hip", "kd_hip", "lean", "kp_trunk", "kd_trunk", "knee_swing1", "t_knee_s",
            "knee_stance", "kp_knee", "ankle_swing", "push", "d_push", "t_swing_min_s", "A_ext", "T_ext_s", "A_flex",
            "T_flex_s", "retract", "flick", "t_retract_s", "p_offset", "hike_m", "T_hike_s", "k_knee", "kd_knee",
            "knee_set", "knee_lock", "T_ds_max_s", "eta_knee", "rail_k", "rail_b", "rail_pitch")
MODES = ("viscimp", "neurimp", "neurimp+humrac", "viscimp+humrac")
COHORT = ("S1", "S2", "A")


def _bounds(name: str) -> tuple[float, float]:
    f = HumanParams.model_fields[name]
    lo = next(m.ge for m in f.metadata if hasattr(m, "ge"))
    hi = next(m.le for m in f.metadata if hasattr(m, "le"))
    return float(lo), float(hi)


def decode(x: np.ndarray, base: HumanParams) -> HumanParams:
    """Unit-box vector -> parameters (values outside [0, 1] are clipped to the bounds)."""
    upd = {}
    for v, n in zip(x, SEARCHED, strict=True):
        lo, hi = _bounds(n)
        upd[n] = lo + (hi - lo) * min(1.0, max(0.0, float(v)))
    return HumanParams(**{**base.model_dump(), **upd})


def encode(hp: HumanParams) -> np.ndarray:
    """Parameters -> unit-box vector of the searched fields."""
    out = []
    for n in SEARCHED:
        lo, hi = _bounds(n)
        out.append((getattr(hp, n) - lo) / (hi - lo))
    return np.array(out)


def walk_cost(m: dict, seconds: float, speed_m_s: float) -> float:
    """Cost of one walk's metrics (see the module docstring)."""
    lost = (seconds - m["first_fall_s"]) / seconds if m["first_fall_s"] is not None else 0.0
    rmse = m["stance_rmse_deg"]["mean"]
    hf = m["heel_first_fraction"]
    return (100.0 * lost + 30.0 * (1.0 - m["full_cycle_fraction"]) + max(0.0, (rmse if rmse is not None else 30) - 5.0)
            + 0.4 * m["hip_time_at_limit_pct"] + 0.5 * m["handrail_load_pct_bw"]
            + 10.0 * (1.0 - (hf if hf is not None else 0.0)) + 40.0 * abs(m["mean_speed_m_s"] - speed_m_s)
            + max(0.0, 55.0 - (m["prosthetic_stance_pct"]["mean"] or 0.0))
            + 20.0 * max(0.0, 1.0 - (m["stride_s"]["mean"] or 0.0))
            + 2.0 * max(0.0, m["strategies"]["hip_drop_mean_cm"] - 4.0)
            + 2.0 * max(0.0, abs(m["strategies"]["trunk_lean_mean_deg"]) - 5.0))


def evaluate(args) -> float:
    """Mean cost of one candidate over the four modes (one subject, one seed)."""
    from .plant import PatientOptions
    from .walk import run_walk

    hp_json, subject, seed, seconds, modes = args
    hp = HumanParams(**json.loads(hp_json))
    costs = []
    for mode in modes:
        o = PatientOptions(subject=subject, seed=seed, human=hp)
        m = run_walk(mode, seconds, o)
        costs.append(walk_cost(m, seconds, o.speed_m_s))
    return float(np.mean(costs))


def main(argv: list[str] | None = None) -> int:
    """Command line: see the module docstring."""
    import cma

    ap = argparse.ArgumentParser(prog="python -m controller.sim.patient.search", description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=9.0, help="wall-clock budget, min")
    ap.add_argument("--workers", type=int, default=2, help="worker processes")
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per walk")
    ap.add_argument("--popsize", type=int, default=16)
    ap.add_argument("--sigma", type=float, default=0.15, help="initial step in the unit box")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--modes", default=",".join(MODES), help="control modes each candidate walks, comma-separated")
    ap.add_argument("--start", default=None,
                    help="JSON with params to start from, or 'defaults' for HumanParams() (default: shipped)")
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("human_params.json"))
    a = ap.parse_args(argv)
    modes = tuple(a.modes.split(","))
    if a.start == "defaults":
        base, started_from = HumanParams(), "HumanParams() defaults"
    else:
        start = json.loads(Path(a.start or Path(__file__).with_name("human_params.json")).read_text())
        base, started_from = HumanParams(**start["params"]), start.get("provenance", str(a.start))
    es = cma.CMAEvolutionStrategy(encode(base).tolist(), a.sigma,
                                  {"popsize": a.popsize, "seed": a.seed, "bounds": [0.0, 1.0], "verbose": -9})
    t_end = time.monotonic() + 60.0 * a.minutes
    best, best_cost, gen = base, math.inf, 0
    history = []
    with mp.get_context("spawn").Pool(a.workers) as pool:
        while time.monotonic() < t_end and not es.stop():
            xs = es.ask()
            subject, seed = COHORT[gen % len(COHORT)], a.seed * 1000 + gen
            cands = [decode(np.asarray(x), base) for x in xs]
            costs = pool.map(evaluate, [(c.model_dump_json(), subject, seed, a.seconds, modes) for c in cands])
            es.tell(xs, costs)
            i = int(np.argmin(costs))
            # re-check the generation's best on the other subjects before keeping it
            if costs[i] < best_cost + 10:
                others = [s for s in COHORT if s != subject]
                cc = pool.map(evaluate, [(cands[i].model_dump_json(), s, seed, a.seconds, modes) for s in others])
                mean = float(np.mean([costs[i], *cc]))
                if mean < best_cost:
                    best, best_cost = cands[i], mean
            history.append({"gen": gen, "min": round(min(costs), 2), "median": round(float(np.median(costs)), 2),
                            "best_cohort": round(best_cost, 2)})
            print(json.dumps(history[-1]), flush=True)
            gen += 1
    prov = {
        "method": "CMA-ES (cma) on the cohort S1, S2, A, Table I unscaled", "modes": list(modes),
        "cost": " ".join(__doc__.split("(lower is better)::")[-1].split("Run")[0].split()),
        "best_cohort_mean_cost": round(best_cost, 3), "generations": gen, "popsize": a.popsize,
        "walk_seconds": a.seconds, "sigma0": a.sigma, "seed": a.seed, "searched": list(SEARCHED),
        "started_from": started_from, "date": _dt.date.today().isoformat(),
        "command": "nice -n 10 python -m controller.sim.patient.search "
                   + " ".join(sys.argv[1:] if argv is None else argv),
    }
    a.out.write_text(json.dumps({"provenance": prov, "params": best.model_dump()}, indent=1) + "\n")
    print(f"wrote {a.out} (cohort mean cost {best_cost:.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
