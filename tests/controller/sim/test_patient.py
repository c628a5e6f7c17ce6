"""The virtual patient: body, determinism, falls as events, hip limits, walk metrics, refused gains."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller import law
from controller.errors import ParameterError
from controller.law.frames import Command, DriveMode
from controller.runtime.plant import Plant
from controller.sim.patient import SUBJECTS, PatientOptions, VirtualPatient, run_walk
from controller.sim.patient import body as B
from controller.sim.patient import human as H
from controller.sim.patient.walk import config_for


def _walk(plant: VirtualPatient, mode: str, ticks: int, gains: dict | None = None):
    tc = law.compile_config(config_for(mode, gains))
    st = law.TickState(tc, plant.read().knee_angle_deg)
    out = []
    for _ in range(ticks):
        f = plant.read()
        st, c = law.step(st, f, tc)
        plant.write(c)
        out.append((f.knee_angle_deg, f.thigh_angle_deg, f.sound_shank_angle_deg, f.reference_knee_angle_deg,
                    float(plant._ctrl[B.A_P_HIP]), float(plant._ctrl[B.A_S_HIP])))
    return np.array(out)


def test_body_scales_with_the_subject():
    masses = {}
    for name, (h, m) in SUBJECTS.items():
        p = VirtualPatient(PatientOptions(subject=name))
        g = p.geometry
        assert g.L_t == pytest.approx(0.245 * h) and g.L_s == pytest.approx(0.246 * h)
        body = float(p.model.body_mass.sum())
        # Winter's segments (HAT, two thighs, sound shank and foot) plus the prosthesis' shank and foot
        expected = m * (0.678 + 2 * 0.100 + 0.0465 + 0.0145) + 2.6 + 0.9
        assert body == pytest.approx(expected, rel=1e-4)
        masses[name] = body
    assert masses["S1"] > masses["A"] > masses["S2"]
    p = VirtualPatient(PatientOptions(subject=None, height_m=1.60, mass_kg=55.0))
    assert p.geometry.L_t == pytest.approx(0.245 * 1.60)
    with pytest.raises(ValueError, match="height_m and mass_kg"):
        PatientOptions(subject=None, height_m=1.6)


def test_is_a_sim_plant_with_pose_and_contacts():
    p = VirtualPatient(PatientOptions(seed=2))
    assert isinstance(p, Plant) and p.kind == "sim"
    p.start()
    pose = p.body_pose()
    assert set(pose) == {"trunk", "prosthetic_thigh", "prosthetic_shank", "prosthetic_foot", "sound_thigh",
                         "sound_shank", "sound_foot"}
    assert pose["trunk"][1] == pytest.approx(p.geometry.hip_height_m, abs=0.1)
    assert pose["prosthetic_foot"][0] > pose["sound_foot"][0]      # starts at a prosthetic heel strike
    assert set(p.contacts()) == {"prosthetic_heel", "prosthetic_toe", "sound_heel", "sound_toe"}
    _walk(p, "viscimp", 300)
    assert any(p.contacts().values())
    stats = p.strategy_stats()
    for k in ("hip_torque_peak_nm_kg", "hip_time_at_limit_pct", "handrail_load_pct_bw", "heel_first_contacts"):
        assert k in stats


def test_deterministic_for_a_seed():
    a = _walk(VirtualPatient(PatientOptions(seed=5)), "neurimp", 1500)
    b = _walk(VirtualPatient(PatientOptions(seed=5)), "neurimp", 1500)
    c = _walk(VirtualPatient(PatientOptions(seed=6)), "neurimp", 1500)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    # without noise two seeds agree
    d = _walk(VirtualPatient(PatientOptions(seed=5, noise=False)), "neurimp", 1500)
    e = _walk(VirtualPatient(PatientOptions(seed=6, noise=False)), "neurimp", 1500)
    np.testing.assert_array_equal(d, e)


def test_a_fall_is_an_event_then_the_patient_stands_again():
    # a knee driven into flexion (a hopeless command) cannot carry a person: the patient falls
    p = VirtualPatient(PatientOptions(seed=1, fall_pause_s=0.2))
    p.start()
    cmd = Command()
    cmd.mode = DriveMode.TORQUE
    cmd.knee_torque_nm = 50.0
    fallen_seen = stood_again = False
    for _ in range(8000):
        f = p.read()
        assert all(math.isfinite(v) for v in (f.knee_angle_deg, f.thigh_angle_deg))
        p.write(cmd)
        if p.fallen:
            fallen_seen = True
        elif fallen_seen:
            stood_again = True
            break
    assert p.falls >= 1 and fallen_seen and stood_again
    # set back at the start pose: hip at standing height, prosthetic knee nearly straight
    q0, _ = p._pose0
    np.testing.assert_allclose(p._q, q0, atol=0.02)
    assert p.strategy_stats()["falls"] == p.falls


def test_hip_torque_stays_within_its_value_and_rate_limits():
    o = PatientOptions(seed=3, hip_max_nm_kg=1.5, hip_rate_nm_kg_s=20.0)
    p = VirtualPatient(o)
    p.start()
    tr = _walk(p, "viscimp", 4000, gains={"state3": {"K": 4.2}})
    lim = 1.5 * p.mass_kg
    hips = tr[:, 4:6]
    assert np.abs(hips).max() <= lim + 1e-9
    step = 20.0 * p.mass_kg * 0.001
    d = np.abs(np.diff(hips, axis=0))
    # resets after a fall start again from zero torque; otherwise the rate limit holds
    assert np.quantile(d, 0.999) <= step + 1e-9
    assert p.strategy_stats()["hip_torque_peak_nm_kg"] <= 1.5 + 1e-9


def test_ideal_actuator_passes_the_command_through():
    p = VirtualPatient(PatientOptions(actuator="ideal", seed=0))
    p.start()
    cmd = Command()
    cmd.mode = DriveMode.TORQUE
    cmd.knee_torque_nm = 12.5
    p.read()
    p.write(cmd)
    assert p._ctrl[B.A_P_KNEE] == 12.5
    assert p.read().knee_torque_nm == 12.5
    # the SEA delivers a step with its bandwidth, not at once
    s = VirtualPatient(PatientOptions(actuator="sea", seed=0))
    s.start()
    s.read()
    s.write(cmd)
    assert abs(s._ctrl[B.A_P_KNEE]) < 12.5


def test_short_walk_metrics_are_sane():
    m = run_walk("viscimp", 6.0, PatientOptions(seed=1))
    for k in ("strides", "full_cycles", "full_cycle_fraction", "falls", "stance_rmse_deg", "swing_peak_deg",
              "hip_torque_peak_nm_kg", "hip_time_at_limit_pct", "handrail_load_pct_bw",
              "transition_41_after_heel_strike_ms", "heel_first_fraction", "realtime_factor", "diagnosis"):
        assert k in m, k
    assert m["strides"] >= 1
    assert 0.0 <= m["full_cycle_fraction"] <= 1.0
    assert 0.0 < m["hip_torque_peak_nm_kg"] <= 2.0 + 1e-9
    assert 0.0 <= m["hip_time_at_limit_pct"] <= 100.0
    assert 0.0 <= m["handrail_load_pct_bw"] <= 20.0
    assert m["realtime_factor"] > 0
    assert isinstance(m["diagnosis"], list)
    r = m["stance_rmse_deg"]["mean"]
    assert r is None or 0.0 < r < 90.0


def test_a_bad_gain_schedule_is_refused_whole():
    with pytest.raises(ParameterError) as e:
        run_walk("viscimp", 1.0, PatientOptions(), gains={"state1": {"K": 3.0}, "state4": {"B": 5.0}})
    assert "state4.B" in str(e.value)
    with pytest.raises(ParameterError):
        run_walk("viscimp", 1.0, PatientOptions(), gains={"state9": {"K": 1.0}})
    with pytest.raises(ParameterError, match="mode"):
        run_walk("slowimp", 1.0, PatientOptions())
    # a valid change is applied: the schedule the walk runs carries it
    assert config_for("neurimp", {"state4": {"B": 0.02}}).schedule.state4.B == 0.02
    assert config_for("neurimp", {"state4": {"B": 0.02}}).schedule.impedance == "neurimp"


def test_human_never_sees_the_prosthesis_state():
    # the human controller's inputs are the body's joints, contacts and its own state only
    import inspect
    src = inspect.signature(H.control.py_func)
    assert list(src.parameters) == ["q", "qd", "touch", "P", "S", "rn", "ctrl", "frc"]


def test_search_box_round_trips_and_costs_falls():
    from controller.sim.patient import search

    hp = H.HumanParams()
    back = search.decode(search.encode(hp), hp)
    for n in search.SEARCHED:
        assert getattr(back, n) == pytest.approx(getattr(hp, n))
    # out-of-box values are clipped to the bounds, never outside them
    lo = search.decode(np.full(len(search.SEARCHED), -1.0), hp)
    assert lo.theta0 == H.HumanParams.model_fields["theta0"].metadata[0].ge
    base = {"first_fall_s": None, "full_cycle_fraction": 1.0, "stance_rmse_deg": {"mean": 5.0},
            "hip_time_at_limit_pct": 0.0, "handrail_load_pct_bw": 0.0, "heel_first_fraction": 1.0,
            "mean_speed_m_s": 0.75, "prosthetic_stance_pct": {"mean": 60.0}, "stride_s": {"mean": 1.3},
            "strategies": {"hip_drop_mean_cm": 3.0, "trunk_lean_mean_deg": 4.0}}
    assert search.walk_cost(base, 10.0, 0.75) == 0.0
    # a hurried prosthetic stance, a crouch and a stoop cost what the docstring says
    assert search.walk_cost({**base, "prosthetic_stance_pct": {"mean": 45.0}}, 10.0, 0.75) == pytest.approx(10.0)
    assert search.walk_cost({**base, "strategies": {"hip_drop_mean_cm": 9.0, "trunk_lean_mean_deg": -12.0}},
                            10.0, 0.75) == pytest.approx(24.0)
    assert search.walk_cost({**base, "first_fall_s": 2.0}, 10.0, 0.75) == pytest.approx(80.0)


def test_underdamped_swing_extension_shows_as_terminal_impact():
    o = PatientOptions(subject="S2", seed=0)
    base = run_walk("viscimp", 20.0, o)
    soft = run_walk("viscimp", 20.0, o, gains={"state4": {"B": 0.02}})
    assert soft["terminal_impact_fraction"] >= 0.9
    assert soft["terminal_impact_fraction"] > base["terminal_impact_fraction"] + 0.3
    assert any("terminal impact" in d for d in soft["diagnosis"])


def test_simulate_takes_the_papers_clme(monkeypatch, capsys):
    """``kneetune simulate --clme paper`` walks with HuMRAC's CLME set to ``mlp_paper``; a name
    that is no shipped estimator is refused before the walk."""
    import json

    import controller.sim.patient.walk as walk
    from controller.sim import cli as sim_cli
    from server.cli import build_parser

    seen, real = {}, walk.record_walk
    monkeypatch.setattr(walk, "record_walk", lambda *a, **kw: seen.update(kw) or real(*a, **kw))   # a spy
    args = build_parser().parse_args(["simulate", "--mode", "neurimp+humrac", "--seconds", "1", "--clme", "paper",
                                      "--json"])
    assert sim_cli.simulate(args) == 0 and seen["clme_model"] == "mlp_paper"
    assert json.loads(capsys.readouterr().out)["mode"] == "neurimp+humrac"
    monkeypatch.undo()
    with pytest.raises((ValueError, ParameterError)):
        run_walk("neurimp+humrac", 1.0, clme_model="no_such_model")
