"""One offline walk of the virtual patient under the real tick, and its metrics.

`run_walk` runs `controller.law.step` in closed loop with `VirtualPatient` as fast as it goes
(the configuration comes from `controller.law.params.mode_config`, as for the simulated trials) and
returns the metrics of `kneetune simulate` as a JSON-ready dict (see `metrics`; the ``gait`` and
``humrac`` blocks: `controller.sim.patient.gait_measures`). `record_walk` keeps the walk's 1 kHz
channels (`WalkRecord`) for the plot and `walk_metrics` measures them.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ... import law
from ...errors import ParameterError
from ...law.params import CONTROL_MODES, ControllerConfig, GainSchedule, merge_schedule, mode_config, parse
from ...law.safety import Event, clme_inputs_in_range
from .gait_measures import gait_block, humrac_block
from .plant import PatientOptions, VirtualPatient

#: Thresholds of the diagnosis (what a clinician would call clearly worse than the pilot's gait).
DIAGNOSIS_RMSE_DEG = 10.0
DIAGNOSIS_SWING_MAX_DEG = 80.0
DIAGNOSIS_STALL_S = 2.0
DIAGNOSIS_CYCLES_MIN = 0.8
DIAGNOSIS_IMPACT_MAX = 0.3
#: terminal impact: the knee reaches its extension stop (within this margin, deg) in the last
#: IMPACT_WINDOW_MS of swing, the jolt a patient feels when swing extension is under-damped
IMPACT_MARGIN_DEG = 1.0
IMPACT_WINDOW_MS = 150
#: the safety layer clipped the commanded torque or its rate
_CLIPPED = int(Event.SATURATED | Event.RATE_LIMITED)
_ADAPTIVE_LIMITED = int(Event.ADAPTIVE_LIMITED)


def config_for(mode: str, gains: dict | None = None) -> ControllerConfig:
    """Table I switched to ``mode``, with ``gains`` (the shape ``PUT /api/gains`` takes) laid over.

    Raises
    ------
    controller.errors.ParameterError
        If the changed schedule is out of bounds (nothing of it is used), or ``mode`` is unknown.
    """
    if mode not in CONTROL_MODES:
        raise ParameterError([{"field": "mode", "value": mode, "bound": " | ".join(CONTROL_MODES),
                               "message": "unknown control mode"}])
    base = ControllerConfig()
    if gains:
        if not isinstance(gains, dict):
            raise ParameterError([{"field": "(gains)", "value": None, "bound": None,
                                   "message": "a gain change is a JSON object such as {\"state4\": {\"B\": 0.02}}"}])
        sched = parse(GainSchedule, merge_schedule(base.schedule, gains, base.schedule.version + 1))
        base = parse(ControllerConfig, {**base.model_dump(mode="json"), "schedule": sched.model_dump(mode="json")})
    return mode_config(mode, base)


@dataclass(frozen=True)
class WalkRecord:
    """The 1 kHz channels of one walk (n ticks) and the plant it ran on (stopped).

    Attributes
    ----------
    knee_deg, reference_deg : numpy.ndarray, shape (n,)
        Frame knee angle and theta_phys, deg.
    gait_state, gait_event : numpy.ndarray of int8
        FSM state after the tick; 1 prosthetic heel strike, 2 toe-off, 0 none.
    fallen : numpy.ndarray of bool
    torque_nm : numpy.ndarray
        Commanded knee torque, Nm.
    events : numpy.ndarray of int32
        `controller.law.safety.Event` flags.
    qpos : numpy.ndarray, shape (n, 10)
        The body's joint positions after the tick (`controller.sim.patient.body` order).
    touch_n : numpy.ndarray, shape (n, 4)
        Foot touch sensors, N.
    handrail_n : numpy.ndarray
        Handrail force on the trunk, N.
    humrac_on : numpy.ndarray
        HuMRAC's on/off weight, 0-1.
    clme_inputs_ok : numpy.ndarray of bool
        The frame's six CLME inputs inside the model's valid range.
    plant : VirtualPatient
    wall_s : float
        Wall time of the loop, s.
    """

    knee_deg: np.ndarray
    reference_deg: np.ndarray
    gait_state: np.ndarray
    gait_event: np.ndarray
    fallen: np.ndarray
    torque_nm: np.ndarray
    events: np.ndarray
    qpos: np.ndarray
    touch_n: np.ndarray
    handrail_n: np.ndarray
    humrac_on: np.ndarray
    clme_inputs_ok: np.ndarray
    plant: VirtualPatient
    wall_s: float


def record_walk(mode: str, seconds: float, options: PatientOptions | None = None, gains: dict | None = None,
                progress: Callable[[float], None] | None = None, clme_model: str | None = None) -> WalkRecord:
    """Walk ``seconds`` of simulated time in control ``mode`` and keep its channels (see `run_walk`)."""
    if not (math.isfinite(seconds) and 0 < seconds <= 3600):
        raise ValueError("seconds must be in (0, 3600]")
    cfg = config_for(mode, gains)
    if clme_model is not None:
        hp = type(cfg.humrac).model_validate({**cfg.humrac.model_dump(), "clme_model": clme_model})   # validated
        cfg = cfg.model_copy(update={"humrac": hp})
    options = options or PatientOptions()
    tc = law.compile_config(cfg)
    plant = VirtualPatient(options)
    plant.start()
    n = round(seconds * 1000)
    knee = np.empty(n)
    ref = np.empty(n)
    state = np.empty(n, np.int8)
    ev = np.empty(n, np.int8)
    fallen = np.empty(n, np.bool_)
    torque = np.empty(n)
    events = np.empty(n, np.int32)
    qpos = np.empty((n, plant.data.qpos.shape[0]))
    touch = np.empty((n, plant.data.sensordata.shape[0]))
    rail = np.empty(n)
    on = np.empty(n)
    clme_ok = np.empty(n, np.bool_)
    in_range, rng = clme_inputs_in_range, tc.clme_range
    try:
        f = plant.read()
        st = law.TickState(tc, f.knee_angle_deg)
        read, write, step = plant.read, plant.write, law.step
        q, sens = plant.data.qpos, plant.data.sensordata
        chunk = 1000
        t0 = time.perf_counter()
        for i in range(n):
            f = read()
            clme_ok[i] = in_range(rng, f.sound_thigh_angle_deg, f.sound_thigh_velocity_deg_s, f.sound_shank_angle_deg,
                                  f.sound_shank_velocity_deg_s, f.thigh_angle_deg, f.thigh_velocity_deg_s)
            st, c = step(st, f, tc)
            write(c)
            knee[i] = f.knee_angle_deg
            torque[i] = c.knee_torque_nm
            events[i] = c.events
            ref[i] = f.reference_knee_angle_deg
            state[i] = c.gait_state
            ev[i] = 1 if f.heel_strike else (2 if f.toe_off else 0)
            fallen[i] = plant.fallen
            qpos[i] = q
            touch[i] = sens
            rail[i] = plant.handrail_force_n
            on[i] = st.hum.on
            if progress is not None and i % chunk == chunk - 1:
                progress((i + 1) / n)
        wall = time.perf_counter() - t0
    finally:
        plant.stop()
    return WalkRecord(knee, ref, state, ev, fallen, torque, events, qpos, touch, rail, on, clme_ok, plant, wall)


def run_walk(mode: str, seconds: float, options: PatientOptions | None = None, gains: dict | None = None,
             progress: Callable[[float], None] | None = None, clme_model: str | None = None) -> dict[str, Any]:
    """Walk ``seconds`` of simulated time in control ``mode`` and measure the gait.

    Parameters
    ----------
    mode : {"viscimp", "neurimp", "neurimp+humrac", "viscimp+humrac"}
    seconds : float
        Simulated time, s.
    options : PatientOptions, optional
    gains : dict, optional
        A schedule change as ``PUT /api/gains`` takes it, e.g. ``{"state4": {"B": 0.02}}``;
        refused whole (`controller.errors.ParameterError`) if any value is out of bounds.
    progress : callable, optional
        Called with the finished share (0-1) about every simulated second.
    clme_model : str, optional
        HuMRAC's CLME estimator instead of the default (``"mlp_paper"``: the paper's, sound leg only).

    Returns
    -------
    dict
        See `metrics`; plus ``mode``, ``seconds``, ``subject``, ``seed``, ``realtime_factor`` and
        the ``gait`` and ``humrac`` blocks (`controller.sim.patient.gait_measures`).
    """
    return walk_metrics(record_walk(mode, seconds, options, gains, progress, clme_model), mode, seconds, progress)


def walk_metrics(rec: WalkRecord, mode: str, seconds: float,
                 progress: Callable[[float], None] | None = None) -> dict[str, Any]:
    """The metrics of `run_walk` from a recorded walk."""
    plant, options = rec.plant, rec.plant.options
    out = {"mode": mode, "seconds": seconds, "subject": options.subject, "height_m": plant.height_m,
           "mass_kg": plant.mass_kg, "seed": options.seed, "speed_m_s": options.speed_m_s,
           "actuator": options.actuator}
    out.update(metrics(rec.knee_deg, rec.reference_deg, rec.gait_state, rec.gait_event, rec.fallen, plant,
                       rec.torque_nm, rec.events))
    hs, to = np.flatnonzero(rec.gait_event == 1), np.flatnonzero(rec.gait_event == 2)
    out["gait"] = gait_block(rec.qpos, rec.touch_n, rec.fallen, hs, to, plant.geometry, rec.handrail_n,
                             plant.handrail_cap_n)
    out["humrac"] = humrac_block(rec.clme_inputs_ok, rec.fallen, hs, to, rec.humrac_on,
                                 (rec.events & _ADAPTIVE_LIMITED) != 0)
    out["realtime_factor"] = round(seconds / rec.wall_s, 1) if rec.wall_s > 0 else None
    if progress is not None:
        progress(1.0)
    return out


def _stats(x: list[float]) -> dict[str, float | None]:
    if not x:
        return {"mean": None, "sd": None}
    a = np.asarray(x)
    return {"mean": round(float(a.mean()), 2), "sd": round(float(a.std(ddof=1)) if len(a) > 1 else 0.0, 2)}


def metrics(knee, ref, state, ev, fallen, plant: VirtualPatient, torque, events) -> dict[str, Any]:
    """Gait metrics of one walk from its 1 kHz channels (``torque``: the commanded knee torque, Nm;
    ``events``: the safety layer's `controller.law.safety.Event` flags).

    A stride runs from one prosthetic heel strike to the next, both while standing (not in a
    fall's pause); stance is heel strike to the first toe-off. ``full_cycles`` counts the
    FSM's 4 -> 1 transitions (each closes a 1 -> 2 -> 3 -> 4 -> 1 cycle, the FSM never goes
    back); ``transition_41_after_heel_strike_ms`` is each 4 -> 1 relative to the nearest heel
    strike within 400 ms (median; negative: before heel strike).
    """
    hs = np.flatnonzero(ev == 1)
    to = np.flatnonzero(ev == 2)
    rmse, peaks, knee_hs, stance_share, stride_s, impacts = [], [], [], [], [], []
    stop = plant.options.knee_stop_min_deg + IMPACT_MARGIN_DEG
    strides = 0
    for a, b in itertools.pairwise(hs):
        if fallen[a:b].any():
            continue
        strides += 1
        t_off = to[(to > a) & (to < b)]
        if not len(t_off):
            continue
        s = slice(a, int(t_off[0]))
        stance_share.append((int(t_off[0]) - a) / (b - a))
        stride_s.append((b - a) / 1000.0)
        r = ref[s]
        if np.isfinite(r).all() and len(r):
            rmse.append(float(np.sqrt(np.mean((knee[s] - r) ** 2))))
        peaks.append(float(knee[int(t_off[0]):b].max()))
        knee_hs.append(float(knee[b]))
        impacts.append(bool(knee[max(int(t_off[0]), b - IMPACT_WINDOW_MS):b + 1].min() <= stop))
    trans = np.flatnonzero(np.diff(state.astype(np.int16)) != 0) + 1
    t41 = trans[(state[trans] == 1) & (state[trans - 1] == 4)]
    full = len(t41)
    rel = []
    for t in t41:
        if len(hs):
            j = hs[np.argmin(np.abs(hs - t))]
            if abs(int(t) - int(j)) <= 400:
                rel.append(int(t) - int(j))
    # longest stay in one FSM state
    bounds = np.concatenate(([0], trans, [len(state)]))
    longest = int(np.max(np.diff(bounds))) if len(state) else 0
    longest_state = int(state[bounds[np.argmax(np.diff(bounds))]]) if len(state) else 0
    ss = plant.strategy_stats()
    down = np.flatnonzero(fallen)
    standing_s = (len(fallen) - len(down)) / 1000.0
    contacts = ss["prosthetic_contacts"]
    up = ~fallen
    tq = torque[up]
    rate = np.abs(np.diff(torque))[up[1:] & up[:-1]] * 1000.0
    out = {
        "strides": strides,
        "full_cycles": full,
        "full_cycle_fraction": round(min(1.0, full / strides), 3) if strides else 0.0,
        "falls": plant.falls,
        "first_fall_s": round(float(down[0]) / 1000.0, 3) if len(down) else None,
        "mean_speed_m_s": round(ss["distance_m"] / standing_s, 3) if standing_s > 0 else 0.0,
        "stance_rmse_deg": _stats(rmse),
        "swing_peak_deg": _stats(peaks),
        "knee_at_heel_strike_deg": _stats(knee_hs),
        "stride_s": _stats(stride_s),
        "terminal_impact_fraction": round(float(np.mean(impacts)), 3) if impacts else None,
        "prosthetic_stance_pct": _stats([100.0 * x for x in stance_share]),
        "hip_torque_peak_nm_kg": ss["hip_torque_peak_nm_kg"],
        "hip_effort_nm_kg": ss["hip_effort_nm_kg"],
        "knee_torque_peak_nm": round(float(np.abs(tq).max()), 2) if len(tq) else 0.0,
        "knee_torque_rate_p99_nm_s": round(float(np.percentile(rate, 99)), 1) if len(rate) else 0.0,
        "torque_limited_pct": round(100.0 * float(np.mean(events[up] & _CLIPPED != 0)), 2) if up.any() else 0.0,
        "hip_time_at_limit_pct": ss["hip_time_at_limit_pct"],
        "handrail_load_pct_bw": ss["handrail_load_pct_bw"],
        "transition_41_after_heel_strike_ms": float(np.median(rel)) if rel else None,
        "heel_first_fraction": round(ss["heel_first_contacts"] / contacts, 3) if contacts else None,
        "longest_state_s": round(longest / 1000.0, 2),
        "strategies": ss,
    }
    out["diagnosis"] = diagnose(out, longest_state)
    return out


def diagnose(m: dict, longest_state: int) -> list[str]:
    """Short plain-language findings: a fall, a stalled FSM, a clearly worse gait."""
    d = []
    if m["falls"]:
        why = ", ".join(f"{k} {v}" for k, v in m["strategies"].get("fall_reasons", {}).items())
        d.append(f"fall: the patient fell {m['falls']} time(s), first at {m['first_fall_s']} s ({why})")
    if m["longest_state_s"] > DIAGNOSIS_STALL_S:
        d.append(f"stalled FSM: {m['longest_state_s']} s in state {longest_state} at once")
    if m["strides"] and m["full_cycle_fraction"] < DIAGNOSIS_CYCLES_MIN:
        d.append(f"stalled FSM: only {100 * m['full_cycle_fraction']:.0f} % of strides ran 1->2->3->4->1")
    r = m["stance_rmse_deg"]["mean"]
    if r is not None and r > DIAGNOSIS_RMSE_DEG:
        d.append(f"worse gait: stance RMSE {r} deg (> {DIAGNOSIS_RMSE_DEG})")
    ti = m["terminal_impact_fraction"]
    if ti is not None and ti > DIAGNOSIS_IMPACT_MAX:
        d.append(f"worse gait: terminal impact in {100 * ti:.0f} % of strides (the knee hits its extension stop "
                 "before heel strike)")
    p = m["swing_peak_deg"]["mean"]
    if p is not None and p > DIAGNOSIS_SWING_MAX_DEG:
        d.append(f"worse gait: swing flexion peaks at {p} deg (> {DIAGNOSIS_SWING_MAX_DEG})")
    if not m["strides"]:
        d.append("no complete prosthetic stride")
    return d
