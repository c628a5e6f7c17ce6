"""Frozen, validated parameter models: the per-state gain schedule (Table I) and the limits.

Units at this edge are the paper's and the clinic's: gains per degree (Nm/deg, Nms/deg),
angles in degrees. `controller.law.compile_config` converts them once into the plain floats
the tick uses.

Every bound is documented in the field's description and enforced by pydantic; a refused
model raises :class:`controller.errors.ParameterError` naming each field, its value and its
bound, and nothing of it is applied (the models are immutable, so a refused change cannot
leave anything half-applied).
"""

from __future__ import annotations

import json
import math
from typing import Any, Literal, TypeVar

from annotated_types import Ge, Gt, Le, Lt
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from ..errors import ParameterError

ImpedanceModel = Literal["viscimp", "neurimp"]

#: Natural frequency of the activation dynamics (eq. 4), rad/s.
ACTIVATION_WN_RAD_S = 4.4 * math.pi
#: Relative damping of the activation dynamics (eq. 4).
ACTIVATION_ZETA = 0.7
#: Reflex delay T_d (eq. 4), s.
REFLEX_DELAY_S = 0.040
#: Largest loop gain allowed for the Golgi-tendon positive force feedback (small-gain margin).
GTO_LOOP_GAIN_MAX = 0.9


def activation_peak_gain() -> float:
    """Peak magnitude of the unity-DC activation low-pass over frequency (dimensionless)."""
    z = ACTIVATION_ZETA
    return 1.0 if z >= 1 / math.sqrt(2) else 1.0 / (2 * z * math.sqrt(1 - z * z))


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False, strict=True)


ModelT = TypeVar("ModelT", bound=BaseModel)


class StateGains(_Frozen):
    """Impedance gains and exit condition of one gait state (Table I, one column)."""

    K: float = Field(ge=0, le=10, description="ViscImp stiffness, Nm/deg, 0..10")
    B: float = Field(ge=0, le=1, description="ViscImp damping, Nms/deg, 0..1")
    k_i: float = Field(ge=0, le=10, description="NeurImp intrinsic stiffness, Nm/deg, 0..10")
    b_i: float = Field(ge=0, le=1, description="NeurImp intrinsic damping, Nms/deg, 0..1")
    k_MS: float = Field(ge=0, le=10, description="NeurImp muscle-spindle (reflex) stiffness, Nm/deg, 0..10")
    b_MS: float = Field(ge=0, le=1, description="NeurImp muscle-spindle (reflex) damping, Nms/deg, 0..1")
    k_GTO: float = Field(ge=0, le=0.5, description="NeurImp Golgi-tendon positive force feedback gain, -, 0..0.5")
    theta_set_deg: float = Field(ge=-5, le=110, description="set-point knee angle, deg, -5..110")
    exit_theta_deg: float = Field(ge=-5, le=120, description="knee angle of the exit condition, deg, -5..120")
    exit_dtheta_deg_s: float | None = Field(
        default=None, ge=-500, le=500,
        description="knee velocity of the exit condition, deg/s, -500..500 (none for state 4)",
    )


def _table_i() -> dict[str, StateGains]:
    # Table I of the paper; exit conditions in its last two rows.
    return {
        "state1": StateGains(K=3.84, B=0.02, k_i=2.09, b_i=0.02, k_MS=1.92, b_MS=0.01, k_GTO=0.1,
                             theta_set_deg=8, exit_theta_deg=10, exit_dtheta_deg_s=5.7),
        "state2": StateGains(K=2.09, B=0.0, k_i=1.4, b_i=0.02, k_MS=1.05, b_MS=0.02, k_GTO=0.0,
                             theta_set_deg=7, exit_theta_deg=20, exit_dtheta_deg_s=5.7),
        "state3": StateGains(K=1.40, B=0.0, k_i=1.4, b_i=0.04, k_MS=0.0, b_MS=0.0, k_GTO=0.1,
                             theta_set_deg=20, exit_theta_deg=50, exit_dtheta_deg_s=0.0),
        "state4": StateGains(K=0.18, B=0.2, k_i=0.18, b_i=0.02, k_MS=0.0, b_MS=0.0, k_GTO=0.0,
                             theta_set_deg=20, exit_theta_deg=15, exit_dtheta_deg_s=None),
    }


_TABLE_I = _table_i()


class GainSchedule(_Frozen):
    """The four-state gain schedule (Table I), the impedance model, and a version number.

    Transitions (Table I, strict inequalities): 1->2 when theta > exit_theta and
    dtheta > exit_dtheta; 2->3 likewise; 3->4 when theta > exit_theta and dtheta <
    exit_dtheta; 4->1 when theta < exit_theta.
    """

    impedance: ImpedanceModel = Field(default="neurimp", description="viscimp (eq. 1) or neurimp (eq. 2-4)")
    version: int = Field(default=1, ge=0, description="schedule version, raised by one on every accepted change")
    state1: StateGains = Field(default=_TABLE_I["state1"], description="early-mid stance")
    state2: StateGains = Field(default=_TABLE_I["state2"], description="late stance")
    state3: StateGains = Field(default=_TABLE_I["state3"], description="swing flexion")
    state4: StateGains = Field(default=_TABLE_I["state4"], description="late swing")

    @model_validator(mode="after")
    def _check(self) -> GainSchedule:
        problems = []
        for s in (1, 2, 3):
            if self.state(s).exit_dtheta_deg_s is None:
                problems.append(f"state{s}.exit_dtheta_deg_s is required (a velocity condition guards states 1-3)")
        if self.state1.exit_theta_deg >= self.state2.exit_theta_deg:
            problems.append("state1.exit_theta_deg must be below state2.exit_theta_deg (stance 1->2->3 order)")
        if self.state2.exit_theta_deg >= self.state3.exit_theta_deg:
            problems.append("state2.exit_theta_deg must be below state3.exit_theta_deg (swing peaks after toe-off)")
        for s in (1, 2, 3, 4):
            gain = self.state(s).k_GTO * activation_peak_gain()
            if gain > GTO_LOOP_GAIN_MAX:
                problems.append(f"state{s}.k_GTO loop gain {gain:.3f} > {GTO_LOOP_GAIN_MAX} (GTO loop unstable)")
        if problems:
            raise ValueError("; ".join(problems))
        return self

    def state(self, s: int) -> StateGains:
        """Gains of gait state ``s`` (1-4)."""
        return (self.state1, self.state2, self.state3, self.state4)[s - 1]


def merge_schedule(current: GainSchedule, change: dict[str, Any], version: int) -> dict[str, Any]:
    """``current`` as JSON with ``change`` laid over it (one level into each state), at ``version``.

    The shape ``PUT /api/gains`` and ``kneetune simulate --gains`` take: fields left out keep
    their values, so ``{"state4": {"B": 0.02}}`` changes one gain. Validate the result with
    `parse`.
    """
    data = current.model_dump(mode="json")
    for key, value in change.items():
        if key in ("state1", "state2", "state3", "state4") and isinstance(value, dict):
            data[key] = {**data[key], **value}
        elif key != "version":
            data[key] = value
    data["version"] = version
    return data


class Limits(_Frozen):
    """Safety limits, enforced in one place (`controller.law.safety`)."""

    torque_max_nm: float = Field(default=100.0, gt=0, le=400, description="knee torque saturation, Nm, (0, 400]")
    torque_rate_max_nm_s: float = Field(default=5000.0, gt=0, le=100000, description="rate limit, Nm/s, (0, 1e5]")
    adaptive_torque_max_nm: float = Field(default=40.0, ge=0, le=400, description="HuMRAC tau_a bound, Nm, 0..400")
    knee_min_deg: float = Field(default=-5.0, ge=-20, le=10, description="soft wall at full extension, deg, -20..10")
    knee_max_deg: float = Field(default=110.0, ge=60, le=150, description="soft wall at full flexion, deg, 60..150")
    wall_width_deg: float = Field(default=5.0, gt=0, le=20, description="width of each soft wall zone, deg, (0, 20]")
    wall_stiffness_nm_deg: float = Field(default=5.0, ge=0, le=50, description="soft wall stiffness, Nm/deg, 0..50")
    wall_damping_nms_deg: float = Field(default=0.1, ge=0, le=2, description="soft wall damping, Nms/deg, 0..2")
    safe_damping_nms_deg: float = Field(default=0.05, ge=0, le=1, description="safe-mode damper, Nms/deg, 0..1")
    knee_stale_s: float = Field(default=0.003, gt=0, le=0.1, description="encoder age -> safe damping, s, (0, 0.1]")
    imu_stale_s: float = Field(default=0.020, gt=0, le=1.0, description="IMU age -> no HuMRAC, s, (0, 1]")

    @model_validator(mode="after")
    def _check(self) -> Limits:
        if self.knee_max_deg - self.knee_min_deg < 2 * self.wall_width_deg + 30:
            raise ValueError("knee_max_deg - knee_min_deg must leave at least 30 deg between the two wall zones")
        if self.adaptive_torque_max_nm > self.torque_max_nm:
            raise ValueError("adaptive_torque_max_nm must not exceed torque_max_nm")
        return self


_OPS = {"ge": ">=", "le": "<=", "gt": ">", "lt": "<"}


def _problems(exc: ValidationError, data: Any) -> list[dict[str, Any]]:
    problems = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"]) or "(schedule)"
        ctx = err.get("ctx") or {}
        bound = next((f"{_OPS[k]} {v:g}" for k, v in ctx.items() if k in _OPS), None)
        msg = err["msg"].removeprefix("Value error, ")
        problems.append({"field": loc, "value": err.get("input") if err["loc"] else None,
                         "bound": bound, "message": msg})
    return problems


def field_bounds(model: type[BaseModel], name: str) -> tuple[float | None, float | None]:
    """The lower and upper bound (``ge``/``gt``, ``le``/``lt``) of ``model.name``; None where it has none."""
    lo: float | None = None
    hi: float | None = None
    for m in model.model_fields[name].metadata:
        if isinstance(m, Ge):
            lo = _number(m.ge)
        elif isinstance(m, Gt):
            lo = _number(m.gt)
        elif isinstance(m, Le):
            hi = _number(m.le)
        elif isinstance(m, Lt):
            hi = _number(m.lt)
    return lo, hi


def _number(bound: object) -> float:
    # annotated_types types a bound as merely comparable; the bounds of these models are numbers
    if not isinstance(bound, int | float):
        raise TypeError(f"bound {bound!r} is not a number")
    return float(bound)


def parse(model: type[ModelT], data: Any) -> ModelT:
    """Validate ``data`` (dict or JSON text) into ``model``; raise ParameterError listing every problem."""
    if not isinstance(data, str | bytes):
        # validate as JSON so strict mode means JSON types: numbers for numbers, arrays for tuples
        try:
            data = json.dumps(data, allow_nan=True)
        except (TypeError, ValueError) as exc:
            raise ParameterError([{"field": "(input)", "value": None, "bound": None,
                                   "message": f"not JSON-serialisable: {exc}"}]) from None
    try:
        return model.model_validate_json(data)
    except ValidationError as exc:
        raise ParameterError(_problems(exc, data)) from None


def to_json(model: _Frozen) -> str:
    """Canonical JSON text of a parameter model (round-trips through :func:`parse`)."""
    return json.dumps(model.model_dump(mode="json"), sort_keys=True)


class HumracParams(_Frozen):
    """Parameters of HuMRAC (Sec. II-B, eq. 5-16); Gamma etc. are for radians (see `controller.law.humrac`).

    Defaults are for walking: tuned in the walking simulator with sensor noise (docs/humrac.md);
    the paper's stance simulation uses Gamma 3e5 (`controller.sim.reproduce.SIM_HUMRAC`), and the
    paper too reduced Gamma on the hardware (Sec. V).
    """

    Gamma: float = Field(default=3e4, ge=0, le=1e7, description="adaptation gain of eq. 14, -, 0..1e7")
    Gamma_swing: float | None = Field(
        default=3e2, ge=0, le=1e7, description="adaptation gain in swing (None: Gamma), -: the light shank needs less")
    P_diag: tuple[float, float, float, float] = Field(
        default=(1.0, 1.0, 1.0, 1.0), description="diagonal of the forgetting matrix P >= 0 (eq. 14), -")
    Q_diag: tuple[float, float, float, float] = Field(
        default=(1.0, 1.0, 1.0, 1.0), description="diagonal of Q > 0 in the Lyapunov equation (eq. 15), -")
    gamma_s: float = Field(default=0.005, ge=0, le=1.0,
                           description="effort weight of eq. 11 as a low-pass time constant on tau_a, s, 0..1 (0: off)")
    k_u0: tuple[float, float, float, float] = Field(
        default=(0.0, 0.0, 0.0, 0.0), description="initial estimate k_u-hat(0) (eq. 9, 14), Nm/rad")
    leakage_per_s: float = Field(default=1.0, ge=0, le=100, description="sigma-modification leakage of k_u-hat, 1/s")
    k_u_max: float = Field(default=1e5, gt=0, le=1e7, description="projection bound on |k_u-hat_i|, Nm/rad")
    shift_margin_per_s: float = Field(
        default=1.0, gt=0, le=100,
        description="eq. 15 is solved for A - (max Re lambda(A) + margin) I when A is not Hurwitz, 1/s")
    relinearise_ticks: int = Field(default=5, ge=1, le=100, description="linearise and solve eq. 15 every N ticks")
    fade_s: float = Field(default=0.1, gt=0, le=5, description="on/off fade time of tau_a, s")
    fade_band_deg: float = Field(default=2.0, gt=0, le=10, description="stance/swing fade half width (eq. 16), deg")
    reference: Literal["given", "clme"] = Field(
        default="clme",
        description="reference knee angle: given in the frame (simulator) or CLME (sound leg and residual thigh)")
    clme_model: Literal["linear", "quadratic", "mlp", "mlp_paper"] = Field(
        default="mlp", description="CLME estimator shipped in controller/models (docs/clme.md: the lowest held-out "
                                   "error, mlp, is the default; mlp_paper: the paper's, sound leg only)")
    reference_velocity: Literal["derivative", "estimated"] = Field(
        default="derivative",
        description="CLME reference velocity: the low-passed derivative of the CLME angle (consistent with it), "
                    "or CLME's own velocity fit")
    reference_lp_s: float = Field(default=0.01, gt=0, le=0.2, description="low-pass of that derivative, s")
    sign_convention: Literal["eq9", "text"] = Field(
        default="eq9", description="eq9: tau_a = -k_u-hat^T x, eq. 14 as printed (stable); text: +k_u-hat^T x")
    neurimp_damping: Literal["undivided", "quasi_static"] = Field(
        default="undivided",
        description="NeurImp damping of the reference model (eq. 7): b_i + b_MS, or the quasi-static "
                    "(b_i + b_MS) / (1 - k_GTO); K is (k_i + k_MS) / (1 - k_GTO) either way (docs/humrac.md)")
    phases: Literal["stance_swing", "stance_only"] = Field(
        default="stance_swing",
        description="stance_swing: fade stance/swing models (eq. 16); stance_only: the stance model throughout "
                    "(the paper's stance-only simulation, Sec. III-A)")
    height_m: float = Field(default=1.80, ge=1.0, le=2.3, description="body height of the reference model, m")
    mass_kg: float = Field(default=85.0, ge=30, le=200, description="body mass of the reference model, kg")

    @model_validator(mode="after")
    def _check(self) -> HumracParams:
        if min(self.P_diag) < 0:
            raise ValueError("P_diag entries must be >= 0 (P >= 0)")
        if min(self.Q_diag) <= 0:
            raise ValueError("Q_diag entries must be > 0 (Q > 0)")
        if any(abs(k) > self.k_u_max for k in self.k_u0):
            raise ValueError("k_u0 entries must lie within k_u_max")
        return self


class ControllerConfig(_Frozen):
    """Everything the tick needs, validated; compiled once by `controller.law.compile_config`."""

    schedule: GainSchedule = Field(default_factory=GainSchedule)
    limits: Limits = Field(default_factory=Limits)
    dt_s: float = Field(default=0.001, gt=0, le=0.01, description="tick period, s, (0, 0.01]")
    gain_scale: float = Field(
        default=1.0, ge=1.0, le=10.0,
        description="factor on all gains; 5 in the paper's simulation (Sec. III-A1), 1 on a patient",
    )
    scale_k_gto: bool = Field(default=True, description="also scale k_GTO by gain_scale (the reproduction study did)")
    humrac_enabled: bool = Field(default=False, description="add the adaptive moment tau_a (eq. 9)")
    humrac: HumracParams = Field(default_factory=HumracParams)

    @model_validator(mode="after")
    def _check(self) -> ControllerConfig:
        if self.scale_k_gto:
            for s in (1, 2, 3, 4):
                gain = self.schedule.state(s).k_GTO * self.gain_scale * activation_peak_gain()
                if gain > GTO_LOOP_GAIN_MAX:
                    raise ValueError(
                        f"state{s}.k_GTO x gain_scale gives loop gain {gain:.3f} > {GTO_LOOP_GAIN_MAX}: "
                        "lower gain_scale or set scale_k_gto false")
        return self


#: Control mode name -> (impedance model, HuMRAC on): the four modes of the protocol (Table III).
CONTROL_MODES: dict[str, tuple[str, bool]] = {
    "viscimp": ("viscimp", False),
    "neurimp": ("neurimp", False),
    "viscimp+humrac": ("viscimp", True),
    "neurimp+humrac": ("neurimp", True),
}


def mode_config(mode: str, base: ControllerConfig | None = None) -> ControllerConfig:
    """``base`` (default `ControllerConfig()`) switched to the control mode ``mode`` (a `CONTROL_MODES` key)."""
    base = base or ControllerConfig()
    imp, humrac = CONTROL_MODES[mode]
    sched = base.schedule.model_dump()
    sched["impedance"] = imp
    return base.model_copy(update={"schedule": GainSchedule(**sched), "humrac_enabled": humrac})
