"""``kneetune bench tune``: the evaluation rate of a tuning study by engine and worker count.

Each configuration runs the same study (the defaults of ``kneetune tune``: S1, NeurImp, 2 walks
of 30 s per candidate) for ``--evaluations`` candidates, pool start-up included, and reports
the wall time, the rate and the projected time of a 200-evaluation study. Prints JSON.
"""

from __future__ import annotations

import json
import os
import time


def measure(evaluations: int, workers: int | None = None, ray_address: str | None = None) -> dict:
    """One study's wall time and evaluation rate on one engine."""
    from ..tune.study import TuneOptions, run_study

    opts = TuneOptions(subject="S1", mode="neurimp", evaluations=evaluations, heldout_seeds=1, heldout_seconds=2.0,
                       workers=workers, ray_address=ray_address)
    t0 = time.perf_counter()
    r = run_study(opts)
    wall = time.perf_counter() - t0
    walks = evaluations * opts.seeds
    return {"engine": r["study"]["engine"], "workers": r["study"]["workers"], "evaluations": evaluations,
            "walks": walks, "walk_s": opts.seconds, "wall_s": round(wall, 1),
            "evaluations_per_s": round(evaluations / wall, 3),
            "projected_200_evaluations_s": round(200 * wall / evaluations),
            "cpu_count": os.cpu_count()}


def tune(args) -> int:
    """Entry point of ``kneetune bench tune``."""
    rows = [measure(args.evaluations, workers=int(w)) for w in args.workers.split(",")]
    if args.ray:
        rows.append(measure(args.evaluations, ray_address=args.ray))
    print(json.dumps(rows, indent=None if args.json else 1))
    return 0
