"""CLME: held-out error on real gait data, the half-stride pairing, NaN safety, the shipped models."""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path

import numpy as np
import pytest

from controller.errors import ParameterError
from controller.law import clme
from controller.law.params import parse
from controller.models import clme_train

ROOT = Path(__file__).resolve().parents[3]
MODELS = ROOT / "controller" / "models"
FILES = (clme_train.WINTER_FILE, clme_train.SCHWARTZ_FILE, clme_train.SCHWARTZ_EVENTS_FILE)

#: Stated bounds (docs/clme.md): mean leave-speed-band-out RMSE as a fraction of the RMSE of the
#: constant estimate (training-mean knee angle / velocity) on the same held-out curves ...
RATIO_BOUND = {"linear": (0.55, 0.55), "quadratic": (0.4, 0.35), "mlp": (0.3, 0.3)}  # (angle, velocity)
#: ... and in absolute terms, deg (angle) and deg/s (velocity); 5 deg is the target for the default.
ABS_BOUND = {"linear": (9.0, 80.0), "quadratic": (7.0, 55.0), "mlp": (5.0, 40.0)}
KINDS = ["linear", "quadratic", "mlp"]


def _data_dir() -> Path:
    d = clme_train.default_data_dir()   # the gait data ships with the package
    missing = [f for f in FILES if not (d / f).is_file()]
    assert not missing, f"the package's gait data lacks {missing} in {d}"
    return d


@pytest.fixture(scope="module")
def data_dir() -> Path:
    return _data_dir()


@pytest.fixture(scope="module")
def curves(data_dir):
    return clme_train.load_curves(data_dir)


@pytest.fixture(scope="module")
def trained(data_dir):
    """A fresh training run per feature set (from the CSVs, not from the shipped files)."""
    return {kind: clme_train.train(data_dir, kind) for kind in KINDS}


def _ratios(rows) -> tuple[float, float, float, float]:
    loco = [r for r in rows if r.split == clme_train.HELD_OUT_SPLIT]
    assert len(loco) == 6
    angle = float(np.mean([r.angle_rmse_deg for r in loco]))
    vel = float(np.mean([r.velocity_rmse_deg_s for r in loco]))
    base_a = float(np.mean([r.baseline_angle_rmse_deg for r in loco]))
    base_v = float(np.mean([r.baseline_velocity_rmse_deg_s for r in loco]))
    return angle, vel, angle / base_a, vel / base_v


@pytest.mark.parametrize("kind", KINDS)
def test_held_out_error_below_bound(trained, kind):
    angle, vel, ratio_a, ratio_v = _ratios(trained[kind].training.held_out)
    assert ratio_a <= RATIO_BOUND[kind][0], f"held-out angle RMSE {angle:.2f} deg is {ratio_a:.2f} of the constant's"
    assert ratio_v <= RATIO_BOUND[kind][1], f"held-out velocity RMSE {vel:.1f} deg/s is {ratio_v:.2f} of the constant's"
    assert angle <= ABS_BOUND[kind][0]
    assert vel <= ABS_BOUND[kind][1]


def test_bound_rejects_an_uninformed_estimator(curves):
    # The same check applied to a constant estimate (zero coefficients, training mean) must fail.
    rows = []
    for test in curves:
        train = clme_train.held_out_train(curves, test)
        mean_a = float(np.mean([c.knee_deg.mean() for c in train]))
        mean_v = float(np.mean([c.knee_vel_deg_s.mean() for c in train]))
        const = clme.ClmeModel(angle_coef=(0.0,) * 6, angle_offset_deg=mean_a,
                               velocity_coef=(0.0,) * 6, velocity_offset_deg_s=mean_v)
        rows.append(clme_train.error_row(const, train, test, clme_train.HELD_OUT_SPLIT))
    _, _, ratio_a, ratio_v = _ratios(rows)
    assert ratio_a > RATIO_BOUND["linear"][0] and ratio_v > RATIO_BOUND["linear"][1]


def test_stance_and_swing_errors_reported(curves):
    rows = clme_train.held_out_rows(curves, "linear")
    for r in rows:
        assert r.angle_rmse_deg**2 == pytest.approx(
            (r.angle_stance_rmse_deg**2 * _stance_fraction(curves, r.test)
             + r.angle_swing_rmse_deg**2 * (1 - _stance_fraction(curves, r.test))), rel=2e-3, abs=0.02)


def _stance_fraction(curves, name: str) -> float:
    return float(next(c for c in curves if c.name == name).stance.mean())


def _csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def test_winter_sound_leg_is_half_a_stride_away(data_dir, curves):
    rows = _csv(data_dir / clme_train.WINTER_FILE)
    winter = next(c for c in curves if c.name == "Winter")
    assert len(winter.knee_deg) == 69
    # Prosthetic heel contact (frame 28) pairs with the sound leg at frame 62.5; frame 80 with 45.5.
    for k, frame in ((0, 62.5), (52, 45.5)):
        lo, hi = rows[int(frame) - 1], rows[int(frame)]
        thigh = (float(lo["thigh_theta_deg"]) + float(hi["thigh_theta_deg"])) / 2
        shank = (float(lo["leg_theta_deg"]) + float(hi["leg_theta_deg"])) / 2
        w_t = math.degrees(float(lo["thigh_omega_rad_s"]) + float(hi["thigh_omega_rad_s"])) / 2
        assert winter.sound[k, 0] == pytest.approx(thigh, abs=0.5)
        assert winter.sound[k, 2] == pytest.approx(shank, abs=0.5)
        assert winter.sound[k, 1] == pytest.approx(w_t, abs=10)
    r28 = rows[27]
    assert winter.knee_deg[0] == pytest.approx(float(r28["thigh_theta_deg"]) - float(r28["leg_theta_deg"]))
    # the residual thigh is the same leg's thigh at the knee's own frame
    assert winter.residual[0, 0] == pytest.approx(float(r28["thigh_theta_deg"]))
    assert winter.residual[0, 1] == pytest.approx(math.degrees(float(r28["thigh_omega_rad_s"])))


def test_schwartz_sound_leg_is_half_a_stride_away(data_dir, curves):
    rows = _csv(data_dir / clme_train.SCHWARTZ_FILE)

    def at(quantity: str, pct: int) -> float:
        return next(float(r["mean"]) for r in rows if r["table"] == "joint_rotations" and r["quantity"] == quantity
                    and r["speed_group"] == "Slow" and float(r["pct_gait_cycle"]) == pct)

    slow = next(c for c in curves if c.name == "Schwartz-Slow")
    assert slow.knee_deg[5] == pytest.approx(at("Knee Flex/Extension", 10))
    thigh_60 = 90 + at("Hip Flex/Extension", 60) - at("Pelvic Ant/Posterior Tilt", 60)
    assert slow.sound[5, 0] == pytest.approx(thigh_60)
    assert slow.sound[5, 2] == pytest.approx(thigh_60 - at("Knee Flex/Extension", 60))
    assert slow.residual[5, 0] == pytest.approx(90 + at("Hip Flex/Extension", 10) - at("Pelvic Ant/Posterior Tilt", 10))
    assert slow.stance.mean() == pytest.approx(0.62)


def _assert_same(shipped, fresh, rel: float, where: str = "model") -> None:
    """Equal structure and text; numbers within ``rel``, rounded RMSE figures within one rounding step."""
    if isinstance(shipped, dict):
        assert shipped.keys() == fresh.keys(), where
        for k in shipped:
            _assert_same(shipped[k], fresh[k], rel, f"{where}.{k}")
    elif isinstance(shipped, list | tuple):
        assert len(shipped) == len(fresh), where
        for i, (s, f) in enumerate(zip(shipped, fresh, strict=True)):
            _assert_same(s, f, rel, f"{where}[{i}]")
    elif isinstance(shipped, float) and where.endswith(("_rmse_deg", "_rmse_deg_s")):
        assert shipped == pytest.approx(fresh, abs=2e-3), where   # RMSE figures, rounded to 1e-3
    elif isinstance(shipped, float):
        assert shipped == pytest.approx(fresh, rel=rel, abs=1e-12), where
    else:
        assert shipped == fresh, where


@pytest.mark.parametrize("kind", ["linear", "quadratic"])
def test_shipped_model_equals_fresh_training(trained, kind):
    # least squares, rounded to 10 digits: another LAPACK may flip a last digit, never more
    fresh, shipped = trained[kind], clme.load(MODELS / f"clme_{kind}.json")
    regenerate = f"regenerate: {clme_train.command(kind)}"
    assert fresh.training.command == shipped.training.command == clme_train.command(kind)
    _assert_same(shipped.model_dump(), fresh.model_dump(), rel=1e-8, where=regenerate)


def test_shipped_mlp_equals_fresh_training(trained, curves):
    # the fit ends at its loss minimum: another BLAS or CPU moves it by ~3e-5 deg (docs/clme.md)
    fresh, shipped = trained["mlp"], clme.load(MODELS / "clme_mlp.json")
    regenerate = f"regenerate: {clme_train.command('mlp')}"
    assert shipped.training.command == clme_train.command("mlp")
    assert len(shipped.hidden) == clme_train.MLP_HIDDEN
    for c in curves:
        for f, s in zip(clme_train.predict(fresh, c.inputs), clme_train.predict(shipped, c.inputs), strict=True):
            np.testing.assert_allclose(s, f, rtol=0, atol=1e-3, err_msg=regenerate)
    _assert_same(shipped.training.model_dump(), fresh.training.model_dump(), rel=1e-8, where=regenerate)
    _assert_same([shipped.input_lo, shipped.input_hi], [fresh.input_lo, fresh.input_hi], rel=1e-8, where=regenerate)


def test_mlp_training_refuses_a_fit_that_did_not_reach_its_minimum(curves, monkeypatch):
    monkeypatch.setattr(clme_train, "MLP_POLISH_MAXITER", 3)
    with pytest.raises(RuntimeError, match="did not reach its minimum"):
        clme_train.fit_mlp(curves)


def test_default_model_is_the_lowest_held_out_error_and_within_the_target():
    from controller.law.params import HumracParams

    shipped = {k: clme.load(MODELS / f"clme_{k}.json") for k in KINDS}
    best = min(shipped, key=lambda k: shipped[k].training.held_out_angle_rmse_deg)
    assert clme.load().features == best == HumracParams().clme_model
    assert shipped[best].training.held_out_angle_rmse_deg <= 5.0


def test_held_out_training_leaves_out_the_whole_speed_band(curves):
    by = {c.name: c for c in curves}
    names = {c.name for c in clme_train.held_out_train(curves, by["Winter"])}
    assert names == {"Schwartz-VerySlow", "Schwartz-Slow", "Schwartz-VeryFast"}
    assert "Winter" not in {c.name for c in clme_train.held_out_train(curves, by["Schwartz-Free"])}
    assert {c.name for c in clme_train.held_out_train(curves, by["Schwartz-Slow"])} == set(by) - {"Schwartz-Slow"}


def test_the_residual_thigh_carries_information(curves):
    """The sound leg alone, held out the same way, is worse than with the residual thigh (linear)."""
    alone = clme_train.held_out_rows(curves, "linear", clme_train.SOUND_LEG_ONLY)
    both = clme_train.held_out_rows(curves, "linear")
    assert _ratios(both)[0] < 0.8 * _ratios(alone)[0]
    m = clme_train.fit(curves, "linear", clme_train.SOUND_LEG_ONLY)
    assert m.angle_coef[4:] == (0.0, 0.0) and m.velocity_coef[4:] == (0.0, 0.0)


@pytest.mark.parametrize("kind", KINDS)
def test_estimate_matches_vectorised_predict(curves, kind):
    model = clme.load(MODELS / f"clme_{kind}.json")
    for c in curves:
        angle, vel = clme_train.predict(model, c.inputs)
        for i in range(0, len(c.sound), 7):
            a, v = clme.estimate(model, *(float(x) for x in c.inputs[i]))
            assert type(a) is float and type(v) is float
            assert a == pytest.approx(angle[i], rel=1e-12, abs=1e-9)
            assert v == pytest.approx(vel[i], rel=1e-12, abs=1e-9)


BAD = [math.nan, math.inf, -math.inf]


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("position", range(6))
@pytest.mark.parametrize("bad", BAD)
def test_non_finite_input_gives_nan(kind, position, bad):
    model = clme.load(MODELS / f"clme_{kind}.json")
    args = [100.0, 50.0, 80.0, -20.0, 95.0, 10.0]
    assert all(math.isfinite(x) for x in clme.estimate(model, *args))
    args[position] = bad
    a, v = clme.estimate(model, *args)
    assert math.isnan(a) and math.isnan(v)


@pytest.mark.parametrize("args", [(None, 1.0, 2.0, 3.0, 4.0, 5.0), ("90", 0.0, 90.0, 0.0, 90.0, 0.0),
                                  (1e308,) * 6])
@pytest.mark.parametrize("kind", KINDS)
def test_garbage_input_gives_nan_without_raising(args, kind):
    a, v = clme.estimate(clme.load(MODELS / f"clme_{kind}.json"), *args)
    assert math.isnan(a) and math.isnan(v)
    a, v = clme.estimate(None, 90.0, 0.0, 90.0, 0.0, 90.0, 0.0)
    assert math.isnan(a) and math.isnan(v)


def test_save_load_round_trip(tmp_path):
    model = clme.load()
    clme.save(model, tmp_path / "m.json")
    again = clme.load(tmp_path / "m.json")
    assert again == model
    args = (100.0, 50.0, 80.0, -20.0, 95.0, 10.0)
    assert clme.estimate(again, *args) == clme.estimate(model, *args)


def test_invalid_model_is_refused(tmp_path):
    bad = {"angle_coef": [1, 2, 3], "angle_offset_deg": 0, "velocity_coef": [0] * 6, "velocity_offset_deg_s": 0}
    with pytest.raises(ParameterError, match="angle_coef has 3 coefficients"):
        parse(clme.ClmeModel, bad)
    with pytest.raises(ParameterError, match=r"needs 1\.\.8 hidden units"):
        parse(clme.ClmeModel, {**bad, "features": "mlp", "angle_coef": []})
    unit = {"weights": [0] * 6, "bias": 0}
    with pytest.raises(ParameterError, match="for features='mlp' only"):
        parse(clme.ClmeModel, {**bad, "angle_coef": [1] * 6, "hidden": [unit]})
    with pytest.raises(ParameterError, match="input_lo and input_hi"):
        parse(clme.ClmeModel, {**bad, "angle_coef": [1] * 6, "input_lo": [0] * 6})
    with pytest.raises(ParameterError, match="below its input_hi"):
        parse(clme.ClmeModel, {**bad, "angle_coef": [1] * 6, "input_lo": [0] * 6, "input_hi": [1] * 5 + [0]})
    (tmp_path / "bad.json").write_text('{"angle_coef": [1, 2, 3, 4, 5, 6], "angle_offset_deg": NaN}')
    with pytest.raises(ParameterError):
        clme.load(tmp_path / "bad.json")


@pytest.mark.parametrize("kind", KINDS)
def test_training_range_holds_the_training_inputs_and_nothing_far_beyond(curves, kind):
    from controller.law.safety import clme_inputs_in_range

    model = clme.load(MODELS / f"clme_{kind}.json")
    r = model.range_flat
    for c in curves:
        assert all(clme_inputs_in_range(r, *(float(v) for v in row)) for row in c.inputs)
    row = [float(v) for v in curves[0].inputs[0]]
    for i in range(6):
        span = model.input_hi[i] - model.input_lo[i]
        for x in (model.input_hi[i] + 0.01 * span, model.input_lo[i] - 0.01 * span, math.nan):
            bad = list(row)
            bad[i] = x
            assert not clme_inputs_in_range(r, *bad)
    assert clme.ClmeModel(angle_coef=(0.0,) * 6, angle_offset_deg=0, velocity_coef=(0.0,) * 6,
                          velocity_offset_deg_s=0).range_flat[0] == -math.inf


def test_evaluate_command_reports_every_estimator_per_speed_band():
    import json
    import subprocess
    import sys

    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-m", "server.cli", "clme", "evaluate", "--json"], env=env, cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert set(doc) >= {"default", "estimators", "protocol"}
    assert set(doc["estimators"]) >= {"linear", "quadratic", "mlp", "linear_sound_leg_only", "constant"}
    bands = {"VerySlow", "Slow", "Free", "Fast", "VeryFast", "Winter"}
    for e in doc["estimators"].values():
        assert set(e["per_speed"]) == bands
        assert e["angle_rmse_deg"] == pytest.approx(np.mean([b["angle_rmse_deg"] for b in e["per_speed"].values()]),
                                                    abs=1e-3)
    d = doc["estimators"][doc["default"]]
    assert doc["default"] == doc["lowest_held_out"] == clme.load().features
    assert d["angle_rmse_deg"] <= 5.0
    assert d["angle_rmse_deg"] < 0.3 * doc["estimators"]["constant"]["angle_rmse_deg"]
    # the same numbers as the shipped model's training block (the same protocol, the same data)
    assert d["angle_rmse_deg"] == pytest.approx(clme.load().training.held_out_angle_rmse_deg, abs=2e-3)


def test_paper_clme_uses_the_sound_leg_only_and_matches_its_shipped_file(data_dir, curves):
    """The paper's CLME (``clme_model="mlp_paper"``): the residual thigh weighs nothing, and the
    shipped file is what its command trains, within tolerances a different BLAS cannot break."""
    inputs = clme_train.SOUND_LEG_ONLY
    fresh, shipped = clme_train.train(data_dir, "mlp", inputs), clme.load(MODELS / "clme_mlp_paper.json")
    assert shipped.training.command == clme_train.command("mlp", inputs) == fresh.training.command
    assert all(u.weights[4] == u.weights[5] == 0.0 for u in shipped.hidden)
    for c in curves:
        moved = c.inputs.copy()
        moved[:, 4:] += 25.0                      # another residual thigh: the same estimate
        np.testing.assert_array_equal(clme_train.predict(shipped, moved)[0], clme_train.predict(shipped, c.inputs)[0])
        np.testing.assert_allclose(clme_train.predict(shipped, c.inputs)[0], clme_train.predict(fresh, c.inputs)[0],
                                   atol=0.2, err_msg=f"regenerate: {fresh.training.command}")
    assert shipped.training.held_out_angle_rmse_deg == pytest.approx(fresh.training.held_out_angle_rmse_deg, abs=0.05)
    # worse than the default's six inputs, far better than a constant
    default = clme.load(MODELS / "clme_mlp.json").training.held_out_angle_rmse_deg
    assert default < shipped.training.held_out_angle_rmse_deg < 6.0
