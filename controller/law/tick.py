"""The whole tick as one pure function: ``step(state, frame, cfg) -> (state, command)``.

FSM (Table I) -> impedance (eq. 1 or eq. 2-4) -> + adaptive moment tau_a (eq. 9, `controller.law.humrac`)
-> safety. The simulator, the paper reproduction and the real-time loop all call this.

Pure means: the outputs depend only on the arguments; no clock, no I/O, no logging, no
globals. To allocate nothing per tick, ``state`` and the command it returns are preallocated
records updated in place (``step`` returns the same objects it was given).

Bumpless gain changes: a new `TickConfig` may be passed at any tick. Its gains and impedance
model take effect at the next *entry* into each state (the current state keeps the gains it
was entered with), its thresholds and limits at once; in addition the safety layer's rate
limit bounds any step of the commanded torque.
"""

from __future__ import annotations

import math
from functools import cache
from importlib import resources

from . import clme, fsm, humrac, impedance, safety
from .clme import ClmeModel
from .frames import Command, SensorFrame
from .impedance import Activation, Gains
from .params import ACTIVATION_WN_RAD_S, ACTIVATION_ZETA, REFLEX_DELAY_S, ControllerConfig, HumracParams


class TickConfig:
    """A `ControllerConfig` compiled into plain floats and tuples for the tick.

    Attributes
    ----------
    gains : tuple of 4 tuples
        Per state ``(K, B, k_i, b_i, k_MS, b_MS, k_GTO, theta_set_deg)``, gains per degree,
        multiplied by ``gain_scale``.
    neurimp : bool
        NeurImp (True) or ViscImp.
    exit_theta_deg, exit_dtheta_deg_s : tuple of 4 float
    act : tuple of 6 float
        Discretised activation dynamics (`impedance.activation_zoh`).
    delay_ticks : int
        T_d in ticks.
    limits : safety.CompiledLimits
    source : ControllerConfig
        What this was compiled from.
    """

    __slots__ = ("gains", "neurimp", "exit_theta_deg", "exit_dtheta_deg_s", "act", "delay_ticks",
                 "limits", "dt_s", "humrac_enabled", "hum", "clme", "clme_range", "version", "source")

    gains: tuple[Gains, ...]
    neurimp: bool
    exit_theta_deg: tuple[float, ...]
    exit_dtheta_deg_s: tuple[float, ...]
    act: Activation
    delay_ticks: int
    limits: safety.CompiledLimits
    dt_s: float
    humrac_enabled: bool
    hum: humrac.CompiledHumrac
    clme: ClmeModel
    clme_range: tuple[float, ...]
    version: int
    source: ControllerConfig


def compile_config(config: ControllerConfig) -> TickConfig:
    """Compile a validated configuration for the tick (allocates; call outside the loop)."""
    c = TickConfig()
    sch = config.schedule
    k = config.gain_scale
    kg = k if config.scale_k_gto else 1.0
    states = [sch.state(s) for s in (1, 2, 3, 4)]
    c.gains = tuple((g.K * k, g.B * k, g.k_i * k, g.b_i * k, g.k_MS * k, g.b_MS * k, g.k_GTO * kg,
                     float(g.theta_set_deg)) for g in states)
    c.neurimp = sch.impedance == "neurimp"
    c.exit_theta_deg = tuple(float(g.exit_theta_deg) for g in states)
    c.exit_dtheta_deg_s = tuple(math.nan if g.exit_dtheta_deg_s is None else float(g.exit_dtheta_deg_s)
                                for g in states)
    c.act = impedance.activation_zoh(ACTIVATION_WN_RAD_S, ACTIVATION_ZETA, config.dt_s)
    c.delay_ticks = round(REFLEX_DELAY_S / config.dt_s)
    c.limits = safety.CompiledLimits(config.limits, config.dt_s)
    c.dt_s = config.dt_s
    c.humrac_enabled = config.humrac_enabled
    c.hum = _compiled_humrac(config.humrac, config.dt_s)
    c.clme = _clme_model(config.humrac.clme_model)
    c.clme_range = c.clme.range_flat
    c.version = sch.version
    c.source = config
    return c


@cache
def _compiled_humrac(params: HumracParams, dt_s: float) -> humrac.CompiledHumrac:
    # read-only once built, so configurations with the same HuMRAC parameters share it
    return humrac.CompiledHumrac(params, dt_s)


@cache
def _clme_model(name: str) -> ClmeModel:
    return clme.load(resources.files("controller") / "models" / f"clme_{name}.json")


class TickState:
    """Everything the tick remembers; preallocated and updated in place by `step`.

    Parameters
    ----------
    cfg : TickConfig
    knee_angle_deg : float
        The resting knee the state starts from (seeds NeurImp's delayed angle).
    gait_state : int
        The FSM state to enter, 1-4 (Table I).
    """

    __slots__ = ("gait_state", "gains", "neurimp", "nim", "hum", "reference_deg", "reference_prev_deg",
                 "dreference_deg_s", "safety", "command", "ticks")

    def __init__(self, cfg: TickConfig, knee_angle_deg: float = 0.0, gait_state: int = 1) -> None:
        self.gait_state = gait_state
        self.gains = cfg.gains[gait_state - 1]
        self.neurimp = cfg.neurimp
        self.nim = impedance.NeurImpState(cfg.delay_ticks, knee_angle_deg)
        self.hum = humrac.HumracState(cfg.hum, stance=gait_state <= 2, on=cfg.humrac_enabled)
        self.safety = safety.SafetyState()
        self.reference_deg = math.nan
        self.reference_prev_deg = math.nan
        self.dreference_deg_s = 0.0
        self.command = Command()
        self.command.gait_state = gait_state
        self.ticks = 0



_KNEE_INVALID = int(safety.KNEE_INVALID)
_next_state = fsm.next_state
_viscimp = impedance.viscimp
_neurimp = impedance.neurimp
_check_inputs = safety.check_inputs
_enforce = safety.enforce
_clamp_adaptive = safety.clamp_adaptive
_humrac = humrac.update
_clme = clme.estimate
_clme_in_range = safety.clme_inputs_in_range
_NAN = math.nan
_IMU_INVALID = int(safety.IMU_INVALID)


def step(st: TickState, frame: SensorFrame, cfg: TickConfig) -> tuple[TickState, Command]:
    """Run one tick of the mid-level controller.

    Parameters
    ----------
    st : TickState
        Updated in place.
    frame : SensorFrame
        This tick's sensors (knee angle in deg, velocity in deg/s, sample times in ns).
    cfg : TickConfig

    Returns
    -------
    (TickState, Command)
        ``st`` and its preallocated command: torque (Nm, flexion positive), drive mode, the
        impedance and adaptive components, the gait state and the safety event flags.
    """
    # realtime: no I/O, no allocation beyond float boxing, no exception escapes.
    ev = _check_inputs(frame, cfg.limits)
    theta = frame.knee_angle_deg
    dtheta = frame.knee_velocity_deg_s
    tau_imp = 0.0
    tau_a = 0.0
    st.reference_deg = frame.reference_knee_angle_deg
    if not ev & _KNEE_INVALID:
        s = st.gait_state
        s_new = _next_state(s, theta, dtheta, cfg.exit_theta_deg, cfg.exit_dtheta_deg_s)
        if s_new != s:
            st.gait_state = s_new
            st.gains = cfg.gains[s_new - 1]      # bumpless: latched at state entry
            st.neurimp = cfg.neurimp
        g = st.gains
        tau_nim = _neurimp(st.nim, g, cfg.act, theta, dtheta)   # kept warm for a live model switch
        tau_imp = tau_nim if st.neurimp else _viscimp(g, theta, dtheta)
        hs = st.hum
        if cfg.humrac_enabled or hs.on > 0.0:
            if cfg.hum.use_given:
                ref, dref = frame.reference_knee_angle_deg, frame.reference_knee_velocity_deg_s
            else:
                x0, x1 = frame.sound_thigh_angle_deg, frame.sound_thigh_velocity_deg_s
                x2, x3 = frame.sound_shank_angle_deg, frame.sound_shank_velocity_deg_s
                x4, x5 = frame.thigh_angle_deg, frame.thigh_velocity_deg_s
                if _clme_in_range(cfg.clme_range, x0, x1, x2, x3, x4, x5):
                    ref, dref = _clme(cfg.clme, x0, x1, x2, x3, x4, x5)
                else:                            # extrapolation: HuMRAC fades out (REFERENCE_INVALID)
                    ref = dref = _NAN
                if cfg.hum.ref_derivative:
                    # HuMRAC drives the angle and velocity errors to zero together: use a velocity
                    # consistent with the angle (low-passed backward difference)
                    prev = st.reference_prev_deg
                    st.reference_prev_deg = ref
                    if prev == prev:
                        st.dreference_deg_s += cfg.hum.ref_lp * ((ref - prev) / cfg.dt_s - st.dreference_deg_s)
                        dref = st.dreference_deg_s
                    else:
                        st.dreference_deg_s = dref
            lim = cfg.limits
            tau_a, ev_a = _humrac(hs, cfg.hum, cfg.humrac_enabled, st.gait_state, g, st.neurimp,
                                  frame.thigh_angle_deg, frame.thigh_velocity_deg_s, theta, dtheta, ref, dref,
                                  tau_imp, cfg.exit_theta_deg[1], cfg.exit_theta_deg[3],
                                  not ev & _IMU_INVALID, lim.tau_a_max_nm, cfg.dt_s)
            tau_a, ev_c = _clamp_adaptive(tau_a, lim)
            ev |= ev_a | ev_c
            st.reference_deg = ref
    tau, mode, ev = _enforce(st.safety, tau_imp + tau_a, theta, dtheta, ev, cfg.limits)
    cmd = st.command
    cmd.t_ns = frame.t_ns
    cmd.knee_torque_nm = tau
    cmd.mode = mode
    cmd.tau_impedance_nm = tau_imp
    cmd.tau_adaptive_nm = tau_a
    cmd.gait_state = st.gait_state
    cmd.events = ev
    cmd.reference_knee_angle_deg = st.reference_deg
    st.ticks += 1
    return st, cmd


__all__ = ["TickConfig", "TickState", "compile_config", "step"]
