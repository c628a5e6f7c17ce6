"""Suggested gains: a search of the per-state gains on the virtual patient (docs/tuning.md).

`run_study` and its options load MuJoCo; they are imported on first use, so that the server can
read `controller.tune.space` without it.
"""

__all__ = ["TuneOptions", "run_study", "tune_options"]


def __getattr__(name: str):
    if name in __all__:
        from . import study

        return getattr(study, name)   # a lazy re-export: the name asked for, from the module that defines it
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
