"""The simulators and the paper reproduction.

Modules: `patient` (the virtual patient: a closed-loop transfemoral amputee on MuJoCo, the
default plant of ``kneetune serve --sim``; docs/simulator.md), `patient_frame` (`PatientPlant`:
the patient with its body in the frame, as the product drives it), `cli` (``kneetune
simulate``), `gait` (packaged Winter 2009 data, stance reference, stride table), `stance` (the
paper's stance simulation, Fig. 2c), `perturbation` (band-limited multisine, Sec. III-A2),
`reproduce` (``kneetune reproduce``: Table II, Fig. 3, Fig. 4), `walking` (`WalkingSim`, the
replay walking simulator, ``--sim-plant replay``), `kernels` (its numba RK4 step); their speed is
measured by `controller.bench.sim` (``kneetune bench sim``). Equations of motion live one level down
in `controller.law.dynamics`.
Data and its provenance: ``data/`` and ``data/PROVENANCE.md``.
"""
