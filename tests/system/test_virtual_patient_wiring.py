"""The virtual patient wired into the product: `kneetune simulate` end to end, the default plant
of `kneetune serve --sim`, falls in /api/status, the whole body in the 3D view.

The patient's own behaviour (does it walk, how well) is tested and documented with the patient
(docs/simulator.md); here only what the wiring promises is asserted.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import subprocess
import sys
import time

import httpx
import numpy as np
import pytest

from controller import law
from controller.law.frames import Contact
from controller.law.params import ControllerConfig
from controller.runtime.ipc import RingReader, RingWriter, Segment
from controller.runtime.process import make_plant
from tests.support.serve import ROOT, free_port, login, serving, wait_controller

#: Table I made hopeless: stance and late swing pull the knee to 100 deg of flexion.
HOPELESS = {"state1": {"K": 10, "k_i": 10, "theta_set_deg": 100},
            "state2": {"K": 10, "k_i": 10, "theta_set_deg": 100},
            "state4": {"K": 10, "k_i": 10, "theta_set_deg": 100}}


def _simulate(*args, timeout_s=300):
    return subprocess.run([sys.executable, "-m", "server.cli", "simulate", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout_s, env={**os.environ, "PYTHONPATH": str(ROOT)})


# -- kneetune simulate -------------------------------------------------------------------------

def test_simulate_json_has_the_metrics_and_is_deterministic_for_a_seed():
    runs = [_simulate("--mode", "viscimp", "--seconds", "3", "--seed", str(seed), "--json") for seed in (3, 3, 4)]
    for r in runs:
        assert r.returncode == 0, r.stderr
        assert "\r" not in r.stderr                               # no progress bar without a terminal
    a, b, c = (json.loads(r.stdout) for r in runs)
    for key in ("strides", "full_cycles", "full_cycle_fraction", "falls", "stance_rmse_deg", "swing_peak_deg",
                "hip_torque_peak_nm_kg", "hip_time_at_limit_pct", "handrail_load_pct_bw",
                "transition_41_after_heel_strike_ms", "heel_first_fraction", "realtime_factor"):
        assert key in a, key
    assert a["mode"] == "viscimp" and a["subject"] == "S1" and a["seconds"] == 3
    assert a["full_cycles"] >= 0 and 0.0 <= a["full_cycle_fraction"] <= 1.0 and a["falls"] >= 0
    assert 0 < a["hip_torque_peak_nm_kg"] <= 2.0 + 1e-9                     # the human's hip limit
    assert 0 <= a["hip_time_at_limit_pct"] <= 100 and a["handrail_load_pct_bw"] >= 0
    assert a["realtime_factor"] > 0
    def walked(m):
        return {k: v for k, v in m.items() if k not in ("realtime_factor", "seed")}
    assert walked(a) == walked(b) and a["seed"] == b["seed"] == 3
    assert c["seed"] == 4 and walked(c) != walked(a)


def test_simulate_shows_a_progress_bar_on_a_terminal():
    """stderr on a real pseudo-terminal: a bar; stdout (a pipe) still holds only the JSON."""
    import threading

    master, slave = os.openpty()
    bar = bytearray()

    def drain():                                   # read as it comes: a full pty would block the child
        with contextlib.suppress(OSError):         # EIO once the child closed its end
            while chunk := os.read(master, 4096):
                bar.extend(chunk)

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    try:
        p = subprocess.Popen([sys.executable, "-m", "server.cli", "simulate", "--seconds", "3", "--json"],
                             cwd=ROOT, stdout=subprocess.PIPE, stderr=slave, text=True,
                             env={**os.environ, "PYTHONPATH": str(ROOT)})
        os.close(slave)
        out, _ = p.communicate(timeout=300)
        reader.join(timeout=10)
    finally:
        os.close(master)
    assert p.returncode == 0 and json.loads(out)["seconds"] == 3
    assert b"\r" in bar and b"100 %" in bar and b"#" in bar, bytes(bar)


def test_simulate_prints_a_table_without_json():
    r = _simulate("--mode", "neurimp", "--seconds", "1", "--subject", "S2")
    assert r.returncode == 0, r.stderr
    rows = dict(line.split(None, 1) for line in r.stdout.splitlines() if len(line.split(None, 1)) == 2
                and not line.startswith(" "))
    assert rows["mode"].strip() == "neurimp" and rows["mass_kg"].strip() == "60"


@pytest.mark.parametrize("content, says", [
    ('{"state4": {"B": 5}}', "state4.B"),                                    # out of bounds
    ('{"schedule": {"state1": {"K": -1}}, "reason": "x"}', "state1.K"),     # PUT /api/gains' body
    ('{"state9": {"K": 1}}', "state9"),                                      # no such state
    ('{"impedance": "neurimp"}', "--mode"),                                  # contradicts --mode viscimp
    ("not json", "not JSON"),
])
def test_simulate_refuses_a_bad_gains_file_and_runs_nothing(tmp_path, capsys, content, says):
    from server.cli import main

    f = tmp_path / "gains.json"
    f.write_text(content)
    t0 = time.monotonic()
    assert main(["simulate", "--mode", "viscimp", "--seconds", "600", "--gains", str(f), "--json"]) == 2
    out = capsys.readouterr()
    assert out.out == "" and says in out.err, out.err
    assert time.monotonic() - t0 < 60                              # refused before a 600 s walk


def test_an_out_of_bounds_gain_is_exit_status_2_for_the_shell(tmp_path):
    f = tmp_path / "gains.json"
    f.write_text('{"state3": {"K": 11}}')
    r = _simulate("--seconds", "600", "--gains", str(f))
    assert r.returncode == 2 and "state3.K" in r.stderr and "less than or equal to 10" in r.stderr, r.stderr


def test_simulate_takes_a_gains_file_in_put_shape(tmp_path):
    f = tmp_path / "gains.json"
    f.write_text(json.dumps({"schedule": {"state4": {"B": 0.1}}, "reason": "softer terminal swing"}))
    r = _simulate("--mode", "viscimp", "--seconds", "1", "--gains", str(f), "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["mode"] == "viscimp"


def test_simulate_needs_height_and_mass_together(capsys):
    from server.cli import main

    assert main(["simulate", "--height", "1.7", "--seconds", "1"]) == 2
    assert "--mass" in capsys.readouterr().err


def test_simulate_plots_the_walk_and_measures_its_gait(tmp_path):
    png = tmp_path / "walk.png"
    r = _simulate("--mode", "neurimp+humrac", "--seconds", "4", "--plot", str(png), "--json")
    assert r.returncode == 0, r.stderr
    m = json.loads(r.stdout)
    assert {"stride_s", "step_length_m", "correlation", "handrail_at_cap_pct"} <= set(m["gait"])
    assert {"reference_invalid_pct", "active_pct"} <= set(m["humrac"])
    head = png.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    assert width > 1000 and height > 600, (width, height)
    assert str(png) in r.stderr


@pytest.mark.parametrize("name, says", [("walk.jpg", "ending in .png"), ("no/such/dir/walk.png", "does not exist")])
def test_simulate_refuses_a_bad_plot_file_and_runs_nothing(tmp_path, capsys, name, says):
    from server.cli import main

    t0 = time.monotonic()
    assert main(["simulate", "--seconds", "600", "--plot", str(tmp_path / name), "--json"]) == 2
    out = capsys.readouterr()
    assert out.out == "" and says in out.err, out.err
    assert list(tmp_path.iterdir()) == []
    assert time.monotonic() - t0 < 60                              # refused before a 600 s walk


# -- the default plant ---------------------------------------------------------------------------

def test_the_simulator_is_the_virtual_patient_and_replay_is_named():
    from controller.sim.patient_frame import PatientPlant
    from controller.sim.walking import WalkingSim

    assert isinstance(make_plant("sim")[0], PatientPlant)
    assert type(make_plant("sim", sim_plant="replay")[0]) is WalkingSim
    with pytest.raises(ValueError, match="patient or replay"):
        make_plant("sim", sim_plant="bogus")


@pytest.mark.xfail(strict=True, reason=(
    "the virtual patient cycles Table I but not with the pilot's stance kinematics: its stance RMSE "
    "is 8-19 deg over the cohort, not below 8 (docs/simulator.md, Validation)"))
@pytest.mark.parametrize("imp", ["viscimp", "neurimp"])
def test_table_i_cycles_once_per_stride(imp):
    """The dashboard's target, on the default simulator: Table I unscaled cycles 1->2->3->4->1 once
    per stride (>= 90 % of strides over 60 s at 0.75 m/s), without a fall, stance RMSE < 8 deg
    (the paper's pilot: 3.2-7.3 deg, Table IV)."""
    from controller.sim.patient import PatientOptions, run_walk

    m = run_walk(imp, 60.0, PatientOptions(seed=1))
    assert m["falls"] == 0
    assert m["strides"] >= 35 and m["full_cycle_fraction"] >= 0.9, m
    assert m["stance_rmse_deg"]["mean"] < 8.0


def test_serve_passes_the_simulator_and_subject_to_the_controller(monkeypatch):
    from controller.runtime.process import build_parser as controller_parser
    from server.cli import build_parser
    from server.supervisor import Supervisor

    monkeypatch.delenv("KNEETUNE_PLANT_FACTORY", raising=False)
    for argv, want in ((["serve"], ("patient", "S1")), (["serve", "--sim-plant", "replay"], ("replay", "S1")),
                       (["serve", "--sim", "--subject", "A"], ("patient", "A"))):
        a = build_parser().parse_args(argv)
        sup = Supervisor("sim", None, "127.0.0.1", 0, 0, ROOT, sim_plant=a.sim_plant, subject=a.subject)
        c = controller_parser().parse_args(sup.controller_argv("seg")[2:])
        assert (c.plant, c.sim_plant, c.subject) == ("sim", *want)


# -- the whole body through the ring into the 3D view ----------------------------------------------

class _Telemetry:
    def __init__(self, seg):
        self.seg = seg

    def reader(self, start="latest"):
        return RingReader(self.seg, start)


def test_the_whole_body_reaches_the_3d_view_through_the_ring():
    """The patient walks under the real tick, every tick published to a real ring; the viser scene
    following that ring shows the trunk, lifts the pelvis to the hip height and marks contacts."""
    from server.viser_scene import LegScene

    plant, config, _ = make_plant("sim")
    tc = law.compile_config(config if isinstance(config, ControllerConfig) else ControllerConfig())
    plant.start()
    seg = Segment.create(1 << 12)
    scene = LegScene("127.0.0.1", free_port())
    try:
        ring = RingWriter(seg)
        st = law.TickState(tc, plant.read().knee_angle_deg)
        n0 = scene.node_count()
        scene.follow(_Telemetry(seg))
        hips, trunks, contacts = [], [], set()
        for k in range(3000):
            f = plant.read()
            st, cmd = law.step(st, f, tc)
            plant.write(cmd)
            ring.publish(k, f, cmd, 0, 1, 0, 0, 1_000_000, 0, 0)
            if k % 100 == 99:                       # let the 30 Hz follower show this part of the walk
                seen, deadline = scene.updates, time.monotonic() + 2.0
                while scene.updates < seen + 2 and time.monotonic() < deadline:
                    time.sleep(0.01)
                hips.append(scene.pelvis.position[2])
                trunks.append(scene.trunk.visible)
                contacts.add(tuple(x.visible for x in (scene.prosthetic.heel, scene.prosthetic.toe,
                                                        scene.sound.heel, scene.sound.toe)))
        last = RingReader(seg).latest(1)[-1]
        assert int(last["contacts"]) >= 0 and math.isfinite(last["trunk_angle_deg"])
        assert scene.updates > 10 and all(trunks) and scene.node_count() == n0
        assert np.ptp(hips) > 0.005 and 0.5 < np.median(hips) < 1.2     # the pelvis follows the hip height
        assert len(contacts) >= 2                                        # contacts change as it walks
        assert any(c[0] or c[1] for c in contacts) and any(c[2] or c[3] for c in contacts)
    finally:
        scene.stop()
        plant.stop()
        seg.close()
        seg.unlink()


def test_contact_bits_name_heel_and_toe_of_each_side():
    from server.telemetry import describe_contacts

    assert describe_contacts(Contact.PROSTHETIC_HEEL | Contact.SOUND_TOE) == ["prosthetic_heel", "sound_toe"]
    assert describe_contacts(0) == []


# -- kneetune serve --sim ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def therapist(tmp_path_factory):
    with serving(tmp_path_factory.mktemp("serve-patient")) as s, httpx.Client(base_url=s.url, timeout=10) as c:
        login(c, "therapist")
        wait_controller(c)
        yield c


@pytest.mark.slow
def test_serve_runs_the_patient_and_its_gait_state_cycles(therapist):
    """/api/status names the patient; its FSM state, polled, passes through 1, 2, 3 and 4."""
    body = therapist.get("/api/status").json()
    assert body["controller"]["plant"] == "sim" and body["patient"] is not None
    assert isinstance(body["patient"]["falls"], int) and isinstance(body["patient"]["fallen"], bool)
    seen, deadline = [], time.monotonic() + 30.0
    while time.monotonic() < deadline and set(seen) != {1, 2, 3, 4}:
        s = therapist.get("/api/status").json()["controller"]["state"]
        if not seen or s != seen[-1]:
            seen.append(s)
    assert set(seen) == {1, 2, 3, 4}, seen


@pytest.mark.slow
def test_a_hopeless_schedule_makes_the_patient_fall_and_status_shows_it(therapist):
    before = therapist.get("/api/status").json()["patient"]["falls"]
    v = therapist.get("/api/gains").json()["version"]
    r = therapist.put("/api/gains", headers={"If-Match": str(v)},
                      json={"schedule": HOPELESS, "reason": "provoke a fall"})
    assert r.status_code == 200, r.text
    fallen_seen, falls, deadline = False, before, time.monotonic() + 30.0
    try:
        while time.monotonic() < deadline and not (fallen_seen and falls > before):
            p = therapist.get("/api/status").json()["patient"]
            fallen_seen |= p["fallen"]
            falls = p["falls"]
            time.sleep(0.05)
    finally:
        table_i = therapist.get("/api/gains/meta").json()["defaults"]
        v = therapist.get("/api/gains").json()["version"]
        therapist.put("/api/gains", headers={"If-Match": str(v)}, json={"schedule": table_i, "reason": "back"})
    assert falls > before and fallen_seen, (before, falls, fallen_seen)


@pytest.mark.slow
def test_serve_with_the_replay_simulator_reports_no_patient(tmp_path):
    with serving(tmp_path, args=("--sim-plant", "replay")) as s, httpx.Client(base_url=s.url, timeout=10) as c:
        login(c, "therapist")
        body = wait_controller(c)
        assert body["controller"]["plant"] == "sim" and body["patient"] is None
        assert "replay walking simulator" in s.log()
