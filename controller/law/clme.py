"""Complementary Limb Motion Estimation (CLME): the prosthetic knee reference from residual body motion.

After Vallery et al. (Biomed. Tech. 56(1), 2011): human gait couples the segments of both
legs, so the prosthetic knee *now* is estimated from the motion the user still has *now*:
the sound leg (half a stride ahead) and the residual thigh of the prosthetic side (the
"residual body motion" x_res of Fig. 1), by a map fitted offline to real gait data
(`controller.models.clme_train`).

Inputs are absolute segment angles in the Winter (2009) convention of `controller.law.frames`
(counter-clockwise from the +x walking direction, vertical = 90 deg) and their angular
velocities; the sound knee angle (thigh - shank) is a linear combination of them, so a linear
map contains it. Features are the deviations from vertical::

    u = (theta_t - 90, omega_t, theta_s - 90, omega_s,      sound thigh and shank
         theta_r - 90, omega_r)                            residual (prosthetic-side) thigh

in deg and deg/s.

- ``features="linear"`` (Vallery 2011): knee_ref = a . u + a0, and a separate least-squares
  fit knee_ref_vel = b . u + b0 (the state derivative would need accelerations, which the
  tick does not have).
- ``features="quadratic"``: the same, on u plus its 21 products u_i u_j (i <= j), a linear
  estimator on a lifted state.
- ``features="mlp"`` (the default, lowest held-out error; ``docs/clme.md``): a small neural
  network as in Pagel et al. 2017, one tanh hidden layer h_j = tanh(w_j . u + c_j)
  (``hidden``), read out linearly for angle and velocity as above.

A trained model also records the range of its training inputs (``input_lo``, ``input_hi``,
widened by a margin); `controller.law.safety.clme_inputs_in_range` checks a tick's inputs against
it, and HuMRAC does not use an estimate from outside it.

:func:`estimate` runs inside the 1 kHz tick: plain floats, no numpy, no allocation beyond
floats and the result tuple, never raises, NaN out for any non-finite input.
"""

from __future__ import annotations

import json
import math
from functools import cached_property
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

NAN = math.nan
_tanh = math.tanh

Features = Literal["linear", "quadratic", "mlp"]

#: Number of inputs (sound thigh, sound shank, residual thigh: angle and velocity each).
N_INPUTS = 6
#: Number of features (without the constant) per fixed feature set; for "mlp", len(hidden).
N_FEATURES = {"linear": N_INPUTS, "quadratic": N_INPUTS + N_INPUTS * (N_INPUTS + 1) // 2}
#: Largest hidden layer accepted (the tick's cost grows with it).
MLP_HIDDEN_MAX = 8

#: Names of the inputs (deviations from vertical for angles), in coefficient order.
INPUT_NAMES = ("sound_thigh_dev_deg", "sound_thigh_vel_deg_s", "sound_shank_dev_deg", "sound_shank_vel_deg_s",
               "residual_thigh_dev_deg", "residual_thigh_vel_deg_s")
#: Names of the features, in coefficient order.
FEATURE_NAMES = {
    "linear": INPUT_NAMES,
    "quadratic": INPUT_NAMES + tuple(f"{INPUT_NAMES[i]}*{INPUT_NAMES[j]}"
                                     for i in range(N_INPUTS) for j in range(i, N_INPUTS)),
}

#: The shipped default model (package data): the lowest held-out error (docs/clme.md).
DEFAULT_MODEL = "clme_mlp.json"


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class DataSource(_Frozen):
    """One gait data file the model was trained on."""

    name: str = Field(description="citation-style name of the source")
    file: str = Field(description="CSV file name (in controller/sim/data)")
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$", description="SHA-256 of the file bytes")
    curves: tuple[str, ...] = Field(description="strides taken from this file")


class ErrorRow(_Frozen):
    """Error of a model trained on ``train`` when estimating the curve ``test``.

    RMSEs are over one stride of the prosthetic leg, uniformly in gait phase; stance is from
    heel contact to foot-off of the prosthetic leg, swing the rest.
    """

    split: str = Field(description="how the training set was chosen")
    train: tuple[str, ...] = Field(description="curves trained on")
    test: str = Field(description="curve estimated")
    angle_rmse_deg: float = Field(ge=0, description="knee angle RMSE over the stride, deg")
    angle_stance_rmse_deg: float = Field(ge=0, description="knee angle RMSE in stance, deg")
    angle_swing_rmse_deg: float = Field(ge=0, description="knee angle RMSE in swing, deg")
    velocity_rmse_deg_s: float = Field(ge=0, description="knee velocity RMSE over the stride, deg/s")
    baseline_angle_rmse_deg: float = Field(
        ge=0, description="RMSE of the constant estimate (training mean knee angle), deg")
    baseline_velocity_rmse_deg_s: float = Field(
        ge=0, description="RMSE of the constant estimate (training mean knee velocity), deg/s")


class Training(_Frozen):
    """How a model was trained, and its held-out error."""

    method: str = Field(description="estimator and fit")
    command: str = Field(description="command that regenerates the model file exactly")
    sources: tuple[DataSource, ...]
    preprocessing: dict[str, str | float] = Field(description="every choice made between the CSVs and the fit")
    held_out: tuple[ErrorRow, ...] = Field(
        description="test curve and every curve of its speed band never in the training set")
    in_sample: tuple[ErrorRow, ...] = Field(description="the shipped fit on its own training curves (not held out)")
    held_out_angle_rmse_deg: float = Field(
        ge=0, description="mean knee angle RMSE over the leave-speed-band-out rows, deg")
    held_out_velocity_rmse_deg_s: float = Field(
        ge=0, description="mean knee velocity RMSE over the leave-speed-band-out rows, deg/s")


class HiddenUnit(_Frozen):
    """One tanh unit of the "mlp" estimator: h = tanh(weights . u + bias)."""

    weights: tuple[float, float, float, float, float, float] = Field(
        description="per input of u: 1/deg, s/deg, 1/deg, s/deg, 1/deg, s/deg (input scaling folded in)")
    bias: float


class ClmeModel(_Frozen):
    """Coefficients of the CLME estimator (frozen, validated).

    Attributes
    ----------
    features : {"linear", "quadratic", "mlp"}
        Feature set (module docstring).
    hidden : tuple of HiddenUnit
        The hidden layer ("mlp" only, 1..MLP_HIDDEN_MAX units; empty otherwise).
    angle_coef : tuple of float
        Knee angle per feature, deg per feature unit, in :data:`FEATURE_NAMES` order (mlp: per
        hidden unit).
    angle_offset_deg : float
        Knee angle at u = 0 (both sound segments vertical and at rest), deg.
    velocity_coef : tuple of float
        Knee velocity per feature, deg/s per feature unit.
    velocity_offset_deg_s : float
        Knee velocity at u = 0, deg/s.
    input_lo, input_hi : tuple of 6 float or None
        Range of the raw inputs (absolute angles in deg, velocities in deg/s, in the order of
        :func:`estimate`) over which the model is valid: the training range widened by a
        margin; None: no range (a hand-made model).
    training : Training or None
        Provenance and held-out error; None for a hand-made model.

    Notes
    -----
    :func:`estimate` reads the cached :attr:`coef_flat`; make a changed model by validation
    (``ClmeModel.model_validate``), not ``model_copy(update=...)``, which would keep the cache.
    """

    kind: Literal["kneetune.clme"] = "kneetune.clme"
    version: Literal[2] = 2
    features: Features = "linear"
    hidden: tuple[HiddenUnit, ...] = ()
    angle_coef: tuple[float, ...]
    angle_offset_deg: float = Field(ge=-180, le=180)
    velocity_coef: tuple[float, ...]
    velocity_offset_deg_s: float = Field(ge=-2000, le=2000)
    input_lo: tuple[float, float, float, float, float, float] | None = None
    input_hi: tuple[float, float, float, float, float, float] | None = None
    training: Training | None = None

    @model_validator(mode="after")
    def _check(self) -> ClmeModel:
        if self.features == "mlp":
            if not 1 <= len(self.hidden) <= MLP_HIDDEN_MAX:
                raise ValueError(f"features='mlp' needs 1..{MLP_HIDDEN_MAX} hidden units, got {len(self.hidden)}")
        elif self.hidden:
            raise ValueError(f"hidden units are for features='mlp' only, not {self.features!r}")
        if (self.input_lo is None) != (self.input_hi is None):
            raise ValueError("give both input_lo and input_hi, or neither")
        if (self.input_lo is not None and self.input_hi is not None
                and any(lo >= hi for lo, hi in zip(self.input_lo, self.input_hi, strict=True))):
            raise ValueError("every input_lo entry must be below its input_hi entry")
        n = self.n_features
        for name, coef in (("angle_coef", self.angle_coef), ("velocity_coef", self.velocity_coef)):
            got = len(coef)
            if got != n:
                raise ValueError(f"{name} has {got} coefficients; features={self.features!r} needs {n}")
        self.coef_flat  # computed once here, so the tick only reads it  # noqa: B018
        self.range_flat  # noqa: B018
        return self

    @property
    def n_features(self) -> int:
        """Number of features the read-out coefficients multiply."""
        return len(self.hidden) if self.features == "mlp" else N_FEATURES[self.features]

    @cached_property
    def coef_flat(self) -> tuple[float, ...]:
        """The coefficients as one flat tuple for :func:`estimate`, led by a feature-set code.

        linear, quadratic: (code, angle coefficients, angle offset, velocity coefficients,
        velocity offset); mlp: (2, end index, then per unit weights, bias, angle and velocity
        read-out, then the two offsets).
        """
        if self.features == "mlp":
            units = [x for u, a, v in zip(self.hidden, self.angle_coef, self.velocity_coef, strict=True)
                     for x in (*u.weights, u.bias, a, v)]
            return (2, 2 + len(units), *units, self.angle_offset_deg, self.velocity_offset_deg_s)
        code = 0 if self.features == "linear" else 1
        return (code, *self.angle_coef, self.angle_offset_deg, *self.velocity_coef, self.velocity_offset_deg_s)

    @cached_property
    def range_flat(self) -> tuple[float, ...]:
        """(input_lo..., input_hi...) as one flat 12-tuple; +-inf without a range."""
        if self.input_lo is None or self.input_hi is None:
            return (-math.inf,) * N_INPUTS + (math.inf,) * N_INPUTS
        return (*self.input_lo, *self.input_hi)



def load(path: str | Path | Traversable | None = None) -> ClmeModel:
    """Load and validate a model file.

    Parameters
    ----------
    path : str, Path or Traversable, optional
        JSON file written by :func:`save` (a Traversable: a packaged one); default the shipped
        :data:`DEFAULT_MODEL`.

    Raises
    ------
    controller.errors.ParameterError
        The file is not a valid model (every problem listed).
    """
    from .params import parse

    if path is None:
        path = resources.files("controller").joinpath("models").joinpath(DEFAULT_MODEL)
    text = (Path(path) if isinstance(path, str) else path).read_text(encoding="utf-8")
    return parse(ClmeModel, text)


def dumps(model: ClmeModel) -> str:
    """Canonical JSON text of ``model`` (indented, keys in field order, trailing newline)."""
    return json.dumps(model.model_dump(mode="json"), indent=1) + "\n"


def save(model: ClmeModel, path: str | Path) -> None:
    """Write ``model`` to ``path`` as :func:`dumps` text."""
    Path(path).write_text(dumps(model), encoding="utf-8")


# ---------------------------------------------------------------------------------------------
# Real-time path
# ---------------------------------------------------------------------------------------------

def estimate(model: ClmeModel, sound_thigh_deg: float, sound_thigh_vel_deg_s: float,
             sound_shank_deg: float, sound_shank_vel_deg_s: float, residual_thigh_deg: float,
             residual_thigh_vel_deg_s: float) -> tuple[float, float]:
    """Prosthetic knee reference from the sound leg and the residual thigh (real-time: no numpy, never raises).

    Parameters
    ----------
    model : ClmeModel
    sound_thigh_deg, sound_shank_deg, residual_thigh_deg : float
        Absolute segment angles, Winter convention (CCW from +x, vertical = 90), deg.
    sound_thigh_vel_deg_s, sound_shank_vel_deg_s, residual_thigh_vel_deg_s : float
        Their angular velocities, CCW positive, deg/s.

    Returns
    -------
    knee_ref_deg, knee_ref_vel_deg_s : float
        Estimated prosthetic knee angle (flexion positive), deg, and velocity, deg/s; both NaN
        if any input is non-finite (or the model is unusable). The training range is not
        checked here (`controller.law.safety.clme_inputs_in_range`).
    """
    try:
        c = model.coef_flat
        u0 = sound_thigh_deg - 90.0
        u1 = sound_thigh_vel_deg_s
        u2 = sound_shank_deg - 90.0
        u3 = sound_shank_vel_deg_s
        u4 = residual_thigh_deg - 90.0
        u5 = residual_thigh_vel_deg_s
        s = u0 + u1 + u2 + u3 + u4 + u5
        if s - s != 0.0:  # NaN or inf in any input
            return NAN, NAN
        kind = c[0]
        if kind == 0:  # linear
            a = c[1] * u0 + c[2] * u1 + c[3] * u2 + c[4] * u3 + c[5] * u4 + c[6] * u5 + c[7]
            v = c[8] * u0 + c[9] * u1 + c[10] * u2 + c[11] * u3 + c[12] * u4 + c[13] * u5 + c[14]
        elif kind == 1:  # quadratic
            q00 = u0 * u0
            q01 = u0 * u1
            q02 = u0 * u2
            q03 = u0 * u3
            q04 = u0 * u4
            q05 = u0 * u5
            q11 = u1 * u1
            q12 = u1 * u2
            q13 = u1 * u3
            q14 = u1 * u4
            q15 = u1 * u5
            q22 = u2 * u2
            q23 = u2 * u3
            q24 = u2 * u4
            q25 = u2 * u5
            q33 = u3 * u3
            q34 = u3 * u4
            q35 = u3 * u5
            q44 = u4 * u4
            q45 = u4 * u5
            q55 = u5 * u5
            a = (c[1] * u0 + c[2] * u1 + c[3] * u2 + c[4] * u3 + c[5] * u4 + c[6] * u5
                 + c[7] * q00 + c[8] * q01 + c[9] * q02 + c[10] * q03 + c[11] * q04
                 + c[12] * q05 + c[13] * q11 + c[14] * q12 + c[15] * q13 + c[16] * q14
                 + c[17] * q15 + c[18] * q22 + c[19] * q23 + c[20] * q24 + c[21] * q25
                 + c[22] * q33 + c[23] * q34 + c[24] * q35 + c[25] * q44 + c[26] * q45
                 + c[27] * q55
                 + c[28])
            v = (c[29] * u0 + c[30] * u1 + c[31] * u2 + c[32] * u3 + c[33] * u4 + c[34] * u5
                 + c[35] * q00 + c[36] * q01 + c[37] * q02 + c[38] * q03 + c[39] * q04
                 + c[40] * q05 + c[41] * q11 + c[42] * q12 + c[43] * q13 + c[44] * q14
                 + c[45] * q15 + c[46] * q22 + c[47] * q23 + c[48] * q24 + c[49] * q25
                 + c[50] * q33 + c[51] * q34 + c[52] * q35 + c[53] * q44 + c[54] * q45
                 + c[55] * q55
                 + c[56])
        else:  # mlp: one tanh layer, linear read-out
            end = int(c[1])
            a = c[end]
            v = c[end + 1]
            i = 2
            while i < end:
                h = _tanh(c[i] * u0 + c[i + 1] * u1 + c[i + 2] * u2 + c[i + 3] * u3 + c[i + 4] * u4
                          + c[i + 5] * u5 + c[i + 6])
                a += c[i + 7] * h
                v += c[i + 8] * h
                i += 9
        if a - a != 0.0 or v - v != 0.0:  # overflow
            return NAN, NAN
        return a, v
    except Exception:
        return NAN, NAN
