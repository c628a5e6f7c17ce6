"""Suggested gains: a search of the per-state gains on the virtual patient (docs/tuning.md)."""

from .study import TuneOptions, run_study, tune_options

__all__ = ["TuneOptions", "run_study", "tune_options"]
