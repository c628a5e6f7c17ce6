"""Exports: CSV per trial, C3D per trial, and a de-identified session archive (zip).

* CSV: one row per 1 kHz record, ``t_s`` (from the trial's first sample) and every recorded
  field, with a units line as a comment.
* C3D (via the pure-Python ``c3d`` package; read back by ``ezc3d`` in the tests): no points,
  the analog channels `C3D_CHANNELS` at 1000 Hz (10 per 100 Hz frame, float, scale 1), and the
  heel strikes and toe offs as EVENT entries ("Foot Strike" / "Foot Off", context "Right" or
  "Left" after the prosthetic side), in seconds from the first sample; beyond 255 events
  they continue in ``EVENT:TIMES2``, ``LABELS2``, ``CONTEXTS2`` (then ``3``, ...), as C3D does for
  ``POINT:LABELS2``; ``EVENT:USED`` counts them all. Trials over 65535 frames (10.9 min) use
  ``TRIAL:ACTUAL_END_FIELD``.
* The de-identified archive: the subject code (a pseudonym) and anthropometrics, the plan, the
  trials (gain snapshots, times made relative to the session start), the questionnaire answers
  as raw codes and labels with free-text items dropped, the analysis, a CSV per trial. Left
  out, as REDCap's de-identified export does: names of users, free-text notes and answers,
  calendar dates and times.
"""

from __future__ import annotations

import csv
import io
import json
import struct
import warnings
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from controller.runtime.ipc import FIELDS, GaitEvent

from .analysis import AnalysisOptions, analyse_trial, normative_band
from .clinic import Clinic
from .instruments import fill, load_instruments
from .protocol import MODE_LABELS, plan_from_json
from .recording import RecordingError, read_recording

if TYPE_CHECKING:
    import c3d

#: Analog channels of the C3D export: (recorded field, C3D label, unit).
C3D_CHANNELS: tuple[tuple[str, str, str], ...] = (
    ("knee_angle_deg", "KneeAngle", "deg"),
    ("knee_velocity_deg_s", "KneeVel", "deg/s"),
    ("reference_knee_angle_deg", "KneeRef", "deg"),
    ("knee_torque_nm", "KneeTorqueCmd", "Nm"),
    ("knee_torque_measured_nm", "KneeTorqueMeas", "Nm"),
    ("tau_impedance_nm", "TauImpedance", "Nm"),
    ("tau_adaptive_nm", "TauAdaptive", "Nm"),
    ("thigh_angle_deg", "ThighAngle", "deg"),
    ("sound_thigh_angle_deg", "SoundThigh", "deg"),
    ("sound_shank_angle_deg", "SoundShank", "deg"),
    ("gait_state", "GaitState", "1-4"),
)
C3D_POINT_RATE_HZ = 100.0
C3D_ANALOG_RATE_HZ = 1000.0
#: Largest dimension of a C3D parameter (one byte).
C3D_MAX_DIM = 255


def trial_csv(records: np.ndarray) -> str:
    """The records of one trial as CSV text (``t_s`` first, then every field)."""
    buf = io.StringIO()
    names = list(records.dtype.names or ())
    units = {n: u for n, _, u in FIELDS}
    buf.write("# units: t_s: s from the first sample; " + "; ".join(f"{n}: {units.get(n, '')}" for n in names) + "\n")
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["t_s", *names])
    if len(records):
        t0 = int(records["t_ns"][0])
        t_s = (records["t_ns"] - t0) * 1e-9
        cols = [np.char.mod("%.6f", t_s)]
        for n in names:
            col = records[n]
            cols.append(np.char.mod("%d", col) if col.dtype.kind == "i" else np.char.mod("%.9g", col))
        buf.write("\n".join(",".join(row) for row in zip(*cols, strict=True)))
        buf.write("\n")
    return buf.getvalue()


def events_of(records: np.ndarray) -> list[tuple[str, float]]:
    """(label, time s from the first sample) of every heel strike and toe off."""
    if not len(records):
        return []
    ev = records["gait_events"]
    t0 = int(records["t_ns"][0])
    out = [("Foot Strike", (int(records["t_ns"][i]) - t0) * 1e-9) for i in np.flatnonzero(ev & GaitEvent.HEEL_STRIKE)]
    out += [("Foot Off", (int(records["t_ns"][i]) - t0) * 1e-9) for i in np.flatnonzero(ev & GaitEvent.TOE_OFF)]
    return sorted(out, key=lambda e: e[1])


def trial_c3d(records: np.ndarray, side: str = "right", description: str = "") -> bytes:
    """One trial as C3D bytes (see the module docstring)."""
    import c3d

    per = int(C3D_ANALOG_RATE_HZ / C3D_POINT_RATE_HZ)
    n_frames = len(records) // per   # whole frames only: the last < 10 ms are not in the C3D
    if n_frames == 0:
        raise ValueError(f"{len(records)} samples are less than one {1000 / C3D_POINT_RATE_HZ:g} ms C3D frame")
    w = c3d.Writer(point_rate=C3D_POINT_RATE_HZ, analog_rate=C3D_ANALOG_RATE_HZ, point_scale=-1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)   # "no point data": this file has analog channels only
        _fill_c3d(w, records, side, description, per, n_frames)
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        w.write(buf)
    return buf.getvalue()


def _fill_c3d(w: c3d.Writer, records: np.ndarray, side: str, description: str, per: int, n_frames: int) -> None:
    data = np.stack([np.nan_to_num(records[f][:n_frames * per].astype(np.float64), nan=0.0)
                     for f, _, _ in C3D_CHANNELS]).astype(np.float32)
    points = np.zeros((0, 5), np.float32)
    w.add_frames([(points, data[:, k * per:(k + 1) * per]) for k in range(n_frames)])
    w.set_analog_labels([label for _, label, _ in C3D_CHANNELS])
    w.set_analog_general_scale(1.0)
    w.set_analog_scales(np.ones(len(C3D_CHANNELS), np.float32))
    w.set_analog_offsets(np.zeros(len(C3D_CHANNELS), np.int16))
    w.analog_group.add_str("UNITS", "channel units", _pack([u for _, _, u in C3D_CHANNELS], 8), 8,
                           len(C3D_CHANNELS))
    events = [e for e in events_of(records) if e[1] < n_frames / C3D_POINT_RATE_HZ]
    ctx = "Right" if side == "right" else "Left"
    g = w.add_group(w.numeric_key_next, "EVENT", "gait events (prosthetic side)")
    g.add_param("USED", desc="number of events", bytes_per_element=2, bytes=struct.pack("<h", len(events)),
                dimensions=[])
    # A parameter dimension is one byte: more than 255 events continue in TIMES2, LABELS2, ...,
    # the C3D convention of POINT:LABELS2 (c3d.org, "POINT:LABELS2").
    for k in range(0, len(events), C3D_MAX_DIM):
        part, suffix = events[k:k + C3D_MAX_DIM], "" if k == 0 else str(k // C3D_MAX_DIM + 1)
        times = np.zeros((len(part), 2), np.float32)   # (minutes, seconds) per event; C3D dims fastest first
        times[:, 1] = [t for _, t in part]
        g.add_param(f"TIMES{suffix}", desc="event times (min, s)", bytes_per_element=4, bytes=times.tobytes(),
                    dimensions=[2, len(part)])
        g.add_str(f"LABELS{suffix}", "event labels", _pack([lbl for lbl, _ in part], 16), 16, len(part))
        g.add_str(f"CONTEXTS{suffix}", "event contexts", _pack([ctx] * len(part), 8), 8, len(part))
    if description:
        w.trial_group.add_str("DESCRIPTION", "trial", description[:64], len(description[:64]))


def _pack(labels: list[str], width: int) -> str:
    return "".join(lbl[:width].ljust(width) for lbl in labels)


def _no_progress(_f: float, _what: str) -> None:
    """Ignore progress."""


def deidentified_archive(clinic: Clinic, session_id: int, data_dir: str | Path,
                         options: AnalysisOptions | None = None,
                         progress: Callable[[float, str], None] = _no_progress) -> bytes:
    """The session as a de-identified zip (see the module docstring).

    ``progress(fraction 0..1, what)`` is called per trial, for the dashboard's progress bar (the browser
    translates each ``what``: web/messages.js, jobSteps).
    """
    sess = clinic.session(session_id)
    subj = clinic.subject(sess.subject_id)
    plan = plan_from_json(sess.plan)
    t0 = sess.started_at
    band = normative_band(plan.protocol.speed_m_s, subj.height_m)
    instruments = load_instruments(Path(data_dir))
    trials, analyses = [], {}
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        all_trials = clinic.trials(session_id)
        progress(0.0, "reading the session")
        for i, t in enumerate(all_trials):
            progress(0.95 * i / max(1, len(all_trials)), f"trial {t.id}")
            trials.append({"trial": t.id, "step_index": t.step_index, "condition": t.condition, "slot": t.slot,
                           "control_mode": t.control_mode, "impedance": t.impedance, "humrac": t.humrac,
                           "speed_m_s": t.speed_m_s, "status": t.status, "start_s": round(t.started_at - t0, 3),
                           "duration_s": None if t.ended_at is None else round(t.ended_at - t.started_at, 3),
                           "config": t.config})
            try:
                rec = read_recording(Path(data_dir) / t.recording)
            except (OSError, RecordingError):
                continue   # listed in trials without samples; the report says why
            z.writestr(f"trials/trial-{t.id:06d}.csv", trial_csv(rec.records))
            an = analyse_trial(rec.records, options, band).summary()
            an.update(recording_complete=rec.complete, torn_tail_bytes=rec.torn_tail_bytes, lost=rec.lost_total)
            analyses[t.id] = an
        answers = []
        for r in clinic.responses(session_id):
            inst = instruments.get((r.instrument_id, r.instrument_version))
            kept = {}
            for k, v in r.answers.items():
                item = next((i for i in inst.items if i.id == k), None) if inst else None
                if item is None or item.type == "text":
                    continue   # free text may identify
                kept[k] = {"code": v, "label": fill(item.label(v), MODE_LABELS[r.presented[0]],
                                                    MODE_LABELS[r.presented[-1]])}
            answers.append({"step_index": r.step_index, "condition": r.condition, "instrument": r.instrument_id,
                            "instrument_version": r.instrument_version, "mode_1": r.mode_1, "mode_2": r.mode_2,
                            "presented": r.presented, "answers": kept})
        doc = {"format": "kneetune de-identified session", "version": 1,
               "subject": {"code": subj.code, "height_m": subj.height_m, "mass_kg": subj.mass_kg,
                           "prosthetic_side": subj.prosthetic_side, "amputation_level": subj.amputation_level},
               "session": {"plant": sess.plant, "plan": plan.model_dump(mode="json")},
               "trials": trials, "analysis": {str(k): v for k, v in analyses.items()},
               "questionnaires": answers,
               "safety_events": [{"t_s": round(e.at - t0, 3), "trial": e.trial_id, "kind": e.kind}
                                 for e in clinic.safety_events(session_id)],
               "left_out": ["user names", "free-text notes and answers", "calendar dates and times"]}
        z.writestr("session.json", json.dumps(doc, indent=1, sort_keys=True))
    progress(1.0, "done")
    return buf.getvalue()
