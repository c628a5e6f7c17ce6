"""``kneetune tune``: suggested gains for a patient, from a search on the virtual patient.

Reads the arguments (the start schedule is checked before anything runs), runs
`controller.tune.run_study` with a progress bar on a terminal, and prints the proposal with the
predicted metrics of the start and the proposal, or everything as JSON. ``--out`` writes the
body ``PUT /api/gains`` takes.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from ..console import EXIT_USAGE, ProgressBar, UsageError
from ..paths import default_data_dir, tuning_storage
from ..sim.cli import load_gains

#: rows of the predicted-metrics table: key, label, digits
ROWS = (("stance_rmse_deg", "stance RMSE, deg", 2), ("full_cycle_fraction", "full FSM cycles, share", 3),
        ("falls", "falls per walk", 2), ("hip_effort_nm_kg", "hip effort (RMS), Nm/kg", 3),
        ("torque_limited_pct", "torque clipped, % of ticks", 2), ("knee_torque_peak_nm", "knee torque peak, Nm", 1),
        ("cost", "cost", 2))


def default_storage(data_dir: str | None) -> str:
    """The optuna storage URL of the studies in ``data_dir`` (default: the data directory), created if missing."""
    d = Path(data_dir) if data_dir else default_data_dir()
    d.mkdir(parents=True, exist_ok=True)
    return tuning_storage(d)


def options(args):
    """`TuneOptions` from the command line; `UsageError` saying what to fix."""
    from ..errors import ParameterError
    from .study import tune_options

    if (args.height is None) != (args.mass is None):
        raise UsageError("give --height M and --mass KG together (or --subject S1|S2|A)")
    body = ({"height_m": args.height, "mass_kg": args.mass} if args.height is not None
            else {"subject": args.subject or "S1"})
    start = load_gains(args.start, args.mode) if args.start else None
    try:
        return tune_options(**body, mode=args.mode, evaluations=args.evaluations, seeds=args.seeds,
                            heldout_seeds=args.heldout_seeds, seconds=args.seconds,
                            heldout_seconds=args.heldout_seconds, thresholds=args.thresholds, start=start,
                            workers=args.workers, ray_address=args.ray, sampler_seed=args.sampler_seed,
                            storage=None if args.no_storage else (args.storage or default_storage(args.data_dir)),
                            study_name=args.study)
    except ParameterError as exc:
        raise UsageError(f"the tuning options are {exc}") from None


def format_result(r: dict) -> str:
    """The proposal (old -> new per state and field) and the predicted metrics, as text."""
    s = r["study"]
    lines = [f"study {s['name']}: {s['evaluations_done']} evaluations in {s['elapsed_s']:.0f} s "
             f"({s['engine']}, {s['workers']} workers); cost start {s['start_cost']}, best {s['best_cost']}"]
    if r["cancelled"]:
        return "\n".join([*lines, "cancelled: no proposal (the study can resume with --study)"])
    lines.append("")
    if not r["proposal"]:
        lines.append(f"no proposal: {r['no_proposal']['reason']}; keep the running schedule")
    else:
        lines.append("changes, the one worth most first (effect: the tuning cost without it minus the best's):")
    for c in r["changes"]:
        effect = "effect not measured" if c["effect_cost"] is None else f"effect {c['effect_cost']:+.2f}"
        left = "" if c["in_proposal"] else "   left out: worth nothing on the tuning walks"
        lines.append(f"  {c['field']:24} {c['from']:g} -> {c['to']:g}   ({effect}){left}")
    p = r["predicted"]
    seeds = ", ".join(str(x) for x in p["start"]["seeds"])
    lines += ["", f"predicted on held-out seeds {seeds} (mean +- sd):",
              f"  {'':28} {'start':>16} {'proposal':>16}"]
    for key, label, nd in ROWS:
        a, b = p["start"][key], p["proposal"][key]
        cells = [f"{x['mean']:>9.{nd}f} +- {x['sd']:<5.{nd}f}" for x in (a, b)]
        lines.append(f"  {label:28} {cells[0]} {cells[1]}")
    lines += ["", "improved on held-out seeds" if r["improved"] else "NOT improved on held-out seeds: keep the start",
              "a starting point from a model of the patient, not a prescription: review it before applying"]
    return "\n".join(lines)


def tune(args) -> int:
    """Entry point of ``kneetune tune`` (arguments from `server.cli`)."""
    try:
        opts = options(args)
    except UsageError as exc:
        print(f"kneetune tune: {exc}", file=sys.stderr)
        return EXIT_USAGE
    from ..errors import KneetuneError
    from .study import run_study

    bar = ProgressBar(sys.stderr, f"tune {opts.mode}") if sys.stderr.isatty() else None
    t0 = time.monotonic()

    def progress(done: int, total: int, best: float | None) -> None:
        if bar is not None:
            bar(done / total)
        elif not args.json:
            print(f"{time.monotonic() - t0:6.0f} s  {done}/{total} evaluations  best cost {best:.2f}", file=sys.stderr)

    try:
        result = run_study(opts, progress=progress)
    except KneetuneError as exc:
        print(f"kneetune tune: {exc}", file=sys.stderr)
        return EXIT_USAGE
    finally:
        if bar is not None:
            bar.close()
    if args.out and result["put_body"] is not None:
        Path(args.out).write_text(json.dumps(result["put_body"], indent=1) + "\n")
    print(json.dumps(result) if args.json else format_result(result))
    return 0
