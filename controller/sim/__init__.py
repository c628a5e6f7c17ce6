"""The leg simulator and the paper reproduction.

Modules: `gait` (packaged Winter 2009 data, stance reference, stride table), `stance` (the
paper's stance simulation, Fig. 2c), `perturbation` (band-limited multisine, Sec. III-A2),
`reproduce` (``kneetune reproduce``: Table II, Fig. 3, Fig. 4), `walking` (`WalkingSim`, the
walking Plant for ``kneetune serve --sim``), `kernels` (its numba RK4 step), `bench`
(``kneetune bench sim``). Equations of motion live one level down in `controller.dynamics`.
Data and its provenance: ``data/`` and ``data/PROVENANCE.md``.
"""
