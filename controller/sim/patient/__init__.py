"""The virtual patient: a closed-loop transfemoral amputee on MuJoCo (docs/simulator.md)."""

from .plant import SUBJECTS, PatientOptions, VirtualPatient
from .walk import run_walk

__all__ = ["SUBJECTS", "PatientOptions", "VirtualPatient", "run_walk"]
