"""Registry of Plant implementations for the parametrised conformance test.

Each entry is ``(name, factory)``; the factory takes no arguments and returns a fresh,
unstarted plant. Add every new `controller.runtime.plant.Plant` here.
"""

from __future__ import annotations


def _walking_sim():
    from controller.sim.walking import WalkingOptions, WalkingSim
    return WalkingSim(WalkingOptions(seed=1))


def _virtual_patient():
    # the plant of `kneetune serve --sim`: the patient with its body in the frame
    from controller.sim.patient import PatientOptions
    from controller.sim.patient_frame import PatientPlant
    return PatientPlant(PatientOptions(seed=1))


def _angelaa_emulated():
    # the emulated board and IMUs on ptys; plant.stop() also ends them
    from controller.hw.testing import emulated_plant
    return emulated_plant(walk=True, stop_rig_with_plant=True)[0]


PLANT_FACTORIES = [
    ("virtual_patient", _virtual_patient),
    ("walking_sim", _walking_sim),
    ("angelaa_emulated", _angelaa_emulated),
]
