"""Hardware profile: validation with clear messages, JSON and TOML files, the shipped example."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from controller.errors import ParameterError
from controller.hw.emulators import emulated_profile, parse_faults
from controller.hw.profile import HardwareProfile, load_profile, save_profile

EXAMPLE = Path(__file__).resolve().parents[3] / "controller" / "hw" / "profiles" / "emulated.json"


def _data(tmp_path):
    return json.loads(emulated_profile(tmp_path).model_dump_json())


def test_shipped_example_loads():
    p = load_profile(EXAMPLE)
    assert p.knee_counts_per_rev == 2**17
    assert p.actuator.torque_limit_nm == pytest.approx(60.0)
    assert set(p.imus) == {"foot_left", "shank_left", "thigh_left", "foot_right", "shank_right", "thigh_right"}


def test_round_trip_json_and_toml(tmp_path):
    p = emulated_profile(tmp_path)
    save_profile(p, tmp_path / "p.json")
    assert load_profile(tmp_path / "p.json") == p
    toml = f'''
board_port = "{tmp_path}/board"
prosthetic_side = "left"
[calibration]
knee_offset_counts = 100
knee_direction = -1
[actuator]
motor_inertia_kg_m2 = 1e-5
gear_ratio = 100
spring_stiffness_nm_rad = 300
torque_constant_nm_a = 0.03
current_limit_a = 20
motor_counts_per_rev = 4096
[torque_loop]
kp_a_nm = 0.2
ki_a_nm_s = 0.5
[imus.thigh_left]
port = "/dev/ttyS1"
[imus.foot_left]
port = "/dev/ttyS2"
[imus.thigh_right]
port = "/dev/ttyS3"
[imus.shank_right]
port = "/dev/ttyS4"
'''
    (tmp_path / "p.toml").write_text(toml)
    q = load_profile(tmp_path / "p.toml")
    assert q.prosthetic_side == "left" and q.calibration.knee_direction == -1


@pytest.mark.parametrize("edit,field,words", [
    (lambda d: d["actuator"].update(gear_ratio=0.5), "actuator.gear_ratio", "greater than 1"),
    (lambda d: d["calibration"].update(knee_direction=2), "calibration.knee_direction", ""),
    (lambda d: d.update(board_baud=115200), "(schedule)", "230400"),
    (lambda d: d["imus"]["thigh_right"].update(baud=115200), "imus.thigh_right", "cannot carry"),
    (lambda d: d["imus"].pop("thigh_right"), "(schedule)", "thigh_right"),
    (lambda d: d["imus"].update(hand_left={"port": "/dev/x"}), "(schedule)", "unknown IMU"),
    (lambda d: d["imus"]["foot_left"].update(port=d["board_port"]), "(schedule)", "own port"),
    (lambda d: d["calibration"].update(knee_offset_counts=2**17), "(schedule)", "2**knee_encoder_bits"),
    (lambda d: d.update(colour="red"), "colour", "Extra"),
])
def test_refusals_name_the_field(tmp_path, edit, field, words):
    d = _data(tmp_path)
    edit(d)
    (tmp_path / "bad.json").write_text(json.dumps(d))
    with pytest.raises(ParameterError) as exc:
        load_profile(tmp_path / "bad.json")
    fields = [p["field"] for p in exc.value.problems]
    assert any(f.startswith(field) for f in fields), fields
    assert words in str(exc.value)


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(ParameterError, match="cannot read"):
        load_profile(tmp_path / "missing.json")
    (tmp_path / "x.json").write_text("{not json")
    with pytest.raises(ParameterError, match="not valid json"):
        load_profile(tmp_path / "x.json")


def test_profile_is_frozen(tmp_path):
    p = emulated_profile(tmp_path)
    with pytest.raises(Exception):  # noqa: B017 - pydantic's frozen error type
        p.board_baud = 1
    assert isinstance(p, HardwareProfile)


def test_fault_spec():
    out = parse_faults("board:stall:1:0.05@5, thigh_right:garbage:200@2,foot_left:unplug")
    assert [(t, d, f.kind, f.count, f.duration_s) for t, d, f in out] == [
        (0.0, "foot_left", "unplug", 1, 0.0), (2.0, "thigh_right", "garbage", 200, 0.0),
        (5.0, "board", "stall", 1, 0.05)]
    for bad in ("board", "knee:stall", "board:melt", "board:drop:x"):
        with pytest.raises(ValueError):
            parse_faults(bad)
