"""``kneetune simulate``: one offline walk of the virtual patient, its gait metrics printed.

The walk itself is `controller.sim.patient.run_walk` (the real tick against the patient, as
fast as it runs); this module reads the arguments, checks a ``--gains`` file before anything
runs, shows a progress bar on a terminal and prints the metrics as a table or as JSON (with the
``gait`` and ``humrac`` blocks of `controller.sim.patient.gait_measures`); ``--plot FILE.png``
draws the walk (`controller.sim.patient.plot`).
"""

from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path

from ..console import EXIT_USAGE, ProgressBar, UsageError

#: Longest walk `run_walk` takes, s.
MAX_SECONDS = 3600.0


def load_gains(path: str | Path, mode: str) -> dict:
    """The schedule change in the JSON file at ``path``, checked against the bounds for ``mode``.

    The file holds what ``PUT /api/gains`` takes: ``{"schedule": {...}, "reason": ...}``, or
    the schedule change alone, e.g. ``{"state4": {"B": 0.02}}``; fields left out keep their
    Table I values.

    Returns
    -------
    dict
        The change, as `controller.sim.patient.run_walk` takes it.

    Raises
    ------
    UsageError
        The file cannot be read, is not JSON of that shape, sets an impedance other than the
        one of ``mode``, or a gain is out of its bounds (each problem named).
    """
    from ..errors import ParameterError
    from .patient.walk import config_for

    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise UsageError(f"cannot read the gains file {path}: {exc.strerror}") from None
    try:
        doc = json.loads(text)
    except ValueError as exc:
        raise UsageError(f"the gains file {path} is not JSON: {exc}") from None
    if isinstance(doc, dict) and set(doc) <= {"schedule", "reason"} and isinstance(doc.get("schedule"), dict):
        doc = doc["schedule"]
    if not isinstance(doc, dict):
        raise UsageError(f'the gains file {path} must hold a JSON object such as {{"state4": {{"B": 0.02}}}}')
    impedance = "neurimp" if mode.startswith("neurimp") else "viscimp"
    if doc.get("impedance", impedance) != impedance:
        raise UsageError(f"the gains file {path} sets impedance {doc['impedance']!r} but --mode is {mode}: "
                         "choose the impedance with --mode and leave it out of the file")
    try:
        config_for(mode, doc)
    except ParameterError as exc:
        raise UsageError(f"the gains file {path} is {exc}") from None
    return doc


def plot_path(path: str | Path) -> Path:
    """The ``--plot`` file, checked before anything runs: a ``.png`` in an existing directory.

    Raises
    ------
    UsageError
        The name does not end in ``.png``, or its directory does not exist or is not writable.
    """
    p = Path(path)
    if p.suffix.lower() != ".png":
        raise UsageError(f"--plot {path}: the picture is a PNG, give a file name ending in .png")
    d = p.parent if str(p.parent) else Path(".")
    if not d.is_dir():
        raise UsageError(f"--plot {path}: the directory {d} does not exist")
    if not os.access(d, os.W_OK) or (p.exists() and (p.is_dir() or not os.access(p, os.W_OK))):
        raise UsageError(f"--plot {path}: cannot write there")
    return p


def patient_options(args):
    """`PatientOptions` from the command line (subject, or height and mass; seed; speed)."""
    from ..errors import ParameterError
    from ..law.params import parse
    from .patient import PatientOptions

    if (args.height is None) != (args.mass is None):
        raise UsageError("give --height M and --mass KG together (or --subject S1|S2|A)")
    doc: dict = {"seed": args.seed}
    if args.height is not None:
        doc.update(subject=None, height_m=args.height, mass_kg=args.mass)
    else:
        doc["subject"] = args.subject or "S1"
    if args.speed is not None:
        doc["speed_m_s"] = args.speed
    try:
        return parse(PatientOptions, doc)
    except ParameterError as exc:
        raise UsageError(f"the patient is {exc}") from None


def _fmt(v) -> str:
    if isinstance(v, bool) or v is None:
        return str(v).lower() if isinstance(v, bool) else "-"
    if isinstance(v, float):
        return "nan" if not math.isfinite(v) else f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"
    if isinstance(v, dict):
        return "  ".join(f"{k} {_fmt(x)}" for k, x in v.items())
    if isinstance(v, list | tuple):
        return ", ".join(_fmt(x) for x in v)
    return str(v)


def format_table(metrics: dict) -> str:
    """The metrics as aligned ``name  value`` lines; a nested dict of more than two entries and a
    list get one indented line per entry."""
    width = max((len(k) for k in metrics), default=0)
    lines = []
    for k, v in metrics.items():
        if isinstance(v, dict) and len(v) > 2:
            lines.append(k)
            w = max(len(x) for x in v)
            lines += [f"  {x:<{w}}  {_fmt(y)}" for x, y in v.items()]
        elif isinstance(v, list):
            lines.append(k if v else f"{k:<{width}}  -")
            lines += [f"  - {_fmt(x)}" for x in v]
        else:
            lines.append(f"{k:<{width}}  {_fmt(v)}")
    return "\n".join(lines)


def simulate(args) -> int:
    """Entry point of ``kneetune simulate`` (arguments from `server.cli`)."""
    try:
        if not (math.isfinite(args.seconds) and 0 < args.seconds <= MAX_SECONDS):
            raise UsageError(f"--seconds must be a walking time from 0 to {MAX_SECONDS:g} s")
        gains = load_gains(args.gains, args.mode) if args.gains else None
        options = patient_options(args)
        plot = plot_path(args.plot) if args.plot else None
    except UsageError as exc:
        print(f"kneetune simulate: {exc}", file=sys.stderr)
        return EXIT_USAGE
    from .patient.walk import record_walk, walk_metrics

    bar = ProgressBar(sys.stderr, f"{args.mode} {args.seconds:g} s") if sys.stderr.isatty() else None
    try:
        clme = "mlp_paper" if args.clme == "paper" else None
        rec = record_walk(args.mode, args.seconds, options, gains=gains, progress=bar, clme_model=clme)
        metrics = walk_metrics(rec, args.mode, args.seconds, progress=bar)
    finally:
        if bar is not None:
            bar.close()
    if plot is not None:
        from .patient.plot import plot_walk

        plot_walk(rec, metrics, plot)
        print(f"kneetune simulate: wrote {plot}", file=sys.stderr)
    if args.json:
        print(json.dumps(metrics))
    else:
        print(format_table(metrics))
    return 0
