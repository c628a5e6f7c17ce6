"""The virtual patient against the gates of a walk like a person's: measured, gate by gate.

Walks the cohort (S1, S2, A) in all four modes on Table I unscaled at 0.75 m/s, three seeds
each; the three bad tunings (ViscImp, seed 0, each subject); and three bodies outside the
cohort (`BODIES`) in all four modes (seed 0). Then `evaluate` checks every gate of `GATES` per
subject (or body) and mode, and `table` prints them as Markdown: how many columns meet each
gate, then per subject or body a row per gate and a column per mode, each cell the measured
value and whether it meets the gate.
``kneetune bench sim``'s real-time factor is measured once at the end (one core).

Run (about 60 walks of 120 s; a few minutes with 2 workers on an idle machine)::

    nice -n 10 python -m controller.sim.patient.gates --seconds 120 --seeds 0,1,2 --workers 2 \\
        --out gates.json

or check the walks of an earlier run again: ``python -m controller.sim.patient.gates --rows gates.json``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import re
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .validate import BAD_TUNING, COHORT, MODES

#: Bodies no search used: label -> (height m, mass kg), spanning 1.55-1.95 m and 50-110 kg.
BODIES = {"B1 1.55 m 50 kg": (1.55, 50.0), "B2 1.68 m 110 kg": (1.68, 110.0), "B3 1.95 m 80 kg": (1.95, 80.0)}
#: The walking speed of the gates, m/s (the paper's 2.7 km/h).
SPEED_M_S = 0.75


def _one(job: tuple) -> dict:
    from .plant import PatientOptions
    from .walk import run_walk

    case, who, mode, seed, seconds, gains = job
    if who in BODIES:
        h, m = BODIES[who]
        opt = PatientOptions(subject=None, height_m=h, mass_kg=m, seed=seed, speed_m_s=SPEED_M_S)
    else:
        opt = PatientOptions(subject=who, seed=seed, speed_m_s=SPEED_M_S)
    out = run_walk(mode, seconds, opt, gains=gains)
    out["case"], out["who"] = case, who
    return out


def jobs(seconds: float, seeds: list[int]) -> list[tuple]:
    """The walks of the gate check: (case, subject or body, mode, seed, seconds, gains)."""
    out = [("Table I", s, mode, seed, seconds, None) for s in COHORT for mode in MODES for seed in seeds]
    out += [(label, s, "viscimp", seeds[0], seconds, g) for label, g in BAD_TUNING.items() for s in COHORT]
    out += [("Table I", b, mode, seeds[0], seconds, None) for b in BODIES for mode in MODES]
    return out


# -- the gates -------------------------------------------------------------------------------
def _mean(rows: list[dict], *path: str) -> float | None:
    vals = []
    for r in rows:
        v = r
        for p in path:
            v = None if v is None else v.get(p)
        if v is not None:
            vals.append(float(v))
    return float(np.mean(vals)) if vals else None


@dataclass(frozen=True)
class Gate:
    """One gate: ``measure`` gives the value over one subject's (or body's) walks in one mode
    (None: nothing to measure, e.g. no counted stride, which does not meet the gate), ``ok``
    whether it meets the gate; ``humrac_only``: defined for the HuMRAC modes alone."""

    name: str
    target: str
    measure: Callable[[list[dict], dict], float | None]
    ok: Callable[[float], bool]
    digits: int = 1
    humrac_only: bool = False


def _at_limit(rows: list[dict], _ctx: dict) -> float | None:
    p = _mean(rows, "strategies", "hip_time_at_limit_prosthetic_pct")
    s = _mean(rows, "strategies", "hip_time_at_limit_sound_pct")
    return None if p is None or s is None else max(p, s)


def _humrac_gain(rows: list[dict], ctx: dict) -> float | None:
    """Stance RMSE with HuMRAC minus without it (the same impedance), deg."""
    mode = rows[0]["mode"]
    base = ctx["by_mode"].get(mode.replace("+humrac", ""))
    a, b = _mean(rows, "stance_rmse_deg", "mean"), base and _mean(base, "stance_rmse_deg", "mean")
    return None if a is None or b is None else a - b


def _steps_min(rows: list[dict], _ctx: dict) -> float | None:
    p, s = _mean(rows, "gait", "step_length_m", "prosthetic"), _mean(rows, "gait", "step_length_m", "sound")
    return None if p is None or s is None else min(p, s)


def _ref_valid(rows: list[dict], _ctx: dict) -> float | None:
    v = _mean(rows, "humrac", "reference_invalid_stance_pct")
    return None if v is None else 100.0 - v


GATES: tuple[Gate, ...] = (
    Gate("falls (sum over seeds)", "0", lambda r, c: float(sum(x["falls"] for x in r)), lambda v: v == 0, 0),
    Gate("full FSM cycles %", ">= 95", lambda r, c: 100 * _mean(r, "full_cycle_fraction"), lambda v: v >= 95, 0),
    Gate("heel-first contacts %", ">= 95", lambda r, c: _pct(_mean(r, "heel_first_fraction")), lambda v: v >= 95, 0),
    Gate("stride s", "1.2-1.8", lambda r, c: _mean(r, "gait", "stride_s"), lambda v: 1.2 <= v <= 1.8, 2),
    Gate("shorter step length m", "> 0", _steps_min, lambda v: v > 0, 2),
    Gate("step asymmetry", "<= 0.25", lambda r, c: _mean(r, "gait", "step_asymmetry"), lambda v: v <= 0.25, 2),
    Gate("sound thigh peak flexion deg", "15-35", lambda r, c: _mean(r, "gait", "sound_thigh_flexion_peak_deg"),
         lambda v: 15 <= v <= 35),
    Gate("residual thigh flexion p99 deg", "<= 50", lambda r, c: _mean(r, "gait", "residual_thigh_flexion_p99_deg"),
         lambda v: v <= 50),
    Gate("trunk pitch range deg", "<= 10", lambda r, c: _mean(r, "gait", "trunk_pitch_range_deg"), lambda v: v <= 10),
    Gate("sound knee swing peak deg", ">= 50", lambda r, c: _mean(r, "gait", "sound_knee_swing_peak_deg"),
         lambda v: v >= 50),
    Gate("sound ankle push-off plantarflexion deg", "> 0",
         lambda r, c: _mean(r, "gait", "sound_ankle_pushoff_plantarflexion_deg"), lambda v: v > 0),
    *(Gate(f"correlation {k.replace('_', ' ')}", ">= 0.8", lambda r, c, k=k: _mean(r, "gait", "correlation", k),
           lambda v: v >= 0.8, 2) for k in ("sound_hip", "sound_knee", "sound_ankle", "residual_hip")),
    Gate("handrail mean % BW", "<= 5", lambda r, c: _mean(r, "handrail_load_pct_bw"), lambda v: v <= 5),
    Gate("handrail at its cap % of time", "<= 5", lambda r, c: _mean(r, "gait", "handrail_at_cap_pct"),
         lambda v: v <= 5),
    Gate("hip at its limit % of time (worse side)", "<= 2", _at_limit, lambda v: v <= 2),
    Gate("HuMRAC reference valid % of stance", ">= 90", _ref_valid, lambda v: v >= 90, 0),
    Gate("stance RMSE with - without HuMRAC deg", "< 0", _humrac_gain, lambda v: v < 0, 2, humrac_only=True),
    Gate("stance RMSE deg", "3-8", lambda r, c: _mean(r, "stance_rmse_deg", "mean"), lambda v: 3 <= v <= 8),
)


def _pct(v: float | None) -> float | None:
    return None if v is None else 100.0 * v


def _kinds(diagnosis: list[str]) -> set[str]:
    """The kinds of findings of a diagnosis (its lines up to their first number)."""
    return {re.split(r"\d", d, maxsplit=1)[0].strip() for d in diagnosis}


@dataclass(frozen=True)
class Cell:
    """One gate measured on one subject (or body) in one mode."""

    value: float | None
    ok: bool | None


def evaluate(rows: list[dict]) -> dict[tuple[str, str], dict[str, Cell]]:
    """Every gate of `GATES` on the Table I walks, per (subject or body, mode).

    Parameters
    ----------
    rows : list of dict
        `run_walk` metrics with ``case`` ("Table I" or a `BAD_TUNING` label) and ``who``.

    Returns
    -------
    dict
        (who, mode) -> gate name -> `Cell` (value None: nothing measured, not met; ``ok``
        None: the gate is not defined for the mode).
    """
    base = [r for r in rows if r["case"] == "Table I"]
    whos = list(dict.fromkeys(r["who"] for r in base))
    out = {}
    for who in whos:
        mine = [r for r in base if r["who"] == who]
        by_mode = {m: [r for r in mine if r["mode"] == m] for m in MODES}
        for mode in MODES:
            rs = by_mode[mode]
            if not rs:
                continue
            cells = {}
            for g in GATES:
                if g.humrac_only and "+humrac" not in mode:
                    cells[g.name] = Cell(None, None)
                    continue
                v = g.measure(rs, {"by_mode": by_mode})
                cells[g.name] = Cell(v, v is not None and bool(g.ok(v)))
            out[(who, mode)] = cells
    return out


def bad_tuning(rows: list[dict]) -> dict[tuple[str, str], Cell]:
    """Whether each bad tuning is told apart from Table I, per (case, subject).

    Told apart: the bad walk's diagnosis has a kind of finding (a fall, a stalled FSM, a worse
    RMSE, terminal impact, ...) that the Table I walk of the same subject, mode and seed lacks.
    The value is the number of such new kinds.
    """
    out = {}
    for r in rows:
        if r["case"] == "Table I":
            continue
        ref = next((x for x in rows if x["case"] == "Table I" and x["who"] == r["who"] and x["mode"] == r["mode"]
                    and x["seed"] == r["seed"]), None)
        if ref is None:
            out[(r["case"], r["who"])] = Cell(None, None)
            continue
        new = _kinds(r["diagnosis"]) - _kinds(ref["diagnosis"])
        out[(r["case"], r["who"])] = Cell(float(len(new)), bool(new))
    return out


def _cell(c: Cell, digits: int) -> str:
    if c.value is None:
        return "-" if c.ok is None else "none **no**"
    return f"{c.value:.{digits}f} {'yes' if c.ok else '**no**'}"


def _who_label(who: str, rows: list[dict]) -> str:
    r = next(x for x in rows if x["who"] == who)
    seeds = sorted({x["seed"] for x in rows if x["who"] == who and x["case"] == "Table I"})
    return f"{who} ({r['height_m']:g} m / {r['mass_kg']:g} kg; seeds {', '.join(map(str, seeds))})"


def table(rows: list[dict]) -> str:
    """The gates as Markdown: how many (subject or body, mode) columns meet each gate; then per
    subject or body one table (a row per gate, a column per mode, each cell the measured value and
    whether it meets the gate); then the bad tunings."""
    ev = evaluate(rows)
    whos = list(dict.fromkeys(w for w, _ in ev))
    cohort = [w for w in whos if w in COHORT]
    lines = ["| gate | target | cohort (S1, S2, A x 4 modes) | unseen bodies (3 x 4 modes) |", "|---|---|---|---|"]
    for g in GATES:
        out = []
        for group in (cohort, [w for w in whos if w not in COHORT]):
            cells = [ev[(w, m)][g.name] for w in group for m in MODES if (w, m) in ev]
            defined = [c for c in cells if c.ok is not None]
            out.append(f"{sum(c.ok for c in defined)}/{len(defined)}" if defined else "-")
        lines.append(f"| {g.name} | {g.target} | {out[0]} | {out[1]} |")
    for who in whos:
        modes = [m for m in MODES if (who, m) in ev]
        lines += ["", f"**{_who_label(who, rows)}**", "",
                  "| gate | target | " + " | ".join(modes) + " |", "|---|---|" + "---|" * len(modes)]
        lines += [f"| {g.name} | {g.target} | "
                  + " | ".join(_cell(ev[(who, m)][g.name], g.digits) for m in modes) + " |" for g in GATES]
    bt = bad_tuning(rows)
    if bt:
        lines += ["", "| bad tuning (ViscImp, seed 0): new kinds of finding against Table I | "
                  + " | ".join(COHORT) + " |", "|---|" + "---|" * len(COHORT)]
        for case in BAD_TUNING:
            cells = [bt.get((case, s), Cell(None, None)) for s in COHORT]
            lines.append(f"| {case} | " + " | ".join(_cell(c, 0) for c in cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Command line: see the module docstring."""
    ap = argparse.ArgumentParser(prog="python -m controller.sim.patient.gates", description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=120.0, help="walking time of each walk, s (default 120)")
    ap.add_argument("--seeds", default="0,1,2", help="seeds of the cohort's walks (default 0,1,2)")
    ap.add_argument("--workers", type=int, default=2, help="walks at once (default 2)")
    ap.add_argument("--out", type=Path, help="write every walk's metrics here (JSON)")
    ap.add_argument("--rows", type=Path, help="check the walks of this file (an earlier --out) instead of walking")
    ap.add_argument("--no-bench", action="store_true", help="skip the real-time factor")
    a = ap.parse_args(argv)
    if a.rows:
        rows = json.loads(a.rows.read_text())
    else:
        seeds = [int(s) for s in a.seeds.split(",")]
        t0 = time.monotonic()
        todo = jobs(a.seconds, seeds)
        rows = []
        with mp.get_context("spawn").Pool(a.workers) as pool:
            for row in pool.imap(_one, todo, chunksize=1):
                rows.append(row)
                print(f"walk {len(rows)}/{len(todo)} ({time.monotonic() - t0:.0f} s)", file=sys.stderr, flush=True)
        print(f"{len(rows)} walks of {a.seconds:g} s in {time.monotonic() - t0:.0f} s wall ({a.workers} workers)")
        if a.out:
            a.out.write_text(json.dumps(rows, indent=1, default=float) + "\n")
    print(table(rows))
    if not a.no_bench:
        # the command itself, in its own process (controller.bench sits above controller.sim)
        out = subprocess.run([sys.executable, "-m", "server.cli", "bench", "sim", "--json"], capture_output=True,
                             text=True, timeout=600, check=True).stdout
        rt = json.loads(out)["patient"]["realtime_factor"]
        print(f"\nkneetune bench sim (patient, one core): {rt:g}x real time ({'yes' if rt >= 50 else '**no**'}, >= 50)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
