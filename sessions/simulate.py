"""Simulated trials offline: the virtual patient and the real tick, as fast as they run.

Produces exactly the records the controller publishes and the recorder writes (the fields of
`controller.runtime.ipc.FIELDS`), without the 1 kHz clock: for tests, benchmarks and rehearsing a
report. The live path (``kneetune serve`` with the simulator) produces the same records in
real time.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from controller import law
from controller.law.params import ControllerConfig, mode_config
from controller.runtime.ipc import Flag

from .protocol import MODES
from .recording import FILE_DTYPE, RecordingWriter

if TYPE_CHECKING:
    from controller.runtime.plant import Plant

    from .clinic import Clinic


def simulate_trial(mode: str, seconds: float, trial_id: int = 1, seed: int = 1, speed_m_s: float = 0.75,
                   subject: Literal["S1", "S2", "A"] | None = "S1", height_m: float | None = None,
                   mass_kg: float | None = None, base: ControllerConfig | None = None,
                   sim_plant: str = "patient") -> np.ndarray:
    """Walk ``seconds`` in control mode ``mode`` on the simulator.

    Parameters
    ----------
    mode : str
        A control mode of `sessions.protocol.MODES`.
    subject, height_m, mass_kg : str, float, float
        The virtual patient's body: a subject of the paper (``S1``, ``S2``, ``A``) or, with
        ``subject=None``, a height (m) and mass (kg).
    sim_plant : {"patient", "replay"}
        The virtual patient (`controller.sim.patient_frame.PatientPlant`, the default), or the
        replay walking simulator (`controller.sim.walking.WalkingSim`, its 1.80 m / 85 kg leg
        with 2 % stride variability).

    Returns
    -------
    numpy.ndarray
        Records (`sessions.recording.FILE_DTYPE`), one per 1 ms tick.
    """
    cfg = mode_config(mode, base)
    tc = law.compile_config(cfg)
    plant: Plant
    if sim_plant == "replay":
        from controller.sim.walking import WalkingOptions, WalkingSim

        plant = WalkingSim(WalkingOptions(seed=seed, speed_m_s=speed_m_s, stride_cv=0.02))
    else:
        from controller.sim.patient import PatientOptions
        from controller.sim.patient_frame import PatientPlant

        plant = PatientPlant(PatientOptions(subject=subject, height_m=height_m, mass_kg=mass_kg, seed=seed,
                                            speed_m_s=speed_m_s))
    plant.start()
    try:
        st = law.TickState(tc, plant.read().knee_angle_deg)
        n = round(seconds * 1000)
        out = np.zeros(n, FILE_DTYPE)
        cols = {name: np.zeros(n, out.dtype[name]) for name in FILE_DTYPE.names or ()}
        flags = (Flag.HUMRAC if cfg.humrac_enabled else 0) | Flag.TRIAL | \
            (Flag.NEURIMP if cfg.schedule.impedance == "neurimp" else 0)
        read, write, step = plant.read, plant.write, law.step
        for i in range(n):
            f = read()
            st, c = step(st, f, tc)
            write(c)
            cols["tick"][i] = i
            cols["t_ns"][i] = f.t_ns
            cols["gait_state"][i] = c.gait_state
            cols["mode"][i] = c.mode
            cols["safety_events"][i] = c.events
            cols["gait_events"][i] = (1 if f.heel_strike else 0) | (2 if f.toe_off else 0)
            cols["knee_angle_deg"][i] = f.knee_angle_deg
            cols["knee_velocity_deg_s"][i] = f.knee_velocity_deg_s
            cols["reference_knee_angle_deg"][i] = c.reference_knee_angle_deg
            cols["reference_knee_velocity_deg_s"][i] = f.reference_knee_velocity_deg_s
            cols["tau_impedance_nm"][i] = c.tau_impedance_nm
            cols["tau_adaptive_nm"][i] = c.tau_adaptive_nm
            cols["knee_torque_nm"][i] = c.knee_torque_nm
            cols["knee_torque_measured_nm"][i] = f.knee_torque_nm
            cols["thigh_angle_deg"][i] = f.thigh_angle_deg
            cols["sound_thigh_angle_deg"][i] = f.sound_thigh_angle_deg
            cols["sound_shank_angle_deg"][i] = f.sound_shank_angle_deg
            cols["sound_thigh_velocity_deg_s"][i] = f.sound_thigh_velocity_deg_s
            cols["sound_shank_velocity_deg_s"][i] = f.sound_shank_velocity_deg_s
            cols["falls"][i] = f.falls
            cols["fallen"][i] = f.fallen
            cols["contacts"][i] = f.contacts
            cols["hip_height_m"][i] = f.hip_height_m
            cols["trunk_angle_deg"][i] = f.trunk_angle_deg
            cols["foot_angle_deg"][i] = f.foot_angle_deg
            cols["sound_foot_angle_deg"][i] = f.sound_foot_angle_deg
    finally:
        plant.stop()
    for name, col in cols.items():
        out[name] = col
    out["flags"] = flags
    out["schedule_version"] = cfg.schedule.version
    out["trial_id"] = trial_id
    out["period_ns"] = 1_000_000
    return out


def repeat_walk(recs: np.ndarray, seconds: float) -> np.ndarray:
    """A long trial from a short simulated one: ``recs`` repeated end to end up to ``seconds``,
    ticks and times continuing (for exports and reports of long trials without simulating them)."""
    n = round(seconds * 1000)
    reps = -(-n // len(recs))
    out = np.tile(recs, reps)[:n]
    span_ns = int(recs["t_ns"][-1] - recs["t_ns"][0]) + 1_000_000
    k = np.repeat(np.arange(reps, dtype=np.int64), len(recs))[:n]
    out["t_ns"] = recs["t_ns"][0] + (out["t_ns"] - recs["t_ns"][0]) + k * span_ns
    out["tick"] = np.arange(n, dtype=out.dtype["tick"])
    return out


def write_simulated_trial(path: str | Path, mode: str, seconds: float, trial_id: int = 1,
                          simulated_s: float | None = None, **kw: Any) -> int:
    """`simulate_trial` into a complete recording file at ``path``; returns the record count.

    With ``simulated_s`` shorter than ``seconds``, only that much is simulated and repeated
    (`repeat_walk`).
    """
    if simulated_s is not None and simulated_s < seconds:
        recs = repeat_walk(simulate_trial(mode, simulated_s, trial_id=trial_id, **kw), seconds)
    else:
        recs = simulate_trial(mode, seconds, trial_id=trial_id, **kw)
    w = RecordingWriter(path, trial_id, {"label": f"simulated {mode}"})
    for k in range(0, len(recs), 50):   # blocks as the recorder writes them (50 ms)
        w.append(recs[k:k + 50])
    w.end()
    return len(recs)


def simulated_session(clinic: Clinic, data_dir: str | Path, seconds: float = 120.0,
                      protocol_id: str = "pagel2017-short", randomise: bool = False, seed: int = 5,
                      user: str = "simulator") -> int:
    """A whole session on the simulator, stored: subject, plan, every walk of every condition
    (``seconds`` each), a questionnaire per condition. Familiarisation walks are skipped.

    Parameters
    ----------
    clinic : sessions.clinic.Clinic
    data_dir : Path
        Recordings go to ``<data_dir>/recordings``.

    Returns
    -------
    int
        The session id.
    """
    from controller.sim.patient import SUBJECTS

    from .models import SessionIn, SubjectIn
    from .protocol import load_protocols, make_plan
    from .recording import recording_path

    code = f"SIM{len(clinic.subjects()) + 1:02d}"
    height_m, mass_kg = SUBJECTS["S1"]
    subj = clinic.add_subject(SubjectIn(code=code, height_m=height_m, mass_kg=mass_kg, prosthetic_side="right",
                                        amputation_level="transfemoral"), user)
    plan = make_plan(load_protocols(Path(data_dir))[protocol_id], randomise=randomise, seed=seed if randomise else None)
    sess = clinic.add_session(SessionIn(subject_id=subj.id, protocol_id=protocol_id, randomise=randomise),
                              plan.model_dump(mode="json"), user, "sim:patient:S1")
    walks = 0
    opened = time.time() - (seconds + 60.0) * sum(1 for st in plan.steps if st.kind == "walk" and st.slot) - 60.0
    with clinic._lock:
        clinic._db.execute("UPDATE sessions SET started_at = ? WHERE id = ?", (opened, sess.id))
    for st in plan.steps:
        if st.kind == "walk" and st.slot and st.mode is not None:
            cfg = mode_config(st.mode)
            imp, humrac = MODES[st.mode]
            t = clinic.add_trial(sess.id, st.index, st.condition, st.slot, st.mode, imp, humrac,
                                 plan.protocol.speed_m_s, cfg.model_dump(mode="json"), user)
            write_simulated_trial(recording_path(data_dir, t.id), st.mode, seconds, trial_id=t.id,
                                  seed=seed + t.id, speed_m_s=plan.protocol.speed_m_s)
            clinic.end_trial(t.id, "done", user)
            # The simulated walks took `seconds` each, one after the other with a minute between
            # (the session backdated to hold them), not the wall time of their simulation.
            start = opened + 60.0 + walks * (seconds + 60.0)
            walks += 1
            with clinic._lock:
                clinic._db.execute("UPDATE trials SET started_at = ?, ended_at = ? WHERE id = ?",
                                   (start, start + seconds, t.id))
        elif st.kind == "questionnaire" and st.mode_1 is not None and st.mode_2 is not None:
            humrac_pair = "humrac" in st.mode_1 or "humrac" in st.mode_2
            answers = {"A1": 3, "A2": 2, "C": 4, "D": "second"}
            if humrac_pair:
                answers["B"] = 1
            clinic.add_response(sess.id, st.index, st.condition, plan.protocol.instrument, 1, st.mode_1,
                                st.mode_2, list(st.presented), answers, user)
    time.sleep(0)
    return sess.id
