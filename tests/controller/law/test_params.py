"""Parameter models: Table I defaults, bounds that name the field, JSON round trip."""

import json

import pytest

from controller.errors import ParameterError
from controller.law.params import ControllerConfig, GainSchedule, Limits, parse, to_json


def test_table_i_defaults():
    s = GainSchedule()
    assert [s.state(i).K for i in (1, 2, 3, 4)] == [3.84, 2.09, 1.40, 0.18]
    assert [s.state(i).B for i in (1, 2, 3, 4)] == [0.02, 0, 0, 0.2]
    assert [s.state(i).k_i for i in (1, 2, 3, 4)] == [2.09, 1.4, 1.4, 0.18]
    assert [s.state(i).b_i for i in (1, 2, 3, 4)] == [0.02, 0.02, 0.04, 0.02]
    assert [s.state(i).k_MS for i in (1, 2, 3, 4)] == [1.92, 1.05, 0, 0]
    assert [s.state(i).b_MS for i in (1, 2, 3, 4)] == [0.01, 0.02, 0, 0]
    assert [s.state(i).k_GTO for i in (1, 2, 3, 4)] == [0.1, 0, 0.1, 0]
    assert [s.state(i).theta_set_deg for i in (1, 2, 3, 4)] == [8, 7, 20, 20]
    assert [s.state(i).exit_theta_deg for i in (1, 2, 3, 4)] == [10, 20, 50, 15]
    assert [s.state(i).exit_dtheta_deg_s for i in (1, 2, 3, 4)] == [5.7, 5.7, 0, None]


def _with(**state1):
    d = GainSchedule().model_dump(mode="json")
    d["state1"].update(state1)
    return d


@pytest.mark.parametrize(("field", "value", "bound"), [
    ("K", 12.0, "<= 10"), ("K", -0.1, ">= 0"), ("B", 1.5, "<= 1"),
    ("k_GTO", 0.6, "<= 0.5"), ("theta_set_deg", 130, "<= 110"),
])
def test_out_of_range_field_is_named_with_value_and_bound(field, value, bound):
    with pytest.raises(ParameterError) as exc:
        parse(GainSchedule, _with(**{field: value}))
    (p,) = exc.value.problems
    assert p["field"] == f"state1.{field}"
    assert p["value"] == value
    assert p["bound"] == bound
    assert f"state1.{field}" in str(exc.value)


def test_every_offending_field_is_listed():
    d = _with(K=99, b_i=7)
    d["state3"]["k_MS"] = -1
    with pytest.raises(ParameterError) as exc:
        parse(GainSchedule, d)
    assert sorted(p["field"] for p in exc.value.problems) == ["state1.K", "state1.b_i", "state3.k_MS"]


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), "3.8", None])
def test_non_numbers_are_refused(bad):
    with pytest.raises(ParameterError):
        parse(GainSchedule, _with(K=bad))


def test_unknown_field_refused():
    with pytest.raises(ParameterError) as exc:
        parse(GainSchedule, _with(stiffness=1.0))
    assert exc.value.problems[0]["field"] == "state1.stiffness"


def test_cross_field_rules():
    with pytest.raises(ParameterError, match=r"state1\.exit_theta_deg must be below"):
        parse(GainSchedule, _with(exit_theta_deg=25))
    with pytest.raises(ParameterError, match="exit_dtheta_deg_s is required"):
        parse(GainSchedule, _with(exit_dtheta_deg_s=None))


def test_models_are_frozen():
    s = GainSchedule()
    with pytest.raises(Exception, match="frozen"):
        s.state1.K = 5.0  # type: ignore[misc]


def test_json_round_trip():
    s = parse(GainSchedule, _with(K=4.5))
    text = to_json(s)
    assert parse(GainSchedule, text) == s
    assert json.loads(text)["state1"]["K"] == 4.5
    lim = Limits(torque_max_nm=80)
    assert parse(Limits, to_json(lim)) == lim


def test_limits_consistency():
    with pytest.raises(ParameterError, match="adaptive_torque_max_nm"):
        parse(Limits, {"torque_max_nm": 30, "adaptive_torque_max_nm": 40})


def test_gto_loop_stability_check_with_gain_scale():
    # Table I k_GTO = 0.1: scaled by 5 gives loop gain 0.5 (stable), by 10 gives 1.0 (refused)
    ControllerConfig(gain_scale=5)
    with pytest.raises(ParameterError, match="loop gain"):
        parse(ControllerConfig, {"gain_scale": 10})
    parse(ControllerConfig, {"gain_scale": 10, "scale_k_gto": False})
