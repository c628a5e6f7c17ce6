"""The virtual patient's validation: the cohort on Table I in all four modes, and bad tuning.

Runs ``run_walk`` for every subject (S1, S2, A), control mode and seed, Table I unscaled, and
the three bad-tuning cases (state 4 B x0.1, state 3 K x3, state 1 K x0.3, ViscImp) on every
subject; prints a Markdown table (the one in docs/simulator.md) and writes all metrics as JSON.

Run::

    nice -n 10 python -m controller.sim.patient.validate --seconds 120 --seeds 0,1,2 --workers 2 \\
        --out validation.json
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import time
from pathlib import Path

import numpy as np

MODES = ("viscimp", "neurimp", "neurimp+humrac", "viscimp+humrac")
COHORT = ("S1", "S2", "A")
#: Table I changed the way a careless tuning would: name -> schedule change (ViscImp gains).
BAD_TUNING = {
    "state 4 B x0.1": {"state4": {"B": 0.02}},
    "state 3 K x3": {"state3": {"K": 4.2}},
    "state 1 K x0.3": {"state1": {"K": 1.152}},
}


def _one(args) -> dict:
    from .plant import PatientOptions
    from .walk import run_walk

    label, mode, subject, seed, seconds, gains = args
    m = run_walk(mode, seconds, PatientOptions(subject=subject, seed=seed), gains=gains)
    m["case"] = label
    return m


def _mean(rows: list[dict], key: str, sub: str | None = None) -> float | None:
    vals = []
    for r in rows:
        v = r[key] if sub is None else (r[key] or {}).get(sub)
        if v is not None:
            vals.append(float(v))
    return float(np.mean(vals)) if vals else None


def _fmt(v, nd=1) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


def table(rows: list[dict]) -> str:
    """Markdown table: one line per subject and mode (means over seeds), then the bad-tuning cases."""
    out = ["| subject | mode | falls | full cycles % | stance RMSE deg | swing peak deg | hip peak Nm/kg "
           "| hip at limit % | handrail % BW | 4->1 after HS ms | heel first % | speed m/s | knee at HS deg "
           "| prosthetic stance % | stride s | trunk lean deg | hip drop cm |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for case in ["Table I", *BAD_TUNING]:
        for subject in COHORT:
            for mode in MODES:
                rs = [r for r in rows if r["case"] == case and r["subject"] == subject and r["mode"] == mode]
                if not rs:
                    continue
                name = mode if case == "Table I" else f"{mode}, {case}"
                hf = _mean(rs, "heel_first_fraction")
                rmse = _mean(rs, "stance_rmse_deg", "mean")
                out.append(
                    f"| {subject} | {name} | {sum(r['falls'] for r in rs)} "
                    f"| {_fmt(100 * _mean(rs, 'full_cycle_fraction'), 0)} | {_fmt(rmse)} "
                    f"| {_fmt(_mean(rs, 'swing_peak_deg', 'mean'))} | {_fmt(_mean(rs, 'hip_torque_peak_nm_kg'), 2)} "
                    f"| {_fmt(_mean(rs, 'hip_time_at_limit_pct'))} | {_fmt(_mean(rs, 'handrail_load_pct_bw'))} "
                    f"| {_fmt(_mean(rs, 'transition_41_after_heel_strike_ms'), 0)} "
                    f"| {_fmt(None if hf is None else 100 * hf, 0)} | {_fmt(_mean(rs, 'mean_speed_m_s'), 2)} "
                    f"| {_fmt(_mean(rs, 'knee_at_heel_strike_deg', 'mean'))} "
                    f"| {_fmt(_mean(rs, 'prosthetic_stance_pct', 'mean'), 0)} "
                    f"| {_fmt(_mean(rs, 'stride_s', 'mean'), 2)} "
                    f"| {_fmt(_mean([r['strategies'] for r in rs], 'trunk_lean_mean_deg'))} "
                    f"| {_fmt(_mean([r['strategies'] for r in rs], 'hip_drop_mean_cm'))} |")
    return "\n".join(out)


def table_iv(rows: list[dict]) -> str:
    """Cohort-mean stance RMSE per mode and the paper's three conditions (Delta %, Table IV)."""
    base = [r for r in rows if r["case"] == "Table I"]
    rm = {m: _mean([r for r in base if r["mode"] == m], "stance_rmse_deg", "mean") for m in MODES}
    lines = ["| mode | cohort stance RMSE deg |", "|---|---|"]
    lines += [f"| {m} | {_fmt(rm[m], 2)} |" for m in MODES]
    conds = (("1: ViscImp -> NeurImp", "viscimp", "neurimp"), ("2: NeurImp -> NeurImp+HuMRAC", "neurimp",
             "neurimp+humrac"), ("3: ViscImp -> ViscImp+HuMRAC", "viscimp", "viscimp+humrac"))
    lines += ["", "| condition | Delta % |", "|---|---|"]
    for label, a, b in conds:
        d = None if not (rm[a] and rm[b]) else 100.0 * (rm[b] - rm[a]) / rm[a]
        lines.append(f"| {label} | {_fmt(d, 1)} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Command line: see the module docstring."""
    ap = argparse.ArgumentParser(prog="python -m controller.sim.patient.validate", description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=120.0)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None, help="write every walk's metrics here (JSON)")
    a = ap.parse_args(argv)
    seeds = [int(s) for s in a.seeds.split(",")]
    jobs = [("Table I", mode, s, seed, a.seconds, None) for s in COHORT for mode in MODES for seed in seeds]
    jobs += [(label, "viscimp", s, seeds[0], a.seconds, g) for label, g in BAD_TUNING.items() for s in COHORT]
    t0 = time.monotonic()
    with mp.get_context("spawn").Pool(a.workers) as pool:
        rows = pool.map(_one, jobs, chunksize=1)
    print(table(rows))
    print()
    print(table_iv(rows))
    print(f"\n{len(rows)} walks of {a.seconds:g} s in {time.monotonic() - t0:.0f} s wall "
          f"({a.workers} workers); realtime factor per walk: median "
          f"{np.median([r['realtime_factor'] for r in rows]):.0f}x")
    for r in rows:
        if r["case"] != "Table I":
            print(f"{r['case']} {r['subject']}: {'; '.join(r['diagnosis']) or 'no finding'}")
    if a.out:
        a.out.write_text(json.dumps(rows, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
