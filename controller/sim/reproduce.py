"""``kneetune reproduce``: the paper's stance simulations (Sec. III-A), Table II, Fig. 3, Fig. 4.

Runs the same `controller.law.step` as the 1 kHz loop against the stance plant of
`controller.sim.stance` (Fig. 2c, hip loads consistent with the reference by inverse dynamics,
held by the documented hip spring-damper) for:

* unperturbed ViscImp and NeurImp (Table II, row 1; Fig. 3);
* perturbed NeurImp and ViscImp without and with HuMRAC (rows 2, 3; Fig. 4), HuMRAC tracking
  theta_ref = theta_phys with the stance reference model throughout (the paper simulates stance
  only; `controller.law.humrac`, docs/humrac.md); unperturbed with HuMRAC too, reported under
  ``config.humrac`` (it must not track worse than without); over seeds, HuMRAC with eq. 16's
  stance/swing fade as well (``over_seeds.humrac_eq16``).

RMSE is eq. 19 with its typo fixed, sqrt(mean((theta_phys - theta_K)^2)), over the paper's
window, every sample of the simulated stance (``window: "paper"``: ``measured``,
``over_seeds.rows``), and, as our own diagnostic, from heel strike until the reference knee
first exceeds the 2->3 angle of Table I (``"hs_to_20deg"``: ``measured_window``,
``over_seeds.rows_window``).

One perturbation is one seeded draw (`controller.sim.perturbation`; by default the paper's
three 15 Nm sinusoids with a 36 Nm peak), so the perturbed rows are also run over ``n_seeds``
draws (seeds 0 .. n_seeds - 1, default 10) and reported under ``over_seeds`` as mean, SD
(population), minimum and maximum, with the runs in which the FSM left state 2 before the
reference knee passed the 2->3 angle (an early state change: counted, never dropped), the knee
motion the perturbation itself causes, and the perturbation's spectrum. ``plant_consistency``
checks the plant against its reference (`plant_consistency`).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from ..law.params import ControllerConfig, GainSchedule, HumracParams, Limits
from ..units import DEG_PER_RAD
from .perturbation import Perturbation, PerturbationSpec, draw_perturbation
from .stance import HipHold, StanceOptions, StanceResult, simulate_stance

#: Table II and the torque ranges quoted in Sec. III-B2 of the paper.
PAPER = {
    "unperturbed": {"viscimp": 4.23, "neurimp": 4.33},
    "perturbed": {"neurimp": {"off": 5.30, "on": 0.19}, "viscimp": {"off": 7.55, "on": 0.26}},
    "torque_range_nm": {
        "unperturbed_viscimp": None, "unperturbed_neurimp": None,
        "perturbed_neurimp_off": None, "perturbed_neurimp_on": [-85.0, 49.0],
        "perturbed_viscimp_off": [-178.0, 238.0], "perturbed_viscimp_on": [-88.0, 34.0],
    },
}


def simulation_limits() -> Limits:
    """Limits wide enough not to clip the paper's torques (simulation only, never a patient).

    400 Nm saturation, 1e5 Nm/s rate limit, soft walls off and moved to -20/150 deg, so the
    safety layer does not shape the result; the reproduction reports the torques it needed.
    """
    return Limits(torque_max_nm=400.0, torque_rate_max_nm_s=100_000.0, adaptive_torque_max_nm=400.0,
                  knee_min_deg=-20.0, knee_max_deg=150.0, wall_stiffness_nm_deg=0.0, wall_damping_nms_deg=0.0)


#: HuMRAC as in the paper's simulation: theta_ref = theta_phys given in the frame, stance model only,
#: the simulation's adaptation gain (the paper reduced it on the hardware), no effort low-pass.
SIM_HUMRAC = HumracParams(reference="given", phases="stance_only", Gamma=3e5, Gamma_swing=None, gamma_s=0.0,
                          leakage_per_s=0.0)
#: The same with eq. 16 as the paper wrote it: stance and swing models faded over +-2 deg around
#: the transition angles, the incoming estimate reset at each fade.
SIM_HUMRAC_EQ16 = SIM_HUMRAC.model_copy(update={"phases": "stance_swing"})
#: ``--clme``: theta_ref given (theta_phys, the paper's simulation) or the paper's CLME estimate
#: from the sound leg (``mlp_paper``; the sound leg is Winter's, half a stride later).
CLME_REFERENCES = {"given": {"reference": "given"}, "paper": {"reference": "clme", "clme_model": "mlp_paper"}}


def humrac_variants(clme: str = "given") -> tuple[HumracParams, HumracParams]:
    """(stance model throughout, eq. 16) HuMRAC parameters of the simulation for the reference ``clme``."""
    if clme not in CLME_REFERENCES:
        raise ValueError(f"clme must be one of {sorted(CLME_REFERENCES)}, got {clme!r}")
    upd = CLME_REFERENCES[clme]
    return SIM_HUMRAC.model_copy(update=upd), SIM_HUMRAC_EQ16.model_copy(update=upd)


def controller_config(impedance: str, humrac: bool = False,
                      humrac_params: HumracParams = SIM_HUMRAC) -> ControllerConfig:
    """Table I gains x 5 (Sec. III-A1: ``gain_scale``), k_GTO scaled too, simulation limits."""
    return ControllerConfig(schedule=GainSchedule(impedance=impedance), limits=simulation_limits(),
                            gain_scale=5.0, scale_k_gto=True, humrac_enabled=humrac, humrac=humrac_params)


def run_case(opt: StanceOptions, impedance: str, perturbation: Perturbation | None = None,
             humrac: bool = False, humrac_params: HumracParams = SIM_HUMRAC) -> StanceResult:
    """One closed-loop stance with the real tick."""
    from .. import law
    from .gait import stance_reference
    cfg = law.compile_config(controller_config(impedance, humrac, humrac_params))
    ref = stance_reference(opt.duration_s, opt.mass_kg)
    knee0 = (ref.th_t_fn(0.0) - ref.th_s_fn(0.0)) * DEG_PER_RAD
    return simulate_stance(opt, controller=(cfg, law.TickState(cfg, knee0), law.step), perturbation=perturbation)


#: The consistency check's stabilising knee PD about theta_phys (Nm/deg, Nms/deg): the plant is
#: open-loop unstable (the knee buckles at ~ +35 1/s without stiffness), so even exact loads need
#: it; its torque is the measure of inconsistency.
CONSISTENCY_PD = (10.0, 0.1)


def plant_consistency(opt: StanceOptions) -> dict:
    """The plant driven by the reference's own knee moment: how far from theta_phys it ends up.

    The knee moment is Winter's (mass-scaled) plus `CONSISTENCY_PD`; the RMSE (deg) and the PD's
    torque (Nm rms) measure how far loads and reference disagree. Run without the hip spring
    (``rmse_deg``, the headline ``plant_consistency_rmse_deg``), with the hip spring of every
    row (``held``), and both with Winter's measured hip loads (``measured_loads``).
    """
    def one(o: StanceOptions) -> dict:
        r = simulate_stance(o, knee_pd=CONSISTENCY_PD)
        ok = bool(np.isfinite(r.knee_deg).all())
        return {"rmse_deg": _r3(r.rmse_deg()) if ok else None,
                "correction_rms_nm": _r3(float(np.sqrt(np.mean((r.tau_nm - r.tau_phys_nm) ** 2)))) if ok else None,
                "hold_force_rms_n": _r3(float(np.sqrt(np.mean(r.hold_force_n ** 2)))) if ok else None}

    free = opt.model_copy(update={"hip_hold": HipHold(axes="none")})
    out = one(free)
    out["held"] = one(opt)
    out["measured_loads"] = {"free": one(free.model_copy(update={"loads": "measured"})),
                             "held": one(opt.model_copy(update={"loads": "measured"}))}
    out["knee_pd"] = {"k_nm_deg": CONSISTENCY_PD[0], "b_nms_deg": CONSISTENCY_PD[1]}
    out["loads"] = opt.loads
    return out


def _r(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), 2)


def _range(res: StanceResult) -> list[float]:
    return [_r(float(res.tau_total_nm.min())), _r(float(res.tau_total_nm.max()))]


#: Number of perturbation draws of the over-seeds table.
DEFAULT_SEEDS = 10
_IMPS = ("viscimp", "neurimp")


def _stats(xs: list[float]) -> dict:
    a = np.asarray(xs, float)
    return {"mean": _r3(a.mean()), "sd": _r3(a.std()), "min": _r3(a.min()), "max": _r3(a.max())}


def _r3(x: float) -> float | None:
    return None if not math.isfinite(x) else round(float(x), 3)


def _early(res: StanceResult, thr: float) -> bool:
    # the FSM left state 2 (swing flexion or late swing) before the reference knee passed the
    # 2->3 angle: HuMRAC tracking the reference through it enters state 3 on time, not early
    above = np.nonzero(res.ref_deg > thr)[0]
    end = above[0] if above.size else len(res.ref_deg)
    return bool(np.nanmax(res.gait_state[:end]) > 2)


def run_over_seeds(opt: StanceOptions, base: dict[str, StanceResult], n_seeds: int = DEFAULT_SEEDS,
                   spec: PerturbationSpec | None = None, clme: str = "given") -> dict:
    """Table II over ``n_seeds`` perturbation draws (seeds 0 .. n_seeds - 1).

    Parameters
    ----------
    opt : StanceOptions
    base : dict
        The unperturbed results of `run_all` (``unperturbed_<imp>`` and ``unperturbed_<imp>_on``).
    n_seeds : int
    spec : PerturbationSpec, optional
        How the perturbation is drawn (default: the paper's design).
    clme : {"given", "paper"}
        HuMRAC's reference (`humrac_variants`).

    Returns
    -------
    dict
        ``seeds``, ``window`` / ``diagnostic_window`` (the windows of ``rows`` / ``rows_window``),
        ``rows`` and ``rows_window`` (RMSE statistics in deg, see the module docstring),
        ``unperturbed_on`` (HuMRAC on, unperturbed), ``humrac_eq16`` (perturbed, HuMRAC with
        eq. 16's stance/swing fade: statistics, every run, early state changes),
        ``early_state_changes`` (runs in which the FSM left state 2 before the reference passed
        the 2->3 angle, all perturbed rows of ``rows`` together; every such run is kept) and per
        row, ``early_state_change_seeds``, ``perturbation_effect_deg`` (RMS of the perturbed
        minus the unperturbed knee trajectory, deg), ``per_seed_deg`` (every run's RMSE),
        ``spectrum``, and ``paper_comparison``.
    """
    seeds = list(range(n_seeds))
    thr = GainSchedule().state2.exit_theta_deg
    spec = spec or PerturbationSpec()
    hp, hp16 = humrac_variants(clme)
    modes = ("off", "on", "eq16")
    full = {(i, m): [] for i in _IMPS for m in modes}
    window = {(i, m): [] for i in _IMPS for m in modes}
    early = {(i, m): [] for i in _IMPS for m in modes}
    effect = {(i, m): [] for i in _IMPS for m in ("off", "on")}
    tau_peak = {i: [] for i in _IMPS}
    draws = []
    for s in seeds:
        pert = draw_perturbation(s, opt.duration_s, spec, dt_s=opt.dt_s)
        draws.append(pert)
        for imp in _IMPS:
            for mode in modes:
                r = run_case(opt, imp, pert, humrac=mode != "off",
                             humrac_params=hp16 if mode == "eq16" else hp)
                full[imp, mode].append(r.rmse_deg("full", thr))
                window[imp, mode].append(r.rmse_deg("to_threshold", thr))
                if _early(r, thr):
                    early[imp, mode].append(s)
                if mode == "eq16":
                    tau_peak[imp].append(float(np.nanmax(np.abs(r.tau_nm))))
                    continue
                ref = base[f"unperturbed_{imp}" + ("_on" if mode == "on" else "")]
                d = r.knee_deg - ref.knee_deg
                effect[imp, mode].append(float(np.sqrt(np.mean(d * d))))

    def rows(window_name: str, per: dict) -> dict:
        return {
            "unperturbed": {i: _stats([base[f"unperturbed_{i}"].rmse_deg(window_name, thr)]) for i in _IMPS},
            "perturbed": {i: {m: _stats(per[i, m]) for m in ("off", "on")} for i in _IMPS},
        }

    doc = {
        "seeds": seeds,
        "window": "paper", "diagnostic_window": "hs_to_20deg",
        "rows": rows("full", full),
        "rows_window": rows("to_threshold", window),
        "unperturbed_on": {w: {i: _stats([base[f"unperturbed_{i}_on"].rmse_deg(n, thr)]) for i in _IMPS}
                           for w, n in (("rows", "full"), ("rows_window", "to_threshold"))},
        "humrac_eq16": {
            "params": hp16.model_dump(mode="json"),
            "rows": {i: _stats(full[i, "eq16"]) for i in _IMPS},
            "rows_window": {i: _stats(window[i, "eq16"]) for i in _IMPS},
            "stance_only_rows": {i: _stats(full[i, "on"]) for i in _IMPS},
            "per_seed_deg": {i: [_r3(x) for x in full[i, "eq16"]] for i in _IMPS},
            "early_state_change_seeds": {i: early[i, "eq16"] for i in _IMPS},
            "tau_peak_nm": {i: _stats(tau_peak[i]) for i in _IMPS},
        },
        "early_state_changes": int(sum(len(early[i, m]) for i in _IMPS for m in ("off", "on"))),
        "early_state_changes_by_row": {i: {m: len(early[i, m]) for m in ("off", "on")} for i in _IMPS},
        "early_state_change_seeds": {i: {m: early[i, m] for m in ("off", "on")} for i in _IMPS},
        "early_state_change_unperturbed": {i: {m: _early(base[f"unperturbed_{i}" + s_], thr) for m, s_ in
                                               (("off", ""), ("on", "_on"))} for i in _IMPS},
        "perturbation_effect_deg": {i: {m: _stats(effect[i, m]) for m in ("off", "on")} for i in _IMPS},
        "per_seed_deg": {w: {i: {m: [_r3(x) for x in per[i, m]] for m in ("off", "on")} for i in _IMPS}
                         for w, per in (("rows", full), ("rows_window", window))},
        "spectrum": {
            "reading": _SPEC_READING[spec.design],
            "spec": spec.model_dump(mode="json"),
            "band_hz": [round(x, 4) for x in spec.band_for(opt.duration_s)],
            "n_components": len(draws[0].frequencies_hz),
            "frequencies_hz": [round(f, 4) for f in draws[0].frequencies_hz],
            "component_amplitude_nm": _stats([p.amplitude_nm for p in draws]),
            "rms_nm": _stats([p.rms_nm for p in draws]), "peak_nm": spec.peak_nm,
            "per_seed": [p.as_dict() for p in draws],
        },
    }
    doc["paper_comparison"] = _paper_comparison(doc)
    for imp in _IMPS:                     # the rise per draw: each seed against the unperturbed run
        rise = np.asarray(full[imp, "off"]) - base[f"unperturbed_{imp}"].rmse_deg("full", thr)
        doc["paper_comparison"][imp]["perturbation_rise_deg"].update(
            {**{k: v for k, v in _stats(rise).items() if k != "mean"}, "median": _r3(float(np.median(rise))),
             "seeds_raised": int(np.sum(rise > 0))})
    return doc


#: What each perturbation design means, in the JSON (controller/sim/perturbation.py has the reasons).
_SPEC_READING = {
    "paper": "the paper as written: n_components sinusoids of amplitude_nm each, frequencies log-uniform in "
             "band_hz (1/T_stance to 100 Hz) and phases drawn per seed, phases then bisected so that the peak of "
             "|tau_pert| over the stance is exactly peak_nm (controller/sim/perturbation.py)",
    "band": "band-limited multisine: every harmonic of 1/T_stance in band_hz, one amplitude for all components, "
            "phases drawn per seed with crest factor closest to peak/rms, amplitude set so that the peak over the "
            "stance is exactly peak_nm (controller/sim/perturbation.py)",
}


def _paper_comparison(o: dict) -> dict:
    """The paper's effect sizes against the means over seeds (computed, not asserted)."""
    p, rows = PAPER, o["rows"]
    out = {}
    for imp in _IMPS:
        off, on = rows["perturbed"][imp]["off"]["mean"], rows["perturbed"][imp]["on"]["mean"]
        un, un_on = rows["unperturbed"][imp]["mean"], o["unperturbed_on"]["rows"][imp]["mean"]
        paper_off, paper_on = p["perturbed"][imp]["off"], p["perturbed"][imp]["on"]
        ok = None not in (off, on, un, un_on)       # None: a run left the finite range
        out[imp] = {
            "perturbation_rise_deg": {"paper": round(paper_off - p["unperturbed"][imp], 2),
                                      "measured": _r3(off - un) if ok else None},
            "humrac_reduction_pct": {"paper": round(100 * (paper_off - paper_on) / paper_off, 2),
                                     "measured": _r3(100 * (off - on) / off) if ok else None},
            "perturbed_on_minus_unperturbed_on_deg": _r3(on - un_on) if ok else None,
        }
    rise = [out[i]["perturbation_rise_deg"]["measured"] for i in _IMPS]
    out["viscimp_suffers_more"] = {"paper": True, "measured": None if None in rise else bool(rise[0] > rise[1])}
    return out


def run_all(height_m: float = 1.80, mass_kg: float = 85.0, seed: int = 7,
            opt: StanceOptions | None = None, n_seeds: int = DEFAULT_SEEDS,
            spec: PerturbationSpec | None = None, clme: str = "given") -> tuple[dict, dict[str, StanceResult]]:
    """Run every case; return (the JSON document, the raw results by case name).

    ``seed`` is the single-seed view (``measured``, ``measured_window``, the figures);
    ``n_seeds`` > 0 adds ``over_seeds`` (`run_over_seeds`); ``spec``: how perturbations are
    drawn (default: the paper's design); ``clme``: HuMRAC's reference, theta_phys given or the
    paper's CLME estimate (`humrac_variants`; the RMSE is against theta_phys either way).
    """
    opt = opt or StanceOptions(height_m=height_m, mass_kg=mass_kg)
    spec = spec or PerturbationSpec()
    hp = humrac_variants(clme)[0]
    pert = draw_perturbation(seed, opt.duration_s, spec, dt_s=opt.dt_s)
    res = {
        "unperturbed_viscimp": run_case(opt, "viscimp"),
        "unperturbed_neurimp": run_case(opt, "neurimp"),
        "perturbed_neurimp_off": run_case(opt, "neurimp", pert),
        "perturbed_viscimp_off": run_case(opt, "viscimp", pert),
        "perturbed_neurimp_on": run_case(opt, "neurimp", pert, humrac=True, humrac_params=hp),
        "perturbed_viscimp_on": run_case(opt, "viscimp", pert, humrac=True, humrac_params=hp),
        "unperturbed_viscimp_on": run_case(opt, "viscimp", humrac=True, humrac_params=hp),
        "unperturbed_neurimp_on": run_case(opt, "neurimp", humrac=True, humrac_params=hp),
    }
    thr = GainSchedule().state2.exit_theta_deg

    def table(window: str) -> dict:
        def rm(name):
            return _r(res[name].rmse_deg(window, thr))
        return {
            "unperturbed": {"viscimp": rm("unperturbed_viscimp"), "neurimp": rm("unperturbed_neurimp")},
            "perturbed": {"neurimp": {"off": rm("perturbed_neurimp_off"), "on": rm("perturbed_neurimp_on")},
                          "viscimp": {"off": rm("perturbed_viscimp_off"), "on": rm("perturbed_viscimp_on")}},
            "torque_range_nm": {k: (_range(res[k]) if k in res else None) for k in PAPER["torque_range_nm"]},
        }

    consistency = plant_consistency(opt)
    doc = {
        "paper": PAPER,
        "window": "paper",
        "diagnostic_window": "hs_to_20deg",
        "measured": table("full"),
        "measured_window": table("to_threshold"),
        "plant_consistency_rmse_deg": consistency["rmse_deg"],
        "plant_consistency": consistency,
        "perturbation": {"reading": _SPEC_READING[spec.design], "spec": spec.model_dump(mode="json"),
                         "band_hz": [round(x, 4) for x in spec.band_for(opt.duration_s)], "draw": pert.as_dict()},
        "config": {
            "subject": {"height_m": opt.height_m, "mass_kg": opt.mass_kg, "geometry": opt.geometry},
            "stance_duration_s": opt.duration_s,
            "integrator": f"classical RK4, fixed step {opt.dt_s * 1e3:g} ms, controller torque zero-order hold",
            "plant": "Fig. 2c: double inverted pendulum on a fixed ankle pivot, feed-forward hip loads, stance "
                     "time-normalised; " + _LOADS[opt.loads],
            "loads": opt.loads,
            "hip_hold": opt.hip_hold.model_dump(),
            "ankle_moment": opt.ankle_moment, "ankle_motion": opt.ankle_motion,
            "reference": {"a3": "Winter A.3 theta_thigh - theta_leg", "a4": "Winter A.4 knee angle"}[opt.reference],
            "gain_scale": 5.0, "scale_k_gto": True,
            "limits": {**simulation_limits().model_dump(),
                       "note": "simulation limits, wide enough not to clip the paper's torques"},
            "rmse": "eq. 19 (typo fixed): sqrt(mean((theta_phys - theta_K)^2)), every 1 ms sample",
            "window": "measured (window 'paper'): every sample of the simulated stance, as eq. 19 over all N "
                      f"samples; measured_window ('hs_to_20deg', ours, a diagnostic): heel strike until the "
                      f"reference knee first exceeds {thr:g} deg (Table I 2->3 angle)",
            "perturbation": pert.as_dict(),
            "humrac": {
                "params": hp.model_dump(mode="json"),
                "clme": clme,
                "note": "theta_ref = theta_phys (A.3) given in the frame with its derivative; stance reference "
                        "model (Fig. 2b, 1.80 m / 85 kg whatever the simulated subject) throughout; tau_a = "
                        "-k_u^T x with eq. 14 as printed; eq. 15 solved for the shifted A (docs/humrac.md)",
                "unperturbed_on": {"full": {i: _r(res[f"unperturbed_{i}_on"].rmse_deg("full", thr))
                                            for i in ("viscimp", "neurimp")},
                                   "window": {i: _r(res[f"unperturbed_{i}_on"].rmse_deg("to_threshold", thr))
                                              for i in ("viscimp", "neurimp")}},
            },
            "full_stance_limit": _full_stance_note(res, thr),
            "paper_window_bound_deg": _r3(paper_window_bound_deg(res["unperturbed_viscimp"].ref_deg, thr)),
            "data": "Winter (2009) Appendix A, Tables A.3-A.5 (controller/sim/data/PROVENANCE.md)",
        },
    }
    if n_seeds > 0:
        doc["over_seeds"] = run_over_seeds(opt, res, n_seeds, spec, clme)
    return doc, res


_LOADS = {
    "inverse_dynamics": "vertical hip force and knee moment Winter A.5 scaled by body mass, horizontal hip force "
                        "and hip moment by inverse dynamics of the reference on this plant (consistent with it)",
    "measured": "Winter A.5 hip force and moment scaled by body mass (not consistent with the stretched reference)",
}


def _full_stance_note(res: dict[str, StanceResult], thr: float) -> str:
    """What limits the full-stance RMSE, with the numbers of this run."""
    g2 = GainSchedule().state2
    parts = []
    for imp in ("viscimp", "neurimp"):
        r = res[f"unperturbed_{imp}"]
        i = int(np.argmax(r.ref_deg > thr))
        e = r.ref_deg[i:] - r.knee_deg[i:]
        parts.append(f"{imp}: after the reference passes {thr:g} deg (last {100 * (1 - i / len(r.t_s)):.0f} % of "
                     f"stance) RMSE {np.sqrt(np.mean(e * e)):.1f} deg, knee at toe-off {r.knee_deg[-1]:.1f} vs "
                     f"reference {r.ref_deg[-1]:.1f} deg, FSM states {sorted({int(s) for s in r.gait_state})}")
    k2 = 5.0 * g2.K
    return ("Late stance stays in state 2 (set-point {:g} deg, K x5 = {:.1f} Nm/deg): holding the reference's "
            "toe-off flexion would need about {:.0f} Nm of extra flexion torque, so the knee cannot follow the "
            "pre-swing flexion; a knee that never passes the 2->3 angle cannot have a paper-window RMSE below "
            "{:.2f} deg (paper_window_bound_deg); ".format(
                g2.theta_set_deg, k2, k2 * (res['unperturbed_viscimp'].ref_deg[-1] - g2.theta_set_deg),
                paper_window_bound_deg(res['unperturbed_viscimp'].ref_deg, thr))
            + "; ".join(parts))


def paper_window_bound_deg(ref_deg: np.ndarray, thr_deg: float) -> float:
    """Lowest paper-window RMSE (deg) of any knee that stays at or below ``thr_deg``.

    The knee of a run without an early state change never exceeds the 2->3 angle (above it the
    FSM enters state 3), so its error is at least max(0, theta_phys - thr) at every sample.
    """
    gap = np.maximum(0.0, np.asarray(ref_deg) - thr_deg)
    return float(np.sqrt(np.mean(gap * gap)))


def format_table(doc: dict) -> str:
    """Table II analogue, side by side with the paper."""
    p, m, w = doc["paper"], doc["measured"], doc["measured_window"]

    def f(x):
        return "   --  " if x is None else f"{x:7.2f}"

    def delta(a, b):
        return "   --  " if a is None or b is None else f"{100 * (b - a) / a:+7.2f}"

    lines = ["Table II analogue: RMSE theta_phys vs theta_K, deg (paper | the paper's window, all of the simulated "
             "stance | ours, heel strike to the 2->3 angle, a diagnostic)",
             f"{'simulation':34s} {'paper':>7s} {'paper':>7s} {'HS-20deg':>8s}"]
    for imp, label in (("viscimp", "ViscImp"), ("neurimp", "NeurImp")):
        lines.append(f"{'unperturbed ' + label:34s} {f(p['unperturbed'][imp])} {f(m['unperturbed'][imp])} "
                     f"{f(w['unperturbed'][imp])}")
    lines.append(f"{'unperturbed delta % (Neur vs Visc)':34s} "
                 f"{delta(p['unperturbed']['viscimp'], p['unperturbed']['neurimp'])} "
                 f"{delta(m['unperturbed']['viscimp'], m['unperturbed']['neurimp'])} "
                 f"{delta(w['unperturbed']['viscimp'], w['unperturbed']['neurimp'])}")
    for imp, label in (("neurimp", "NeurImp"), ("viscimp", "ViscImp")):
        for mode, suffix in (("off", ""), ("on", " + HuMRAC")):
            lines.append(f"{'perturbed ' + label + suffix:34s} {f(p['perturbed'][imp][mode])} "
                         f"{f(m['perturbed'][imp][mode])} {f(w['perturbed'][imp][mode])}")
        lines.append(f"{'perturbed delta % (HuMRAC)':34s} "
                     f"{delta(p['perturbed'][imp]['off'], p['perturbed'][imp]['on'])} "
                     f"{delta(m['perturbed'][imp]['off'], m['perturbed'][imp]['on'])} "
                     f"{delta(w['perturbed'][imp]['off'], w['perturbed'][imp]['on'])}")
    lines.append("")
    lines.append("Knee torque range tau_K (incl. perturbation), Nm: paper | measured")
    for k, v in m["torque_range_nm"].items():
        pv = p["torque_range_nm"][k]
        ps = "     --     " if pv is None else f"{pv[0]:6.0f}..{pv[1]:<4.0f}"
        ms = "     --     " if v is None else f"{v[0]:6.0f}..{v[1]:<4.0f}"
        lines.append(f"  {k:24s} {ps} | {ms}")
    pe = doc["config"]["perturbation"]
    c = doc["plant_consistency"]
    lines.append("")
    lines.append(f"perturbation ({pe['design']}): seed {pe['seed']}, f = {pe['frequencies_hz']} Hz, phases = "
                 f"{pe['phases_rad']} rad, amplitude {pe['amplitude_nm']} Nm each, peak {pe['peak_nm']:g} Nm")
    lines.append(f"plant consistency (loads {c['loads']}; reference knee moment + {c['knee_pd']['k_nm_deg']:g} Nm/deg "
                 f"PD, no hip spring): {c['rmse_deg']} deg from theta_phys, PD {c['correction_rms_nm']} Nm rms "
                 f"(Winter's measured loads: {c['measured_loads']['free']['rmse_deg']} deg, "
                 f"{c['measured_loads']['free']['correction_rms_nm']} Nm rms)")
    lines.append("no knee that stays below the 2->3 angle can do better than "
                 f"{doc['config']['paper_window_bound_deg']} deg over the paper's window (paper_window_bound_deg)")
    lines.append("limits: simulation limits (400 Nm, 1e5 Nm/s, walls off), wide enough not to clip the paper's torques")
    if "over_seeds" in doc:
        lines += ["", *format_over_seeds(doc["over_seeds"])]
    return "\n".join(lines)


def format_over_seeds(o: dict) -> list[str]:
    """The over-seeds table: mean +- SD [min, max] per row, full stance and window."""
    p = PAPER

    def s(x):
        if None in x.values():
            return f"{'-- (a run diverged)':34s}"
        return f"{x['mean']:6.2f} +- {x['sd']:4.2f} [{x['min']:6.2f}, {x['max']:6.2f}]"

    def n(x, fmt):
        return "--" if x is None else format(x, fmt)

    sp = o["spectrum"]
    lines = [f"Table II over {len(o['seeds'])} perturbation draws (seeds {o['seeds'][0]}-{o['seeds'][-1]}): "
             "RMSE deg, mean +- SD [min, max]",
             f"{'simulation':28s} {'paper':>6s}  {'paper window':34s}  {'HS-20deg (ours)':34s}"]
    for imp, label in (("viscimp", "ViscImp"), ("neurimp", "NeurImp")):
        lines.append(f"{'unperturbed ' + label:28s} {p['unperturbed'][imp]:6.2f}  {s(o['rows']['unperturbed'][imp])}  "
                     f"{s(o['rows_window']['unperturbed'][imp])}")
    for imp, label in (("neurimp", "NeurImp"), ("viscimp", "ViscImp")):
        for mode, suffix in (("off", ""), ("on", " + HuMRAC")):
            lines.append(f"{'perturbed ' + label + suffix:28s} {p['perturbed'][imp][mode]:6.2f}  "
                         f"{s(o['rows']['perturbed'][imp][mode])}  {s(o['rows_window']['perturbed'][imp][mode])}")
    for imp, label in (("viscimp", "ViscImp"), ("neurimp", "NeurImp")):
        lines.append(f"{'unperturbed ' + label + ' + HuMRAC':28s} {'--':>6s}  {s(o['unperturbed_on']['rows'][imp])}  "
                     f"{s(o['unperturbed_on']['rows_window'][imp])}")
    eq = o["humrac_eq16"]
    for imp, label in (("viscimp", "ViscImp"), ("neurimp", "NeurImp")):
        lines.append(f"{'perturbed ' + label + ' + eq.16':28s} {'--':>6s}  {s(eq['rows'][imp])}  "
                     f"{s(eq['rows_window'][imp])}")
    n_runs = 4 * len(o["seeds"])
    lines.append("early FSM state changes (left state 2 before the reference passed the 2->3 angle; kept in "
                 f"the rows): {o['early_state_changes']} of {n_runs} perturbed runs, seeds "
                 f"{o['early_state_change_seeds']}")
    for imp in ("viscimp", "neurimp"):
        c = o["paper_comparison"][imp]
        e = o["perturbation_effect_deg"][imp]["off"]
        ri = c["perturbation_rise_deg"]
        lines.append(f"{imp}: perturbation raises RMSE by {n(ri['measured'], '+.2f')} +- {n(ri.get('sd'), '.2f')} "
                     f"deg (median {n(ri.get('median'), '+.2f')}, raised in {ri.get('seeds_raised')} of "
                     f"{len(o['seeds'])} draws; paper {ri['paper']:+.2f}); knee moved {n(e['mean'], '.2f')} deg rms "
                     f"by it; HuMRAC {n(c['humrac_reduction_pct']['measured'], '.1f')} % "
                     f"(paper {c['humrac_reduction_pct']['paper']:.1f} %); perturbed-on minus unperturbed-on "
                     f"{n(c['perturbed_on_minus_unperturbed_on_deg'], '+.3f')} deg")
    ca = sp["component_amplitude_nm"]
    what = "sinusoids drawn per seed" if sp["spec"]["design"] == "paper" else "harmonics of 1/T"
    lines.append(f"perturbation ({sp['spec']['design']}): {sp['n_components']} {what} in {sp['band_hz'][0]:g}-"
                 f"{sp['band_hz'][1]:g} Hz, each {ca['mean']:.2f} Nm (range {ca['min']:.2f}-{ca['max']:.2f}), "
                 f"RMS {sp['rms_nm']['mean']:.2f} Nm, peak {sp['peak_nm']:g} Nm")
    return lines


def write_figures(res: dict[str, StanceResult], out: Path, perturbation: dict | None = None) -> list[Path]:
    """Fig. 3 and Fig. 4 analogues as PNG and SVG in ``out``.

    ``perturbation``: the draw's `Perturbation.as_dict`, for its components (else an FFT of tau_pert).
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    written = []
    u_v, u_n = res["unperturbed_viscimp"], res["unperturbed_neurimp"]
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    ax.plot(u_v.t_s, u_v.ref_deg, "k--", label=r"$\theta_{phys}$ (Winter A.3)")
    ax.plot(u_v.t_s, u_v.ref_a4_deg, ":", color="0.5", label=r"$\theta_{phys}$ (Winter A.4)")
    ax.plot(u_v.t_s, u_v.knee_deg, color="0.35", label=f"ViscImp ({u_v.rmse_deg():.2f} deg)")
    ax.plot(u_n.t_s, u_n.knee_deg, color="0.7", label=f"NeurImp ({u_n.rmse_deg():.2f} deg)")
    i = int(np.argmax(u_v.ref_deg > GainSchedule().state2.exit_theta_deg))
    ax.axvline(u_v.t_s[i], color="0.6", lw=0.8, ls="-.")
    ax.text(u_v.t_s[i], 0.98, "end of our diagnostic \nwindow (ref. > 2->3 angle) ", fontsize=7, color="0.4",
            transform=ax.get_xaxis_transform(), va="top", ha="right")
    ax.set_xlabel("time since heel strike (s)")
    ax.set_ylabel(r"knee angle $\theta_K$ (deg, flexion +)")
    ax.set_title("Fig. 3 analogue: unperturbed stance, gains x5")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    for ext in ("png", "svg"):
        p = out / f"fig3_unperturbed_stance.{ext}"
        fig.savefig(p, dpi=150)
        written.append(p)
    plt.close(fig)

    fig, axs = plt.subplots(4, 2, figsize=(10, 10.5))
    p_n, p_v = res["perturbed_neurimp_off"], res["perturbed_viscimp_off"]
    a = axs[0, 0]
    a.plot(p_n.t_s, p_n.ref_deg, "k--", label=r"$\theta_{ref}=\theta_{phys}$")
    a.plot(p_n.t_s, p_n.knee_deg, color="0.7", label=f"NeurImp ({p_n.rmse_deg():.2f} deg)")
    a.plot(p_v.t_s, p_v.knee_deg, color="0.35", label=f"ViscImp ({p_v.rmse_deg():.2f} deg)")
    a.set_ylabel("knee angle (deg)")
    a.set_title("perturbed, without HuMRAC")
    a.legend(fontsize=8)
    for row, r_, name in ((1, p_n, "NeurImp"), (2, p_v, "ViscImp")):
        a = axs[row, 0]
        a.plot(r_.t_s, r_.tau_total_nm, color="0.3", label=r"$\tau_K$ " + name)
        a.plot(r_.t_s, r_.tau_phys_nm, "k--", label=r"$\tau_{ref}=\tau_{phys}$")
        a.plot(r_.t_s, r_.tau_pert_nm, color="tab:red", lw=0.6, label=r"$\tau_{pert}$")
        a.set_ylabel("knee moment (Nm, flexion +)")
        a.legend(fontsize=8)
    h_n, h_v = res["perturbed_neurimp_on"], res["perturbed_viscimp_on"]
    a = axs[0, 1]
    a.plot(h_n.t_s, h_n.ref_deg, "k--", label=r"$\theta_{ref}=\theta_{phys}$")
    a.plot(h_n.t_s, h_n.knee_deg, color="0.7", label=f"NeurImp + HuMRAC ({h_n.rmse_deg():.2f} deg)")
    a.plot(h_v.t_s, h_v.knee_deg, color="0.35", label=f"ViscImp + HuMRAC ({h_v.rmse_deg():.2f} deg)")
    a.legend(fontsize=8)
    for row, r_, name in ((1, h_n, "NeurImp + HuMRAC"), (2, h_v, "ViscImp + HuMRAC")):
        a = axs[row, 1]
        a.plot(r_.t_s, r_.tau_total_nm, color="0.3", label=r"$\tau_K$ " + name)
        a.plot(r_.t_s, r_.tau_phys_nm, "k--", label=r"$\tau_{ref}=\tau_{phys}$")
        a.plot(r_.t_s, r_.tau_pert_nm, color="tab:red", lw=0.6, label=r"$\tau_{pert}$")
        a.legend(fontsize=8)
    axs[0, 1].set_title("perturbed, with HuMRAC")
    pert = res["perturbed_neurimp_off"]
    a = axs[3, 0]
    a.plot(pert.t_s, pert.tau_pert_nm, color="tab:red", lw=0.6)
    a.set_ylabel(r"$\tau_{pert}$ (Nm)")
    a.set_xlabel("time since heel strike (s)")
    a = axs[3, 1]
    if perturbation is not None:                       # the components as defined (no leakage)
        f = np.asarray(perturbation["frequencies_hz"])
        a.stem(f, np.full(f.size, perturbation["amplitude_nm"]), linefmt="tab:red", markerfmt="o", basefmt="0.6")
        a.set_xscale("log")
        a.set_xlim(0.5, 150)
    else:
        n = len(pert.tau_pert_nm) - 1
        amp = 2 * np.abs(np.fft.rfft(pert.tau_pert_nm[:n])) / n
        f = np.fft.rfftfreq(n, pert.t_s[1] - pert.t_s[0])
        a.stem(f[f <= 105], amp[f <= 105], linefmt="tab:red", markerfmt=" ", basefmt="0.6")
    a.set_xlabel("frequency (Hz)")
    a.set_ylabel("amplitude (Nm)")
    a.set_title(r"components of $\tau_{pert}$", fontsize=9)
    for a in axs.flat:
        a.grid(alpha=0.3)
    for r_ in range(3):
        for c_ in range(2):
            axs[r_, c_].sharex(axs[3, 0])
    axs[2, 0].set_xlabel("time since heel strike (s)")
    axs[2, 1].set_xlabel("time since heel strike (s)")
    fig.suptitle("Fig. 4 analogue: perturbed stance")
    fig.tight_layout()
    for ext in ("png", "svg"):
        p = out / f"fig4_perturbed_stance.{ext}"
        fig.savefig(p, dpi=150)
        written.append(p)
    plt.close(fig)
    return written


def main(args) -> int:
    """Entry point of ``kneetune reproduce`` (args: json, out, height, mass, seed, seeds,
    perturbation, loads, clme)."""
    n_seeds = args.seeds
    if n_seeds < 0 or n_seeds > 1000:
        sys.stderr.write(f"error: --seeds must be 0..1000, got {n_seeds}\n")
        return 2
    try:
        opt = StanceOptions(height_m=args.height, mass_kg=args.mass, loads=args.loads)
        spec = PerturbationSpec(design=args.perturbation)
    except ValueError as exc:
        sys.stderr.write(f"error: {exc}\n")
        return 2
    doc, res = run_all(args.height, args.mass, args.seed, opt=opt, n_seeds=n_seeds, spec=spec,
                       clme=args.clme)
    if args.out:
        write_figures(res, Path(args.out), doc["perturbation"]["draw"])
    if args.json:
        sys.stdout.write(json.dumps(doc, indent=2) + "\n")
    else:
        sys.stdout.write(format_table(doc) + "\n")
        if args.out:
            sys.stdout.write(f"figures written to {args.out}\n")
    return 0
