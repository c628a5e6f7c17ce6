"""Exports: CSV per trial, C3D read back by ezc3d and c3d equal to what was written, de-identified archive."""

from __future__ import annotations

import csv
import io
import json
import zipfile

import numpy as np
import pytest

from sessions.clinic import Clinic
from sessions.export import C3D_CHANNELS, deidentified_archive, events_of, trial_c3d, trial_csv
from sessions.models import SubjectIn
from sessions.simulate import simulate_trial, simulated_session
from sessions.store import open_store


@pytest.fixture(scope="module")
def trial():
    return simulate_trial("neurimp", 6.0, seed=9)


def test_csv_holds_every_sample_and_field(trial):
    text = trial_csv(trial)
    lines = text.splitlines()
    assert lines[0].startswith("# units:") and "knee_angle_deg: prosthetic knee angle" in lines[0]
    rows = list(csv.reader(lines[1:]))
    assert rows[0][:3] == ["t_s", "tick", "t_ns"] and len(rows) == len(trial) + 1
    col = rows[0].index("knee_angle_deg")
    assert np.allclose([float(r[col]) for r in rows[1:]], trial["knee_angle_deg"], rtol=1e-8)
    assert float(rows[-1][0]) == pytest.approx((trial["t_ns"][-1] - trial["t_ns"][0]) * 1e-9)


@pytest.mark.filterwarnings("ignore:No point data found:UserWarning")
def test_c3d_read_back_equals_what_was_written(trial, tmp_path):
    ezc3d = pytest.importorskip("ezc3d")
    import c3d

    data = trial_c3d(trial, "right", "neurimp")
    path = tmp_path / "t.c3d"
    path.write_bytes(data)
    n = len(trial) // 10 * 10
    expected = np.stack([np.nan_to_num(trial[f][:n].astype(float)) for f, _, _ in C3D_CHANNELS]).astype(np.float32)
    events = events_of(trial)
    # ezc3d
    e = ezc3d.c3d(str(path))
    analogs = e["data"]["analogs"][0]
    assert e["parameters"]["ANALOG"]["RATE"]["value"][0] == 1000
    assert [lbl.strip() for lbl in e["parameters"]["ANALOG"]["LABELS"]["value"]] == [c[1] for c in C3D_CHANNELS]
    assert np.array_equal(analogs.astype(np.float32), expected)
    ev = e["parameters"]["EVENT"]
    assert ev["USED"]["value"][0] == len(events) > 5
    assert [lbl.strip() for lbl in ev["LABELS"]["value"]] == [lbl for lbl, _ in events]
    assert np.allclose(ev["TIMES"]["value"][1], [t for _, t in events], atol=1e-5)
    assert set(c.strip() for c in ev["CONTEXTS"]["value"]) == {"Right"}
    # c3d (pure Python)
    r = c3d.Reader(io.BytesIO(data))
    frames = [a for _, _, a in r.read_frames()]
    assert np.array_equal(np.concatenate(frames, axis=1).astype(np.float32), expected)


def test_deidentified_archive_has_no_names_notes_or_dates(tmp_path):
    clinic = Clinic(open_store(tmp_path))
    sid = simulated_session(clinic, tmp_path, seconds=4.0, user="Dr Jane Therapist")
    subj = clinic.subject(clinic.session(sid).subject_id)
    clinic.update_subject(subj.id, SubjectIn(**{**subj.model_dump(include=set(SubjectIn.model_fields)),
                                                "notes": "lives at Seestrasse 12"}), "Dr Jane Therapist", "x")
    z = zipfile.ZipFile(io.BytesIO(deidentified_archive(clinic, sid, tmp_path)))
    names = z.namelist()
    assert "session.json" in names and sum(n.endswith(".csv") for n in names) == 6
    blob = b"".join(z.read(n) for n in names)
    assert b"Jane" not in blob and b"Seestrasse" not in blob
    doc = json.loads(z.read("session.json"))
    assert doc["subject"]["code"] == subj.code and "notes" not in doc["subject"]
    assert all(t["start_s"] >= 0 for t in doc["trials"])
    assert not any(k in json.dumps(doc) for k in ("started_at", "answered_at", "created_at"))
    q = doc["questionnaires"][0]["answers"]
    assert q["A1"] == {"code": 3, "label": "3"} and q["D"] == {"code": "second", "label": "NeurImp"}
    assert len(doc["analysis"]) == 6


def test_a_trial_too_short_for_one_c3d_frame_is_refused_clearly(trial):
    with pytest.raises(ValueError, match="less than one 10 ms C3D frame"):
        trial_c3d(trial[:7])


@pytest.mark.filterwarnings("ignore:No point data found:UserWarning")
def test_a_ten_minute_trial_exports_every_event_read_back_by_ezc3d(tmp_path):
    ezc3d = pytest.importorskip("ezc3d")
    from sessions.recording import read_recording
    from sessions.simulate import write_simulated_trial

    n = write_simulated_trial(tmp_path / "long.ktrec", "neurimp", 600.0, simulated_s=30.0, seed=4)
    rec = read_recording(tmp_path / "long.ktrec")
    assert n == len(rec.records) == 600_000 and rec.complete
    events = events_of(rec.records)
    assert len(events) > 3 * 255                       # well past one byte of C3D dimension
    (tmp_path / "long.c3d").write_bytes(trial_c3d(rec.records, "left", "neurimp"))
    e = ezc3d.c3d(str(tmp_path / "long.c3d"))
    assert e["data"]["analogs"].shape == (1, len(C3D_CHANNELS), 600_000)
    knee = e["data"]["analogs"][0][0]
    assert np.array_equal(knee.astype(np.float32), rec.records["knee_angle_deg"].astype(np.float32))
    ev = e["parameters"]["EVENT"]
    assert ev["USED"]["value"][0] == len(events)
    parts = [""] + [str(k) for k in range(2, len(events) // 255 + 2)]
    labels = [lbl.strip() for p in parts for lbl in ev[f"LABELS{p}"]["value"]]
    times = np.concatenate([np.asarray(ev[f"TIMES{p}"]["value"])[1] for p in parts])
    contexts = {c.strip() for p in parts for c in ev[f"CONTEXTS{p}"]["value"]}
    assert labels == [lbl for lbl, _ in events] and contexts == {"Left"}
    assert np.allclose(times, [t for _, t in events], atol=1e-4)
    assert times[-1] > 590.0                           # the last events are those of the tenth minute
