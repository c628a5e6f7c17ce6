"""``kneetune simulate --plot FILE.png``: how the virtual patient walks, as one picture.

Top: a stick-figure strip of one prosthetic stride (heel strike to heel strike), the body in
its own joint positions at every tenth of the stride, set side by side (the hip's progression
taken out), prosthetic leg orange, sound leg blue, a loaded foot sphere as a dot. Below: the
joint curves of every counted stride (thin) and their mean (thick) against Schwartz 2008's slow
band (grey, mean dashed): sound hip, knee and ankle from the sound heel strike, residual hip and
prosthetic knee from the prosthetic heel strike; the dotted line is the mean toe-off. Conventions
as `controller.sim.patient.gait_measures`. Needs matplotlib (Agg; nothing is shown on screen).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import body as B
from . import gait_measures as G
from .walk import WalkRecord

#: Poses in the strip (0, 10, ..., 100 % of the stride).
STRIP_POSES = 11
_PROSTHETIC, _SOUND = "#d9730d", "#1f5fbf"


def _stride_for_strip(sts: list[G.Stride]) -> G.Stride | None:
    """The counted stride of the second half of the walk nearest the median duration."""
    if not sts:
        return None
    late = sts[len(sts) // 2:] or sts
    med = np.median([s.b - s.a for s in late])
    return min(late, key=lambda s: abs((s.b - s.a) - med))


def _strip(ax, rec: WalkRecord, s: G.Stride | None) -> None:
    g = rec.plant.geometry
    ax.set_aspect("equal")
    ax.axis("off")
    if s is None:
        ax.text(0.5, 0.5, "no counted prosthetic stride", ha="center", va="center", transform=ax.transAxes)
        return
    ticks = np.linspace(s.a, s.b, STRIP_POSES).round().astype(int)
    pos = G.joint_positions(rec.qpos[ticks], g)
    thr = G.CONTACT_BW * g.mass_kg * 9.81 / 4
    gap = 0.5 * g.height_m
    for k, i in enumerate(ticks):
        dx = k * gap - pos["hip"][k, 0]

        def xz(name, k=k, dx=dx):
            return pos[name][k, 0] + dx, pos[name][k, 1]

        ax.plot([k * gap - 0.25 * gap, k * gap + 0.25 * gap], [0, 0], color="0.6", lw=1)
        for side, col in (("s", _SOUND), ("p", _PROSTHETIC)):
            pts = [xz(f"{side}_hip"), xz(f"{side}_knee"), xz(f"{side}_ankle"), xz(f"{side}_heel"),
                   xz(f"{side}_toe"), xz(f"{side}_ankle")]
            ax.plot(*zip(*pts, strict=True), color=col, lw=2.2, solid_capstyle="round")
            for sphere, j in (("heel", B.S_P_HEEL if side == "p" else B.S_S_HEEL),
                              ("toe", B.S_P_TOE if side == "p" else B.S_S_TOE)):
                if rec.touch_n[i, j] > thr:
                    ax.plot(*xz(f"{side}_{sphere}"), "o", color=col, ms=4)
        hip, sh = xz("hip"), xz("shoulder")
        ax.plot([hip[0], sh[0]], [hip[1], sh[1]], color="0.15", lw=3.5, solid_capstyle="round")
        d = np.subtract(sh, hip) / g.L_hat
        ax.add_patch(_circle((sh[0] + 0.12 * g.height_m * d[0] * 0.6, sh[1] + 0.12 * g.height_m * d[1] * 0.6),
                             0.055 * g.height_m))
        ax.text(k * gap, -0.07 * g.height_m, f"{100 * (i - s.a) / (s.b - s.a):.0f} %", ha="center", va="top",
                fontsize=8, color="0.3")
    ax.set_xlim(-0.5 * gap, (STRIP_POSES - 0.5) * gap)
    ax.set_ylim(-0.14 * g.height_m, 1.05 * g.height_m)


def _circle(xy, r):
    from matplotlib.patches import Circle

    return Circle(xy, r, fill=False, color="0.15", lw=2)


def _curves(ax, y_deg: np.ndarray, sts: list[G.Stride], joint: str | None, title: str, color: str) -> float | None:
    pct = np.linspace(0, 100, G.CYCLE_POINTS)
    if joint is not None:
        band = G.normative(joint)
        ax.fill_between(pct, band.minus_sd_deg, band.plus_sd_deg, color="0.85", lw=0,
                        label="Schwartz 2008 slow, +-1 SD")
        ax.plot(pct, band.mean_deg, "--", color="0.45", lw=1.2)
    r = None
    if sts:
        cyc = np.array([G.cycle(y_deg, s) for s in sts])
        for c in cyc[:: max(1, len(cyc) // 25)]:
            ax.plot(pct, c, color=color, lw=0.5, alpha=0.25)
        m = cyc.mean(axis=0)
        ax.plot(pct, m, color=color, lw=2.2)
        ax.axvline(100 * np.mean([(s.off - s.a) / (s.b - s.a) for s in sts]), color=color, ls=":", lw=1.2)
        if joint is not None:
            r = G.pearson(m, G.normative(joint).mean_deg)
    ax.set_title(title + ("" if r is None else f"  (r = {r:.2f})"), fontsize=10)
    ax.set_xlim(0, 100)
    ax.set_xlabel("% of stride", fontsize=8)
    ax.set_ylabel("deg", fontsize=8)
    ax.tick_params(labelsize=8)
    ax.grid(alpha=0.3)
    return r


def _summary(ax, m: dict) -> None:
    ax.axis("off")
    g, h = m.get("gait", {}), m.get("humrac", {})

    def f(v, nd=2):
        return "-" if v is None else f"{v:.{nd}f}"

    sl, st = g.get("step_length_m", {}), g.get("stance_s", {})
    lines = [
        f"speed {f(g.get('speed_m_s'))} m/s, cadence {f(g.get('cadence_spm'), 0)} steps/min",
        f"stride {f(g.get('stride_s'))} s; stance P {f(st.get('prosthetic'))} s, S {f(st.get('sound'))} s",
        f"step length P {f(sl.get('prosthetic'))} m, S {f(sl.get('sound'))} m",
        f"step asymmetry {f(g.get('step_asymmetry'))}",
        f"trunk pitch range {f(g.get('trunk_pitch_range_deg'), 1)} deg",
        f"residual thigh p99 {f(g.get('residual_thigh_flexion_p99_deg'), 1)} deg",
        f"sound thigh peak {f(g.get('sound_thigh_flexion_peak_deg'), 1)} deg",
        f"sound knee swing peak {f(g.get('sound_knee_swing_peak_deg'), 1)} deg",
        f"sound ankle push-off PF {f(g.get('sound_ankle_pushoff_plantarflexion_deg'), 1)} deg",
        f"handrail {f(m.get('handrail_load_pct_bw'), 1)} % BW, at cap {f(g.get('handrail_at_cap_pct'), 0)} %",
        f"falls {m.get('falls')}, stance RMSE {f((m.get('stance_rmse_deg') or {}).get('mean'), 1)} deg",
        f"CLME inputs invalid {f(h.get('reference_invalid_stance_pct'), 0)} % of stance",
    ]
    ax.text(0.0, 1.0, "\n".join(lines), va="top", ha="left", fontsize=8.5, family="monospace", transform=ax.transAxes)


def plot_walk(rec: WalkRecord, metrics: dict, path: str | Path) -> Path:
    """Write the picture of a recorded walk to ``path`` (PNG).

    Parameters
    ----------
    rec : WalkRecord
        From `controller.sim.patient.walk.record_walk`.
    metrics : dict
        Its `controller.sim.patient.walk.walk_metrics` (for the title and the summary).
    path : str or Path

    Returns
    -------
    Path
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = rec.plant.geometry
    hs, to = np.flatnonzero(rec.gait_event == 1), np.flatnonzero(rec.gait_event == 2)
    sp = G.strides(hs, to, rec.fallen)
    s_hs, s_to = G.contact_events(rec.touch_n[:, B.S_S_HEEL] + rec.touch_n[:, B.S_S_TOE], g.mass_kg * 9.81,
                                  in_contact=True)
    ss = G.strides(s_hs, s_to, rec.fallen)
    ang = G.body_angles_deg(rec.qpos)
    fig = plt.figure(figsize=(13, 8.2), dpi=100)
    grid = fig.add_gridspec(3, 3, height_ratios=[1.0, 1, 1], hspace=0.45, wspace=0.25)
    _strip(fig.add_subplot(grid[0, :]), rec, _stride_for_strip(sp))
    _curves(fig.add_subplot(grid[1, 0]), ang["s_hip"], ss, "hip", "sound hip flexion", _SOUND)
    _curves(fig.add_subplot(grid[1, 1]), ang["s_knee"], ss, "knee", "sound knee flexion", _SOUND)
    _curves(fig.add_subplot(grid[1, 2]), ang["s_ankle"], ss, "ankle", "sound ankle dorsiflexion", _SOUND)
    ax = fig.add_subplot(grid[2, 0])
    _curves(ax, ang["p_hip"], sp, "hip", "residual hip flexion", _PROSTHETIC)
    _curves(fig.add_subplot(grid[2, 1]), ang["p_knee"], sp, "knee", "prosthetic knee flexion", _PROSTHETIC)
    _summary(fig.add_subplot(grid[2, 2]), metrics)
    from matplotlib.lines import Line2D

    handles, labels = ax.get_legend_handles_labels()
    handles += [Line2D([], [], color=_PROSTHETIC, lw=2.2), Line2D([], [], color=_SOUND, lw=2.2),
                Line2D([], [], color="0.4", ls=":", lw=1.2)]
    labels = [labels[0], "prosthetic side", "sound side", "mean toe-off"]
    fig.legend(handles, labels, loc="upper right", bbox_to_anchor=(0.99, 0.93), fontsize=8, frameon=False)
    who = metrics.get("subject") or f"{metrics.get('height_m')} m / {metrics.get('mass_kg')} kg"
    fig.suptitle(f"virtual patient {who}, {metrics.get('mode')}, seed {metrics.get('seed')}, "
                 f"{metrics.get('seconds'):g} s at {metrics.get('speed_m_s')} m/s: {len(sp)} prosthetic and "
                 f"{len(ss)} sound strides", fontsize=11)
    path = Path(path)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path
