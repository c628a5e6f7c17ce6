"""What a hip can do for the prosthetic knee in swing: the swing bench.

The prosthetic leg of `VirtualPatient` swings from Winter's toe-off (thigh, knee and their
rates at the data's toe-off) with the hip held still in space (the trunk is pinned: walking at
a steady speed adds no inertial load), the knee on the real tick (`controller.law.step`, Table I
through the SEA, as in a walk) and the hip driven by a torque profile: seven knots, one every
100 ms, linear between them, within the hip's value and rate limits (2 Nm/kg, 30 Nm/kg/s).
CMA-ES (`cma`, the ``train`` extra) searches the knots for a heel strike at ``swing_s``: the
thigh 22 deg flexed, the ankle 0.25 m ahead of the hip and at the floor, at least 0 cm of toe
clearance with up to 3 cm of hip hiking, no hip flexion beyond 40 deg and no retraction behind
-10 deg after 100 ms, and the knee below 8 deg in state 1 (a 4 -> 1 before heel strike).

It answers whether a person *could* extend the prosthetic knee before heel strike under a
control mode, and with which hip torques; it is not a gait. Run::

    python -m controller.sim.patient.swing --mode viscimp --swing-s 0.6 --json
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import mujoco
import numpy as np

from ... import law
from ...law.frames import Command
from ..gait import stride_table
from . import body as B
from .human import HumanParams
from .plant import PatientOptions, VirtualPatient
from .walk import config_for

#: hip torque knots, one every KNOT_S, Nm/kg
N_KNOTS = 7
KNOT_S = 0.1
HS_THIGH_DEG = 22.0
HS_AHEAD_M = 0.25
KNEE_HS_MAX_DEG = 8.0
HIKE_M = 0.03
THIGH_MAX_DEG = 40.0
THIGH_MIN_DEG = -10.0


class SwingBench(VirtualPatient):
    """`VirtualPatient` with the trunk pinned and the prosthetic hip on a given torque."""

    hip_torque_nm = 0.0

    def write(self, command: Command) -> None:
        """The knee through the SEA, the prosthetic hip on `hip_torque_nm`, the trunk held still."""
        q, qd, ctrl = self._q, self._qd, self._ctrl
        ctrl[:] = 0.0
        ctrl[B.A_P_KNEE] = knee_nm = self.knee_torque_nm(command)
        ctrl[B.A_P_HIP] = self.hip_torque_nm
        ctrl[B.A_HIKE] = -50.0
        mujoco.mj_step(self.model, self.data)
        self.measure_knee_torque(knee_nm)
        q[B.Q_X] = q[B.Q_PITCH] = 0.0
        q[B.Q_Z] = 0.3
        qd[B.Q_X] = qd[B.Q_Z] = qd[B.Q_PITCH] = 0.0
        self._t_ns += self._dt_ns


def _toe_off_state() -> tuple[float, float, float, float]:
    """Winter's thigh angle and knee angle (rad) and their rates (rad/s) at toe-off."""
    st = stride_table()
    c = st.columns
    i = round(st.stance_fraction * (len(c["th_t"]) - 1))
    stride_s = st.stride_s
    th, kn = c["th_t"][i] - 0.5 * math.pi, c["th_t"][i] - c["th_s"][i]
    return th, kn, c["dth_t"][i] / stride_s, (c["dth_t"][i] - c["dth_s"][i]) / stride_s


def swing(mode: str, knots_nm_kg, swing_s: float, subject: str = "S1") -> dict[str, np.ndarray]:
    """One swing: channels at 1 kHz (t_s, thigh_deg, knee_deg, gait_state, ankle_z_m, ankle_x_m, hip_nm_kg)."""
    bench = SwingBench(PatientOptions(subject=subject, noise=False, human=HumanParams()))
    tc = law.compile_config(config_for(mode))
    g, M = bench.geometry, bench.mass_kg
    d = bench.data
    th, kn, dth, dkn = _toe_off_state()
    d.qpos[:] = 0.0
    d.qvel[:] = 0.0
    d.qpos[B.Q_Z] = 0.3
    d.qpos[B.Q_P_HIP], d.qpos[B.Q_P_KNEE] = th, kn
    d.qvel[B.Q_P_HIP], d.qvel[B.Q_P_KNEE] = dth, dkn
    d.qpos[B.Q_S_HIP], d.qpos[B.Q_S_KNEE] = -0.3, 0.3
    mujoco.mj_forward(bench.model, d)
    bench._sea.reset(kn)
    bench._pi.reset()
    bench._tau_meas = 0.0
    k = np.clip(np.asarray(knots_nm_kg, float), -bench.options.hip_max_nm_kg, bench.options.hip_max_nm_kg)
    rate = bench.options.hip_rate_nm_kg_s * M * 0.001
    n = round(swing_s * 1000) + 1
    out = {name: np.empty(n) for name in ("t_s", "thigh_deg", "knee_deg", "gait_state", "ankle_z_m", "ankle_x_m",
                                          "hip_nm_kg")}
    f = bench.read()
    st = law.TickState(tc, f.knee_angle_deg, 3)
    prev = 0.0
    for i in range(n):
        t = i * 0.001
        u = min(t / KNOT_S, N_KNOTS - 1 - 1e-9)
        j = int(u)
        tau = M * (k[j] + (u - j) * (k[j + 1] - k[j]))
        prev = tau = max(prev - rate, min(prev + rate, tau))
        bench.hip_torque_nm = tau
        f = bench.read()
        st, cmd = law.step(st, f, tc)
        bench.write(cmd)
        a, b = 0.5 * math.pi + d.qpos[B.Q_P_HIP], d.qpos[B.Q_P_KNEE]
        out["t_s"][i] = t
        out["thigh_deg"][i] = math.degrees(d.qpos[B.Q_P_HIP])
        out["knee_deg"][i] = math.degrees(b)
        out["gait_state"][i] = cmd.gait_state
        out["ankle_z_m"][i] = g.hip_height_m - g.L_t * math.sin(a) - g.L_s * math.sin(a - b)
        out["ankle_x_m"][i] = -g.L_t * math.cos(a) - g.L_s * math.cos(a - b)
        out["hip_nm_kg"][i] = tau / M
    out["ankle_height_m"] = np.array(g.ankle_height_m)
    return out


def cost(ch: dict[str, np.ndarray]) -> float:
    """Distance from a physiological heel strike with the knee extended (0 when met)."""
    knee, st, z, x, thigh = ch["knee_deg"], ch["gait_state"], ch["ankle_z_m"], ch["ankle_x_m"], ch["thigh_deg"]
    ah = float(ch["ankle_height_m"])
    clearance = z[100:-50].min() - (ah - HIKE_M)
    return (max(0.0, knee[-1] - KNEE_HS_MAX_DEG) + (0.0 if st[-1] == 1 else 10.0)
            + (0.0 if (st == 4).any() else 30.0 + max(0.0, 52.0 - knee.max()))
            + 300.0 * max(0.0, -clearance) + 100.0 * max(0.0, HS_AHEAD_M - x[-1]) + 100.0 * max(0.0, z[-1] - ah - 0.02)
            + 3.0 * max(0.0, thigh.max() - THIGH_MAX_DEG) + 3.0 * max(0.0, THIGH_MIN_DEG - thigh[100:].min())
            + 2.0 * abs(thigh[-1] - HS_THIGH_DEG))


def search(mode: str, swing_s: float, evaluations: int = 1500, seed: int = 1) -> dict:
    """CMA-ES over the hip knots; the best swing's summary."""
    import cma

    es = cma.CMAEvolutionStrategy([0.5, 0.3, 0.0, -0.3, -0.5, -0.3, 0.0], 0.5,
                                  {"bounds": [-2.0, 2.0], "popsize": 12, "maxfevals": evaluations, "verbose": -9,
                                   "seed": seed})
    while not es.stop():
        xs = es.ask()
        es.tell(xs, [cost(swing(mode, x, swing_s)) for x in xs])
    best = es.result.xbest
    ch = swing(mode, best, swing_s)
    st = ch["gait_state"]
    i41 = np.flatnonzero((st[1:] == 1) & (st[:-1] == 4))
    return {
        "mode": mode, "swing_s": swing_s, "cost": round(float(es.result.fbest), 2),
        "knee_at_heel_strike_deg": round(float(ch["knee_deg"][-1]), 1),
        "state_at_heel_strike": int(st[-1]),
        "transition_41_s": round(float(ch["t_s"][i41[0] + 1]), 3) if len(i41) else None,
        "knee_peak_deg": round(float(ch["knee_deg"].max()), 1),
        "thigh_peak_deg": round(float(ch["thigh_deg"].max()), 1),
        "hip_knots_nm_kg": [round(float(v), 2) for v in np.clip(best, -2, 2)],
        "hip_peak_nm_kg": round(float(np.abs(ch["hip_nm_kg"]).max()), 2),
        "hip_time_at_limit_pct": round(100.0 * float(np.mean(np.abs(ch["hip_nm_kg"]) >= 1.98)), 1),
        "evaluations": evaluations, "seed": seed,
    }


def main(argv: list[str] | None = None) -> int:
    """Command line: see the module docstring."""
    ap = argparse.ArgumentParser(prog="python -m controller.sim.patient.swing", description=__doc__.split("\n")[0])
    ap.add_argument("--mode", default="viscimp")
    ap.add_argument("--swing-s", type=float, default=0.6, help="time from toe-off to heel strike, s")
    ap.add_argument("--evaluations", type=int, default=1500)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    r = search(a.mode, a.swing_s, a.evaluations, a.seed)
    sys.stdout.write((json.dumps(r) if a.json else "\n".join(f"{k}: {v}" for k, v in r.items())) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
