"""Offline training of the CLME estimator (`controller.law.clme`) on real gait data.

Reproducible: ``python -m controller.models.clme_train --out controller/models/clme_linear.json``
regenerates the shipped model (coefficients rounded to 10 significant digits; the "mlp" fit
ends at its loss minimum, so another BLAS or CPU moves it by about 1e-5 deg: docs/clme.md).

Data (the package copy in ``controller/sim/data``, or ``--data DIR``):

- Winter (2009) Table A.3: one adult stride (frames 28-96, heel contact to heel contact),
  absolute thigh and shank angles and velocities. The prosthetic knee at frame f is
  theta_thigh - theta_shank of that frame; the sound leg is the same leg half a stride
  (34.5 frames) away, taken from the neighbouring half stride in the table (4-point
  interpolation to the half frame), assuming symmetric gait.
- Schwartz et al. (2008): mean curves at five speed bands, every 2 % of the cycle. Thigh
  inclination = hip flexion - pelvic anterior tilt, shank = thigh - knee flexion (sagittal,
  approximate); velocities by spectral differentiation over the stride time from the
  dimensionless cadence, scaled to an adult leg length (``SCHWARTZ_LEG_LENGTH_M``). The sound
  leg at phase p + 50 % is paired with the prosthetic knee at phase p.

The residual (prosthetic-side) thigh is the same leg's thigh at the prosthetic knee's own
phase. Each stride is one *curve*; curves are weighted equally in the fit. The held-out error
leaves out whole strides and whole speed bands (`SPEED_BANDS`): a test curve is estimated by a
model trained only on the curves of other speed bands; Winter-only training tested on each
Schwartz band is reported beside it.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import itertools
import json
import sys
import time
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from ..law.clme import (
    N_FEATURES,
    N_INPUTS,
    ClmeModel,
    DataSource,
    ErrorRow,
    Features,
    HiddenUnit,
    Training,
    dumps,
    save,
)
from ..sim.gait import WINTER_A3_FILE, winter_a3
from ..units import DEG_PER_RAD, G_M_S2

#: Leg length that turns Schwartz's dimensionless cadence into a stride time (adult), m.
SCHWARTZ_LEG_LENGTH_M = 0.9
#: Schwartz speed bands, slowest first.
SCHWARTZ_BANDS = ("VerySlow", "Slow", "Free", "Fast", "VeryFast")

WINTER_FILE = WINTER_A3_FILE
SCHWARTZ_FILE = "schwartz2008_normative_gait_by_speed.csv"
SCHWARTZ_EVENTS_FILE = "schwartz2008_speed_groups_and_events.csv"
#: Winter stride: right heel contact at frame 28 and 97, toe-off at frame 70.
WINTER_HC_FRAMES = (28, 97)
WINTER_TO_FRAME = 70
#: Speed bands of each curve. Winter's subject walked at 1.43 m/s, a dimensionless speed
#: v / sqrt(g L) of 0.48 (L = 0.9 m) to 0.51 (his own leg, about 0.8 m): on the boundary
#: between Schwartz's Free (0.43) and Fast (0.56) bands (midpoint 0.49), so it belongs to both.
SPEED_BANDS = {**{f"Schwartz-{b}": (b,) for b in SCHWARTZ_BANDS}, "Winter": ("Free", "Fast")}
#: The name of the held-out split.
HELD_OUT_SPLIT = "leave-speed-band-out"
#: Margin added on each side of the training range of every input, as a fraction of its span.
INPUT_RANGE_MARGIN = 0.1
#: Significant digits kept in the shipped coefficients.
COEF_DIGITS = 10
#: The "mlp" recipe: hidden tanh units, full-batch Adam steps, step size, L2 weight decay on
#: the weights (standardised units), random seed of the initial weights. Fixed before looking
#: at held-out errors; docs/clme.md gives the spread over seeds.
MLP_HIDDEN = 6
MLP_STEPS = 4000
MLP_LEARNING_RATE = 0.01
MLP_WEIGHT_DECAY = 1e-3
MLP_SEED = 0
#: L-BFGS after Adam: stop at this largest gradient component (standardised loss), at most this
#: many iterations; a result whose gradient is still above the second bound is refused.
MLP_POLISH_GTOL = 1e-10
MLP_POLISH_MAXITER = 20_000
MLP_POLISH_GTOL_ACCEPT = 1e-7


@dataclass(frozen=True)
class Curve:
    """One stride of training pairs, uniform in gait phase of the prosthetic leg.

    Attributes
    ----------
    name : str
    sound : ndarray, shape (n, 4)
        Sound-leg (theta_t deg, omega_t deg/s, theta_s deg, omega_s deg/s), Winter convention.
    residual : ndarray, shape (n, 2)
        Residual (prosthetic-side) thigh (theta deg, omega deg/s) at the same instant.
    knee_deg, knee_vel_deg_s : ndarray, shape (n,)
        Prosthetic knee angle (flexion +) and velocity at the same instant.
    stance : ndarray of bool, shape (n,)
        Prosthetic leg in stance (heel contact to foot-off).
    """

    name: str
    sound: np.ndarray
    residual: np.ndarray
    knee_deg: np.ndarray
    knee_vel_deg_s: np.ndarray
    stance: np.ndarray

    @property
    def inputs(self) -> np.ndarray:
        """The six inputs of `controller.law.clme.estimate`, shape (n, 6)."""
        return np.column_stack([self.sound, self.residual])


def default_data_dir() -> Path:
    """The package's copy of the gait data (``controller/sim/data``)."""
    return Path(str(resources.files("controller").joinpath("sim").joinpath("data")))


def _rows(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: pass --data DIR with the gait CSVs "
                                "(the package ships them in controller/sim/data)")
    with path.open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _half_frame(a: np.ndarray, j: int) -> np.ndarray:
    # value at index j + 0.5 by the cubic through j-1 .. j+2
    return (-a[j - 1] + 9 * a[j] + 9 * a[j + 1] - a[j + 2]) / 16


def load_winter(data_dir: Path) -> Curve:
    """The Winter (2009) A.3 stride as a :class:`Curve` (69 samples, 69.9 Hz)."""
    a3 = winter_a3(data_dir)
    seg = np.column_stack([a3["thigh_theta_deg"], a3["thigh_omega_rad_s"] * DEG_PER_RAD,
                           a3["leg_theta_deg"], a3["leg_omega_rad_s"] * DEG_PER_RAD])
    n_frames = len(seg)
    hc0, hc1 = WINTER_HC_FRAMES
    half = (hc1 - hc0) / 2  # 34.5 frames
    idx = np.arange(hc0 - 1, hc1 - 1)  # 0-based rows of the stride
    sound = []
    for i in idx:
        j = int(i + half - 0.5)  # sound leg half a stride later ...
        if j + 2 >= n_frames:
            j = int(i - half - 0.5)  # ... or, past the table's end, half a stride earlier
        sound.append(_half_frame(seg, j))
    frames = idx + 1
    return Curve(name="Winter", sound=np.array(sound), residual=seg[idx, 0:2], knee_deg=seg[idx, 0] - seg[idx, 2],
                 knee_vel_deg_s=seg[idx, 1] - seg[idx, 3], stance=frames < WINTER_TO_FRAME)


def _spectral_derivative(y: np.ndarray, period_s: float) -> np.ndarray:
    n = len(y)
    k = np.fft.rfftfreq(n, 1 / n)
    spec = np.fft.rfft(y) * (2j * np.pi * k)
    if n % 2 == 0:
        spec[-1] = 0  # the Nyquist term has no defined derivative
    return np.fft.irfft(spec, n) / period_s


def load_schwartz(data_dir: Path, leg_length_m: float = SCHWARTZ_LEG_LENGTH_M) -> list[Curve]:
    """The five Schwartz (2008) speed bands as :class:`Curve` objects (50 samples each)."""
    rows = _rows(data_dir / SCHWARTZ_FILE)
    events = _rows(data_dir / SCHWARTZ_EVENTS_FILE)

    def event(parameter: str, band: str) -> float:
        return next(float(r["mean"]) for r in events if r["parameter"].startswith(parameter)
                    and r["speed_group"] == band)

    def mean_curve(quantity: str, band: str) -> np.ndarray:
        pts = sorted((float(r["pct_gait_cycle"]), float(r["mean"])) for r in rows
                     if r["table"] == "joint_rotations" and r["quantity"] == quantity and r["speed_group"] == band)
        pct = np.array([p for p, _ in pts])
        if len(pct) != 51 or not np.allclose(pct, np.arange(0, 101, 2)):
            raise ValueError(f"{SCHWARTZ_FILE}: {quantity}/{band} is not sampled at 0, 2, ..., 100 %")
        return np.array([m for _, m in pts])[:50]  # 100 % repeats 0 %

    curves = []
    for band in SCHWARTZ_BANDS:
        stride_s = 2 / (event("Dimensionless Cadence", band) * np.sqrt(G_M_S2 / leg_length_m))
        knee = mean_curve("Knee Flex/Extension", band)
        thigh = 90 + mean_curve("Hip Flex/Extension", band) - mean_curve("Pelvic Ant/Posterior Tilt", band)
        shank = thigh - knee
        ipsi = np.stack([thigh, _spectral_derivative(thigh, stride_s), shank, _spectral_derivative(shank, stride_s)], 1)
        pct = np.arange(50) * 2.0
        curves.append(Curve(name=f"Schwartz-{band}", sound=np.roll(ipsi, -25, axis=0), residual=ipsi[:, 0:2],
                            knee_deg=knee,
                            knee_vel_deg_s=_spectral_derivative(knee, stride_s),
                            stance=pct < 100 * event("Ipsilateral Foot Off", band)))
    return curves


def load_curves(data_dir: Path | None = None) -> list[Curve]:
    """All training curves: the five Schwartz bands, then Winter."""
    data_dir = default_data_dir() if data_dir is None else Path(data_dir)
    return [*load_schwartz(data_dir), load_winter(data_dir)]


def features(inputs: np.ndarray, kind: Features) -> np.ndarray:
    """Feature matrix of `controller.law.clme` (no constant column), shape (n, N_FEATURES[kind]).

    ``inputs``: shape (n, 6), the raw inputs of `controller.law.clme.estimate`.
    """
    u = np.array(inputs, dtype=float)
    u[:, 0::2] -= 90
    if kind == "linear":
        return u
    quad = [u[:, i] * u[:, j] for i, j in itertools.combinations_with_replacement(range(N_INPUTS), 2)]
    return np.column_stack([u, *quad])


def _feature_mask(kind: Features, inputs: tuple[int, ...]) -> np.ndarray:
    # features built only from the given inputs
    if kind == "linear":
        return np.isin(np.arange(N_INPUTS), inputs)
    pairs = itertools.combinations_with_replacement(range(N_INPUTS), 2)
    return np.concatenate([np.isin(np.arange(N_INPUTS), inputs), [i in inputs and j in inputs for i, j in pairs]])


def _hidden(model: ClmeModel, u: np.ndarray) -> np.ndarray:
    w = np.array([h.weights for h in model.hidden])
    b = np.array([h.bias for h in model.hidden])
    return np.tanh(u @ w.T + b)


def predict(model: ClmeModel, inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised :func:`controller.law.clme.estimate` (offline) on inputs of shape (n, 6), deg and deg/s."""
    mlp = model.features == "mlp"
    f = _hidden(model, features(inputs, "linear")) if mlp else features(inputs, model.features)
    return (f @ np.array(model.angle_coef) + model.angle_offset_deg,
            f @ np.array(model.velocity_coef) + model.velocity_offset_deg_s)


def _round(x: float) -> float:
    return float(f"{x:.{COEF_DIGITS}g}")


def _stack(curves: list[Curve]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    u = np.vstack([features(c.inputs, "linear") for c in curves])
    y = np.vstack([np.column_stack([c.knee_deg, c.knee_vel_deg_s]) for c in curves])
    w = np.concatenate([np.full(len(c.knee_deg), 1 / len(c.knee_deg)) for c in curves])
    return u, y, w / w.sum()


def _mlp_loss(v: np.ndarray, x: np.ndarray, t: np.ndarray, w: np.ndarray, hidden: int) -> tuple[float, np.ndarray]:
    """Curve-weighted squared error plus L2 weight decay, and its gradient, at the flat parameters ``v``."""
    w1, c1, w2, c2 = _mlp_unflat(v, hidden, x.shape[1])
    h = np.tanh(x @ w1 + c1)
    r = h @ w2 + c2 - t
    loss = float(np.sum(w[:, None] * r * r)) + 0.5 * MLP_WEIGHT_DECAY * float(np.sum(w1 * w1) + np.sum(w2 * w2))
    e = 2 * r * w[:, None]
    dh = (e @ w2.T) * (1 - h * h)
    grad = (x.T @ dh + MLP_WEIGHT_DECAY * w1, dh.sum(0), h.T @ e + MLP_WEIGHT_DECAY * w2, e.sum(0))
    return loss, np.concatenate([g.ravel() for g in grad])


def _mlp_unflat(v: np.ndarray, hidden: int,
                n_in: int = N_INPUTS) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    n1 = n_in * hidden
    return (v[:n1].reshape(n_in, hidden), v[n1:n1 + hidden], v[n1 + hidden:n1 + 3 * hidden].reshape(hidden, 2),
            v[n1 + 3 * hidden:])


def fit_mlp(curves: list[Curve], hidden: int = MLP_HIDDEN, steps: int = MLP_STEPS, seed: int = MLP_SEED,
            inputs: tuple[int, ...] = tuple(range(N_INPUTS))) -> ClmeModel:
    """Train the one-hidden-layer tanh network: full-batch Adam from a seeded start, then to the minimum.

    Inputs and both targets are standardised (weighted mean and SD over the training curves),
    the loss is the curve-weighted mean squared error of angle and velocity together plus L2
    weight decay; the standardisation is then folded into the weights.

    Adam with a constant step does not settle: it wanders at the bottom of its basin, and the
    last bits of the linear-algebra library (BLAS kernel, SIMD) move its end point by up to a
    degree. So Adam only picks the basin, and L-BFGS then descends to the basin's minimum
    (`MLP_POLISH_GTOL`), a point that the arithmetic's last bits move by about 1e-5 deg
    (docs/clme.md, "Reproducible on any machine"). ``inputs``: indices of the inputs the network
    sees (the weights of the others are 0), e.g. `SOUND_LEG_ONLY` for the paper's CLME.
    """
    from scipy.optimize import minimize

    u, y, w = _stack(curves)
    u = u[:, list(inputs)]
    mu_u, sd_u = w @ u, np.sqrt(w @ (u - w @ u) ** 2)
    mu_y, sd_y = w @ y, np.sqrt(w @ (y - w @ y) ** 2)
    x, t = (u - mu_u) / sd_u, (y - mu_y) / sd_y
    rng = np.random.default_rng(seed)
    params = [rng.normal(0, 0.5, (len(inputs), hidden)), np.zeros(hidden),
              rng.normal(0, 1 / np.sqrt(hidden), (hidden, 2)), np.zeros(2)]
    m1 = [np.zeros_like(p) for p in params]
    m2 = [np.zeros_like(p) for p in params]
    b1, b2, lr, wd = 0.9, 0.999, MLP_LEARNING_RATE, MLP_WEIGHT_DECAY
    for k in range(1, steps + 1):
        h = np.tanh(x @ params[0] + params[1])
        e = 2 * (h @ params[2] + params[3] - t) * w[:, None]
        dh = (e @ params[2].T) * (1 - h * h)
        grads = [x.T @ dh + wd * params[0], dh.sum(0), h.T @ e + wd * params[2], e.sum(0)]
        for p, g, a1, a2 in zip(params, grads, m1, m2, strict=True):
            a1 *= b1
            a1 += (1 - b1) * g
            a2 *= b2
            a2 += (1 - b2) * g * g
            p -= lr * (a1 / (1 - b1**k)) / (np.sqrt(a2 / (1 - b2**k)) + 1e-8)
    res = minimize(_mlp_loss, np.concatenate([p.ravel() for p in params]), args=(x, t, w, hidden), jac=True,
                   method="L-BFGS-B", options={"maxiter": MLP_POLISH_MAXITER, "gtol": MLP_POLISH_GTOL, "ftol": 0.0,
                                               "maxcor": 30})
    gmax = float(np.max(np.abs(_mlp_loss(res.x, x, t, w, hidden)[1])))
    if gmax > MLP_POLISH_GTOL_ACCEPT:
        raise RuntimeError(f"the CLME network did not reach its minimum (largest gradient {gmax:.2g} > "
                           f"{MLP_POLISH_GTOL_ACCEPT:g}; {res.message}): the recipe or the data changed")
    w_in, c1, w2, c2 = _mlp_unflat(res.x, hidden, len(inputs))
    w_in = w_in / sd_u[:, None]  # per raw feature unit
    c1 = c1 - mu_u @ w_in
    w1 = np.zeros((N_INPUTS, hidden))  # (6, hidden): the inputs not used weigh 0
    w1[list(inputs)] = w_in
    w2 = w2 * sd_y  # (hidden, 2)
    c2 = c2 * sd_y + mu_y
    units = tuple(HiddenUnit(weights=tuple(_round(x) for x in w1[:, j]), bias=_round(c1[j])) for j in range(hidden))
    return ClmeModel(features="mlp", hidden=units,
                     angle_coef=tuple(_round(x) for x in w2[:, 0]), angle_offset_deg=_round(c2[0]),
                     velocity_coef=tuple(_round(x) for x in w2[:, 1]), velocity_offset_deg_s=_round(c2[1]))


def fit(curves: list[Curve], kind: Features = "linear", inputs: tuple[int, ...] = tuple(range(N_INPUTS))) -> ClmeModel:
    """Fit the angle and the velocity maps, each curve weighted equally.

    "linear" and "quadratic": least squares; "mlp": :func:`fit_mlp` with the fixed recipe.
    ``inputs``: indices of the inputs used (the coefficients or weights of the others are 0),
    e.g. ``(0, 1, 2, 3)`` for the sound leg alone.
    """
    if kind == "mlp":
        return fit_mlp(curves, inputs=inputs)
    keep = _feature_mask(kind, inputs)
    a = np.vstack([np.column_stack([features(c.inputs, kind)[:, keep], np.ones(len(c.knee_deg))]) for c in curves])
    y = np.vstack([np.column_stack([c.knee_deg, c.knee_vel_deg_s]) for c in curves])
    w = np.sqrt(np.concatenate([np.full(len(c.knee_deg), 1 / len(c.knee_deg)) for c in curves]))
    scale = np.abs(a).max(axis=0)  # column scaling for conditioning
    part = np.linalg.lstsq(a * w[:, None] / scale, y * w[:, None], rcond=None)[0] / scale[:, None]
    n = N_FEATURES[kind]
    coef = np.zeros((n + 1, 2))
    coef[np.append(keep, True)] = part
    return ClmeModel(features=kind,
                     angle_coef=tuple(_round(x) for x in coef[:n, 0]), angle_offset_deg=_round(coef[n, 0]),
                     velocity_coef=tuple(_round(x) for x in coef[:n, 1]), velocity_offset_deg_s=_round(coef[n, 1]))


def _rms(x: np.ndarray) -> float:
    return round(float(np.sqrt(np.mean(np.square(x)))), 3)


def error_row(model: ClmeModel, train: list[Curve], test: Curve, split: str) -> ErrorRow:
    """Errors of ``model`` (fitted on ``train``) on the curve ``test``."""
    angle, vel = predict(model, test.inputs)
    e_a = angle - test.knee_deg
    mean_w = [1 / len(c.knee_deg) / len(train) for c in train]
    mean_a = sum(float(np.sum(c.knee_deg)) * m for c, m in zip(train, mean_w, strict=True))
    mean_v = sum(float(np.sum(c.knee_vel_deg_s)) * m for c, m in zip(train, mean_w, strict=True))
    return ErrorRow(split=split, train=tuple(c.name for c in train), test=test.name,
                    angle_rmse_deg=_rms(e_a), angle_stance_rmse_deg=_rms(e_a[test.stance]),
                    angle_swing_rmse_deg=_rms(e_a[~test.stance]), velocity_rmse_deg_s=_rms(vel - test.knee_vel_deg_s),
                    baseline_angle_rmse_deg=_rms(test.knee_deg - mean_a),
                    baseline_velocity_rmse_deg_s=_rms(test.knee_vel_deg_s - mean_v))


def held_out_train(curves: list[Curve], test: Curve) -> list[Curve]:
    """The training curves for ``test``: every curve of another speed band (`SPEED_BANDS`)."""
    bands = set(SPEED_BANDS[test.name])
    return [c for c in curves if c is not test and not bands & set(SPEED_BANDS[c.name])]


def held_out_rows(curves: list[Curve], kind: Features = "linear",
                  inputs: tuple[int, ...] = tuple(range(N_INPUTS))) -> list[ErrorRow]:
    """Leave-speed-band-out rows (`held_out_train`), then Winter-only training tested on each Schwartz band."""
    rows = []
    for test in curves:
        train = held_out_train(curves, test)
        rows.append(error_row(fit(train, kind, inputs), train, test, HELD_OUT_SPLIT))
    winter = [c for c in curves if c.name == "Winter"]
    model = fit(winter, kind, inputs)
    rows += [error_row(model, winter, c, "winter-only") for c in curves if c.name != "Winter"]
    return rows


def input_range(curves: list[Curve], margin: float = INPUT_RANGE_MARGIN) -> tuple[tuple, tuple]:
    """Training range of the six raw inputs, widened by ``margin`` x span on each side."""
    x = np.vstack([c.inputs for c in curves])
    lo, hi = x.min(axis=0), x.max(axis=0)
    pad = margin * (hi - lo)
    return tuple(_round(v) for v in lo - pad), tuple(_round(v) for v in hi + pad)


def _sources(data_dir: Path) -> tuple[DataSource, ...]:
    return (
        DataSource(name="Schwartz, Rozumalski & Trost 2008, J Biomech 41:1639 (normative mean curves)",
                   file=SCHWARTZ_FILE, sha256=_sha256(data_dir / SCHWARTZ_FILE),
                   curves=tuple(f"Schwartz-{b}" for b in SCHWARTZ_BANDS)),
        DataSource(name="Schwartz et al. 2008 (dimensionless cadence and foot-off per band)",
                   file=SCHWARTZ_EVENTS_FILE, sha256=_sha256(data_dir / SCHWARTZ_EVENTS_FILE),
                   curves=tuple(f"Schwartz-{b}" for b in SCHWARTZ_BANDS)),
        DataSource(name="Winter 2009, Biomechanics and Motor Control of Human Movement, Table A.3",
                   file=WINTER_FILE, sha256=_sha256(data_dir / WINTER_FILE), curves=("Winter",)),
    )


def command(kind: Features, inputs: tuple[int, ...] = tuple(range(N_INPUTS))) -> str:
    """The command line that regenerates the shipped model of feature set ``kind`` on ``inputs``."""
    extra = "" if kind == "linear" else f" --features {kind}"
    if tuple(inputs) == SOUND_LEG_ONLY:
        return (f"python -m controller.models.clme_train{extra} --inputs sound_leg "
                f"--out controller/models/clme_{SOUND_LEG_MODELS[kind]}.json")
    return f"python -m controller.models.clme_train{extra} --out controller/models/clme_{kind}.json"


#: Shipped sound-leg-only estimators by feature set: the paper's CLME (Pagel et al. 2017, a neural
#: network from the sound leg alone; ``HumracParams.clme_model="mlp_paper"``, ``--clme paper``).
SOUND_LEG_MODELS = {"mlp": "mlp_paper"}


def train(data_dir: Path | None = None, kind: Features = "linear",
          inputs: tuple[int, ...] = tuple(range(N_INPUTS))) -> ClmeModel:
    """Fit on all curves and attach the training block (sources, preprocessing, held-out error).

    Parameters
    ----------
    data_dir : Path, optional
        Directory with the gait CSVs; default :func:`default_data_dir`.
    kind : {"linear", "quadratic", "mlp"}
        Feature set.
    inputs : tuple of int
        Indices of the inputs used (default all six; `SOUND_LEG_ONLY`: the paper's CLME).
    """
    data_dir = default_data_dir() if data_dir is None else Path(data_dir)
    curves = load_curves(data_dir)
    model = fit(curves, kind, inputs)
    held = held_out_rows(curves, kind, inputs)
    loco = [r for r in held if r.split == HELD_OUT_SPLIT]
    lo, hi = input_range(curves)
    if kind == "mlp":
        source = ("the sound leg's thigh and shank (angles and velocities; the residual thigh weighs 0)"
                  if tuple(inputs) == SOUND_LEG_ONLY else
                  "the sound leg's thigh and shank and the residual thigh (angles and velocities)")
        method = (f"CLME with a neural network (as in Pagel et al. 2017): {MLP_HIDDEN} tanh units, linear read-out "
                  f"of knee angle and velocity from {source}; "
                  f"full-batch Adam, {MLP_STEPS} steps, step {MLP_LEARNING_RATE}, weight decay {MLP_WEIGHT_DECAY}, "
                  f"seed {MLP_SEED}, then L-BFGS to the minimum; standardised inputs and targets; each curve weighted "
                  "equally")
    else:
        method = (f"CLME after Vallery et al. 2011: {kind} least squares from the sound leg's thigh and shank "
                  "and the residual thigh (angles and velocities) to the prosthetic knee angle; a separate "
                  "least-squares fit for the knee velocity; each curve weighted equally")
    training = Training(
        method=method,
        command=command(kind, inputs),
        sources=_sources(data_dir),
        preprocessing={
            "angles": "Winter convention, CCW from +x, vertical = 90 deg; features are deviations from vertical",
            "pairing": "sound leg at phase p + 50 % and the residual (same-side) thigh at phase p with the "
                       "prosthetic knee at phase p (symmetric gait)",
            "held_out": "leave-speed-band-out: each curve estimated by a model trained on the curves of other "
                        "speed bands only; Winter (1.43 m/s, dimensionless 0.48-0.51) counts as Free and Fast",
            "input_range_margin": INPUT_RANGE_MARGIN,
            "winter_stride": "frames 28-96 (heel contact to heel contact); sound leg from the neighbouring half "
                             "stride (34.5 frames), cubic interpolation to the half frame; knee = thigh - shank",
            "winter_velocity": "tabulated omega of A.3 (rad/s to deg/s)",
            "schwartz_segments": "thigh = 90 + hip flexion - pelvic anterior tilt; shank = thigh - knee flexion",
            "schwartz_velocity": "spectral derivative over the stride time 2 / (cadence* sqrt(g/L))",
            "schwartz_leg_length_m": SCHWARTZ_LEG_LENGTH_M,
            "stance": "heel contact to foot-off of the prosthetic leg (Winter frame 70, Schwartz foot-off per band)",
            "weights": "each curve (stride) weighted equally",
            "coefficient_digits": float(COEF_DIGITS),
        },
        held_out=tuple(held),
        in_sample=tuple(error_row(model, curves, c, "in-sample") for c in curves),
        held_out_angle_rmse_deg=round(float(np.mean([r.angle_rmse_deg for r in loco])), 3),
        held_out_velocity_rmse_deg_s=round(float(np.mean([r.velocity_rmse_deg_s for r in loco])), 3),
    )
    # validated, not model_copy
    return ClmeModel.model_validate({**model.model_dump(), "input_lo": lo, "input_hi": hi, "training": training})


def table(model: ClmeModel) -> str:
    """Markdown table of the held-out and in-sample errors of a trained model."""
    t = model.training
    if t is None:
        return "(no training block)"
    lines = ["| split | test curve | angle RMSE deg | stance | swing | constant-estimate RMSE deg "
             "| velocity RMSE deg/s | constant-estimate deg/s |", "|---|---|---|---|---|---|---|---|"]
    for r in (*t.held_out, *t.in_sample):
        lines.append(f"| {r.split} | {r.test} | {r.angle_rmse_deg:.1f} | {r.angle_stance_rmse_deg:.1f} "
                     f"| {r.angle_swing_rmse_deg:.1f} | {r.baseline_angle_rmse_deg:.1f} "
                     f"| {r.velocity_rmse_deg_s:.0f} | {r.baseline_velocity_rmse_deg_s:.0f} |")
    lines.append(f"\nMean leave-speed-band-out RMSE: angle {t.held_out_angle_rmse_deg:.2f} deg, "
                 f"velocity {t.held_out_velocity_rmse_deg_s:.1f} deg/s.")
    return "\n".join(lines)


#: Estimators `evaluate` reports: the shipped feature sets, then two baselines.
SOUND_LEG_ONLY = (0, 1, 2, 3)
PROTOCOL = ("held out by whole strides and whole speed bands: each of the six curves (Schwartz 2008 at five speed "
            "bands, Winter 2009 at 1.43 m/s) is estimated by a model trained only on the curves of the other speed "
            "bands (Winter counts as Free and Fast); RMSE over the stride, uniform in gait phase; overall = mean "
            "over the six curves")


def _estimate_cost_us(model: ClmeModel, x: np.ndarray, calls: int = 20_000) -> float:
    from ..law.clme import estimate
    args = [tuple(float(v) for v in row) for row in x]
    n = len(args)
    t0 = time.perf_counter_ns()
    for i in range(calls):
        estimate(model, *args[i % n])
    return round((time.perf_counter_ns() - t0) / calls / 1e3, 3)


def evaluate(data_dir: Path | None = None) -> dict:
    """Held-out error of every estimator by speed band (the ``kneetune clme evaluate`` document).

    Returns
    -------
    dict
        ``default`` (the estimator `controller.law.params.HumracParams` uses), ``lowest_held_out``
        (the shipped estimator with the lowest mean held-out angle RMSE), ``estimators``
        (per name: ``angle_rmse_deg``, ``velocity_rmse_deg_s``, ``per_speed`` by band,
        ``shipped``, ``inputs``, ``estimate_us``: one call of `controller.law.clme.estimate`, a
        noisy CPython timing), ``protocol``.
    """
    from ..law.params import HumracParams

    curves = load_curves(data_dir)
    x = np.vstack([c.inputs for c in curves])
    runs = {kind: (kind, tuple(range(N_INPUTS)), True) for kind in ("linear", "quadratic", "mlp")}
    runs["linear_sound_leg_only"] = ("linear", SOUND_LEG_ONLY, False)
    runs["mlp_paper"] = ("mlp", SOUND_LEG_ONLY, True)
    out: dict = {}
    for name, (kind, inputs, shipped) in runs.items():
        rows = [error_row(fit(held_out_train(curves, t), kind, inputs), held_out_train(curves, t), t, HELD_OUT_SPLIT)
                for t in curves]
        model = fit(curves, kind, inputs)
        out[name] = _summary(rows, shipped, inputs, _estimate_cost_us(model, x))
    const = []
    for t in curves:
        train = held_out_train(curves, t)
        zero = (0.0,) * N_INPUTS
        m = ClmeModel(angle_coef=zero, velocity_coef=zero,
                      angle_offset_deg=float(np.mean([c.knee_deg.mean() for c in train])),
                      velocity_offset_deg_s=float(np.mean([c.knee_vel_deg_s.mean() for c in train])))
        const.append(error_row(m, train, t, HELD_OUT_SPLIT))
    out["constant"] = _summary(const, False, (), None)
    shipped = [n for n, e in out.items() if e["shipped"]]
    return {"default": HumracParams().clme_model,
            "lowest_held_out": min(shipped, key=lambda n: out[n]["angle_rmse_deg"]),
            "estimators": out, "protocol": PROTOCOL}


def _summary(rows: list[ErrorRow], shipped: bool, inputs: tuple[int, ...], cost_us: float | None) -> dict:
    from ..law.clme import INPUT_NAMES

    per = {}
    for r in rows:
        band = r.test.removeprefix("Schwartz-")
        per[band] = {"angle_rmse_deg": r.angle_rmse_deg, "angle_stance_rmse_deg": r.angle_stance_rmse_deg,
                     "angle_swing_rmse_deg": r.angle_swing_rmse_deg, "velocity_rmse_deg_s": r.velocity_rmse_deg_s,
                     "speed_bands": list(SPEED_BANDS[r.test]), "trained_on": list(r.train)}
    return {"angle_rmse_deg": round(float(np.mean([r.angle_rmse_deg for r in rows])), 3),
            "velocity_rmse_deg_s": round(float(np.mean([r.velocity_rmse_deg_s for r in rows])), 3),
            "per_speed": per, "shipped": shipped, "inputs": [INPUT_NAMES[i] for i in inputs],
            "estimate_us": cost_us}


def evaluate_main(args) -> int:
    """Entry point of ``kneetune clme evaluate`` (args: json, data)."""
    try:
        doc = evaluate(args.data)
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        sys.stdout.write(json.dumps(doc, indent=2) + "\n")
        return 0
    bands = list(doc["estimators"]["mlp"]["per_speed"])
    print(f"CLME held-out knee angle RMSE, deg ({doc['protocol']})")
    print(f"{'estimator':24s} {'mean':>6s} " + " ".join(f"{b:>9s}" for b in bands) + f" {'vel deg/s':>9s}")
    for name, e in doc["estimators"].items():
        mark = " (default)" if name == doc["default"] else ""
        print(f"{name + mark:24s} {e['angle_rmse_deg']:6.2f} "
              + " ".join(f"{e['per_speed'][b]['angle_rmse_deg']:9.2f}" for b in bands)
              + f" {e['velocity_rmse_deg_s']:9.1f}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Command line: train, write the model, print the error table."""
    ap = argparse.ArgumentParser(prog="python -m controller.models.clme_train", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, help="model file to write (default: print the JSON)")
    ap.add_argument("--data", type=Path, default=None, help="directory with the gait CSVs (default: package copy)")
    ap.add_argument("--features", choices=[*N_FEATURES, "mlp"], default="linear", help="feature set")
    ap.add_argument("--inputs", choices=["all", "sound_leg"], default="all",
                    help="all six inputs, or the sound leg's four only (the paper's CLME with --features mlp)")
    args = ap.parse_args(argv)
    try:
        model = train(args.data, args.features,
                      SOUND_LEG_ONLY if args.inputs == "sound_leg" else tuple(range(N_INPUTS)))
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.out is None:
        sys.stdout.write(dumps(model))
    else:
        save(model, args.out)
        print(f"wrote {args.out}")
    print(table(model), file=sys.stderr if args.out is None else sys.stdout)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
