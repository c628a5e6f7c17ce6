"""`VirtualPatient`: a closed-loop transfemoral amputee on MuJoCo, as a `controller.runtime.plant.Plant`.

Each ``write`` advances the body by 1 ms: the commanded knee torque reaches the prosthetic
knee through the ANGELAA series-elastic actuator under its PI torque loop
(`controller.sea.SeriesElasticActuator`, `controller.sea.TorqueLoopPI`,
sub-stepped at 250 us with the one-tick current delay, as the emulated board does) or as an
ideal torque source; the human controller (`controller.sim.patient.human`) drives hips, sound
knee and ankle, the hip hike and the handrails; MuJoCo integrates (1 ms, implicitfast).

A fall (hip below ``fall_hip_fraction`` of its standing height, trunk pitch beyond
``fall_pitch_deg``, or any contact that is not a foot sphere) is counted in `falls`; the body
then holds still for ``fall_pause_s`` (`fallen` is True, frames keep coming) and is set back at
its start pose, walking speed, prosthetic heel on the ground.
"""

from __future__ import annotations

import json
import math
from functools import cache
from importlib import resources
from typing import Literal

import mujoco
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from ...law.frames import Command, DriveMode, SensorFrame
from ...sea import SeriesElasticActuator, TorqueLoopPI, default_actuator, default_torque_loop
from ..gait import stride_table
from ..noise import SensorNoise
from . import body as B
from . import human as H

_R2D = 180.0 / math.pi
_TORQUE = int(DriveMode.TORQUE)
_PASSIVE = int(DriveMode.PASSIVE_DAMPING)

#: The paper's subjects (Sec. IV-A): height m, mass kg.
SUBJECTS: dict[str, tuple[float, float]] = {"S1": (1.78, 85.0), "S2": (1.78, 60.0), "A": (1.86, 75.0)}


class PatientOptions(BaseModel):
    """Who walks, how, and the physics around them (units in the names)."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    subject: Literal["S1", "S2", "A"] | None = Field(
        default="S1", description="a subject of Sec. IV-A (S1 1.78 m / 85 kg, S2 1.78 / 60, A 1.86 / 75)")
    height_m: float | None = Field(default=None, ge=1.4, le=2.1, description="body height, m (overrides the subject)")
    mass_kg: float | None = Field(default=None, ge=40, le=150, description="body mass, kg (overrides the subject)")
    seed: int = Field(default=0, ge=0, description="seed of stride variability and sensor noise")
    speed_m_s: float = Field(default=0.75, ge=0.4, le=1.4, description="treadmill speed, m/s (paper: 2.7 km/h)")
    actuator: Literal["sea", "ideal"] = Field(
        default="sea", description="knee torque through the ANGELAA SEA + PI loop, or an ideal torque source")
    noise: bool = Field(default=True, description="sensor noise on the frame and stride-to-stride variability")
    noise_angle_deg: float = Field(default=0.2, ge=0, le=5, description="sensor noise on angles, deg (1 sd)")
    noise_rate_deg_s: float = Field(default=2.0, ge=0, le=50, description="sensor noise on rates, deg/s (1 sd)")
    prosthesis_shank_kg: float = Field(default=2.6, gt=0.5, le=8, description="prosthetic shank mass, kg")
    prosthesis_shank_com_m: float = Field(default=0.20, gt=0.05, le=0.45, description="its COM below the knee, m")
    prosthesis_shank_inertia_kgm2: float = Field(default=0.04, gt=0.001, le=0.5, description="about its COM, kg m^2")
    prosthesis_foot_kg: float = Field(default=0.9, gt=0.2, le=3, description="prosthetic foot mass, kg")
    prosthetic_ankle_nm_rad: float = Field(default=500.0, ge=50, le=3e3, description="prosthetic ankle, Nm/rad")
    prosthetic_ankle_nms_rad: float = Field(default=5.0, ge=0, le=100, description="its damping, Nms/rad")
    prosthetic_ankle_rest_deg: float = Field(default=5.0, ge=-10, le=15,
                                             description="foot's rest angle to the shank, deg (dorsiflexion +)")
    knee_stop_min_deg: float = Field(default=-5.0, ge=-15, le=5, description="mechanical hyperextension stop, deg")
    knee_stop_max_deg: float = Field(default=120.0, ge=90, le=150, description="mechanical flexion stop, deg")
    hike_max_m: float = Field(default=0.05, ge=0, le=0.06, description="largest hip hike of the prosthetic side, m")
    hip_max_nm_kg: float = Field(default=2.0, gt=0, le=4, description="hip torque limit, Nm/kg")
    hip_rate_nm_kg_s: float = Field(default=30.0, gt=0, le=200, description="hip torque rate limit, Nm/kg/s")
    knee_max_nm_kg: float = Field(default=1.5, gt=0, le=4, description="sound knee torque limit, Nm/kg")
    ankle_max_nm_kg: float = Field(default=2.0, gt=0, le=4, description="sound ankle torque limit, Nm/kg")
    fall_hip_fraction: float = Field(default=0.7, gt=0.3, lt=1, description="fall: hip below this share of standing, -")
    fall_pitch_deg: float = Field(default=50.0, gt=10, le=90, description="fall: trunk pitch beyond this, deg")
    fall_pause_s: float = Field(default=1.0, ge=0.01, le=10, description="pause after a fall before the reset, s")
    human: H.HumanParams | None = Field(default=None, description="human controller (None: the shipped parameters)")
    provide_reference: bool = Field(default=True, description="put theta_phys (Winter, at the gait phase) in the frame")

    @model_validator(mode="after")
    def _check(self) -> PatientOptions:
        if self.subject is None and (self.height_m is None or self.mass_kg is None):
            raise ValueError("without a subject give both height_m and mass_kg")
        return self

    @property
    def body_height_m(self) -> float:
        """Height in use, m."""
        return self.height_m if self.height_m is not None else SUBJECTS[self.subject][0]

    @property
    def body_mass_kg(self) -> float:
        """Mass in use, kg."""
        return self.mass_kg if self.mass_kg is not None else SUBJECTS[self.subject][1]


@cache
def shipped_params() -> dict:
    """The shipped human parameters and their provenance (``human_params.json``)."""
    text = resources.files("controller.sim.patient").joinpath("human_params.json").read_text()
    return json.loads(text)


def _shipped_human() -> H.HumanParams:
    return H.HumanParams(**shipped_params()["params"])


@cache
def _knee_reference() -> tuple[list[float], list[float], float]:
    st = stride_table()
    c = st.columns
    return ((c["th_t"] - c["th_s"]).tolist(), (c["dth_t"] - c["dth_s"]).tolist(), st.stance_fraction)


class VirtualPatient:
    """A transfemoral amputee who walks on the prosthesis (a `controller.runtime.plant.Plant`).

    Parameters
    ----------
    options : PatientOptions, optional
    """

    kind = "sim"

    def __init__(self, options: PatientOptions | None = None):
        self.options = o = options or PatientOptions()
        self.height_m, self.mass_kg = o.body_height_m, o.body_mass_kg
        self.geometry = g = B.geometry(self.height_m, self.mass_kg, o.prosthesis_shank_kg, o.prosthesis_shank_com_m,
                                       o.prosthesis_shank_inertia_kgm2, o.prosthesis_foot_kg)
        self.model = mujoco.MjModel.from_xml_string(B.mjcf(
            g, knee_stop_min_deg=o.knee_stop_min_deg, knee_stop_max_deg=o.knee_stop_max_deg,
            prosthetic_ankle_nm_rad=o.prosthetic_ankle_nm_rad, prosthetic_ankle_nms_rad=o.prosthetic_ankle_nms_rad,
            hike_max_m=o.hike_max_m, prosthetic_ankle_rest_deg=o.prosthetic_ankle_rest_deg))
        self.data = mujoco.MjData(self.model)
        d = self.data
        self._q, self._qd, self._touch, self._ctrl = d.qpos, d.qvel, d.sensordata, d.ctrl
        self._trunk_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "trunk")
        self._frc = d.xfrc_applied[self._trunk_id]
        self.human = o.human or _shipped_human()
        P = np.zeros(H.P_SIZE)
        P[H.P_M], P[H.P_LT], P[H.P_LS], P[H.P_HIP_H] = self.mass_kg, g.L_t, g.L_s, g.hip_height_m
        P[H.P_V_DES], P[H.P_DT] = o.speed_m_s, self.model.opt.timestep
        P[H.P_HIP_MAX], P[H.P_HIP_RATE] = o.hip_max_nm_kg, o.hip_rate_nm_kg_s
        P[H.P_KNEE_MAX], P[H.P_ANKLE_MAX] = o.knee_max_nm_kg, o.ankle_max_nm_kg
        # the hike is a stiff servo (30 body weights per m, 0.3 BW s/m): the joint's range bounds it
        P[H.P_HIKE_K], P[H.P_HIKE_B] = 30.0 * self.mass_kg * 9.81, 0.3 * self.mass_kg * 9.81
        H.fill_params(P, self.human)
        if not o.noise:
            P[H.H_SD] = 0.0
        self._P = P
        self._S = np.zeros(H.S_SIZE)
        self._frame = SensorFrame()
        self._dt_ns = round(self.model.opt.timestep * 1e9)
        self._ref, self._dref, self._sigma_w = _knee_reference()
        self._n_ref = len(self._ref) - 1
        act = default_actuator()
        self._b_pd = 0.01      # shorted-winding damping of the emulated board, A s/rad
        # the same damper at the joint, for the ideal source: k_t N (b_pd N), Nms/rad
        self._b_pd_nms_rad = act.torque_constant_nm_a * act.gear_ratio ** 2 * self._b_pd
        if o.actuator == "sea":
            self._sea = SeriesElasticActuator(act)
            self._pi = TorqueLoopPI(default_torque_loop(), act)
        else:
            self._sea = None
        self._pose0 = self._start_pose()
        self.falls = 0
        self.reset()
        self._t_ns = 0

    # -- setup ------------------------------------------------------------------------------
    def _start_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Prosthetic heel strike: prosthetic leg forward, sound leg behind, at walking speed."""
        m, d = self.model, self.data
        q = np.zeros(B.NQ)
        q[B.Q_PITCH] = -self.human.lean
        q[B.Q_P_HIP], q[B.Q_P_KNEE], q[B.Q_P_ANKLE] = 0.30 + self.human.lean, 0.03, 0.0
        q[B.Q_S_HIP], q[B.Q_S_KNEE], q[B.Q_S_ANKLE] = -0.20 + self.human.lean, 0.15, -0.1
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        feet = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in ("p_heel", "p_toe", "s_heel", "s_toe")]
        low = min(d.geom_xpos[i][2] - m.geom_size[i][0] for i in feet)
        q[B.Q_Z] = -low + 0.002
        qd = np.zeros(B.NQ)
        qd[B.Q_X] = self.options.speed_m_s
        return q, qd

    def reset(self) -> None:
        """Back to the start pose (prosthetic heel strike at walking speed); seeds re-drawn."""
        self._t_s = 0.0
        self._stand()
        self.falls = 0
        #: falls by what detected them: "hip low", "trunk pitch", "contact" (a non-foot contact)
        self.fall_reasons: dict[str, int] = {}
        o = self.options
        rng = np.random.default_rng(o.seed)
        self._rn = rng.standard_normal(4096)
        self._noise_on = o.noise and (o.noise_angle_deg > 0 or o.noise_rate_deg_s > 0)
        self._sensor_noise = SensorNoise(rng, o.noise_angle_deg, o.noise_rate_deg_s)
        S = self._S
        S[:] = 0.0
        S[H.S_STANCE] = H.DOUBLE_PROSTHETIC
        self._t_ns = 0
        self.distance_m = 0.0
        self._heel_first = 0
        self._contacts_seen = 0

    def _stand(self) -> None:
        d = self.data
        mujoco.mj_resetData(self.model, d)
        q, qd = self._pose0
        d.qpos[:] = q
        d.qvel[:] = qd
        mujoco.mj_forward(self.model, d)
        S = self._S
        S[H.S_STANCE] = H.DOUBLE_PROSTHETIC
        S[H.S_T_STATE] = 0.0
        S[H.S_TAU_PH] = S[H.S_TAU_SH] = 0.0
        self.fallen = False
        self._pause = 0
        self._tau_meas = 0.0
        if self._sea is not None:
            self._sea.reset(float(q[B.Q_P_KNEE]))
            self._sea.omega_m_rad_s = 0.0
            self._pi.reset()
        self._contact_p = True
        self._t_hs_s = self._t_s
        self._t_to_s = math.nan
        self._t_stance_s, self._t_swing_s = 0.75, 0.45
        self._ev = 0

    # -- Plant ----------------------------------------------------------------------------
    def start(self) -> None:
        """Compile or load the human controller (numba cache) and warm it, outside any loop."""
        P, S = self._P.copy(), self._S.copy()
        H.control(self._q.copy(), self._qd.copy(), self._touch.copy(), P, S, self._rn, np.zeros(B.NU), np.zeros(6))

    def stop(self) -> None:
        """Nothing to release."""

    def read(self) -> SensorFrame:
        """This tick's frame (the same preallocated object every tick)."""
        # realtime: floats only
        f = self._frame
        q, qd = self._q.tolist(), self._qd.tolist()    # two small lists: cheaper than 12 numpy reads
        t_ns = self._t_ns
        f.t_ns = f.knee_t_ns = f.imu_t_ns = t_ns
        pitch, dpitch = q[B.Q_PITCH], qd[B.Q_PITCH]
        knee, dknee = q[B.Q_P_KNEE] * _R2D, qd[B.Q_P_KNEE] * _R2D
        thigh = (0.5 * math.pi + pitch + q[B.Q_P_HIP]) * _R2D
        dthigh = (dpitch + qd[B.Q_P_HIP]) * _R2D
        s_thigh = 0.5 * math.pi + pitch + q[B.Q_S_HIP]
        s_dthigh = dpitch + qd[B.Q_S_HIP]
        if self._noise_on:
            knee, dknee, thigh, dthigh = self._sensor_noise.apply(knee, dknee, thigh, dthigh)
        f.knee_angle_deg, f.knee_velocity_deg_s = knee, dknee
        f.thigh_angle_deg, f.thigh_velocity_deg_s = thigh, dthigh
        f.knee_torque_nm = self._tau_meas
        f.sound_thigh_angle_deg, f.sound_thigh_velocity_deg_s = s_thigh * _R2D, s_dthigh * _R2D
        f.sound_shank_angle_deg = (s_thigh - q[B.Q_S_KNEE]) * _R2D
        f.sound_shank_velocity_deg_s = (s_dthigh - qd[B.Q_S_KNEE]) * _R2D
        if self.options.provide_reference:
            f.reference_knee_angle_deg, f.reference_knee_velocity_deg_s = self._reference()
        f.heel_strike = self._ev == 1
        f.toe_off = self._ev == 2
        return f

    def _reference(self) -> tuple[float, float]:
        """theta_phys (Winter) at the gait phase: stance and swing normalised to the last stride's."""
        t_s = self._t_s
        t = t_s - self._t_hs_s
        sw = self._sigma_w
        if self._t_to_s != self._t_to_s:
            rate = sw / self._t_stance_s
            ph = t * rate
            if ph > sw:
                ph = sw
        else:
            rate = (1.0 - sw) / self._t_swing_s
            ph = sw + (t_s - self._t_to_s) * rate
            if ph > 0.999:
                ph = 0.999
        u = ph * self._n_ref
        i = int(u)
        fr = u - i
        ref, dref = self._ref, self._dref
        return ((ref[i] + fr * (ref[i + 1] - ref[i])) * _R2D, (dref[i] + fr * (dref[i + 1] - dref[i])) * rate * _R2D)

    def write(self, command: Command) -> None:
        """Apply the command's knee torque over the next 1 ms and advance the body."""
        self._t_ns += self._dt_ns
        self._t_s += 0.001
        if self._pause:
            self._pause -= 1
            self._ev = 0
            if not self._pause:
                self._stand()
            return
        q, qd = self._q, self._qd
        self._ctrl[B.A_P_KNEE] = knee_nm = self.knee_torque_nm(command)
        H.control(q, qd, self._touch, self._P, self._S, self._rn, self._ctrl, self._frc)
        mujoco.mj_step(self.model, self.data)
        self.measure_knee_torque(knee_nm)
        tl = self._touch.tolist()
        self._events(tl)
        z, pitch, vx = float(q[B.Q_Z]), float(q[B.Q_PITCH]), float(qd[B.Q_X])
        self.distance_m += vx * 0.001
        o = self.options
        h0 = self.geometry.hip_height_m
        reason = ("contact" if self.data.ncon > B.FOOT_CONTACTS else "hip low" if z + h0 < o.fall_hip_fraction * h0
                  else "trunk pitch" if abs(pitch) * _R2D > o.fall_pitch_deg else "")
        if reason:
            self.fall_reasons[reason] = self.fall_reasons.get(reason, 0) + 1
            self.falls += 1
            self.fallen = True
            self._pause = max(1, round(o.fall_pause_s / 0.001))

    def knee_torque_nm(self, command: Command) -> float:
        """The knee torque over the next 1 ms for ``command``: through the SEA and its PI loop, or ideal.

        The current comes from the last measured spring torque (one tick of delay); motor and
        spring are integrated in four 250 us sub-steps against the knee extrapolated with its
        velocity; the result is their mean spring torque, Nm.
        """
        tau = command.knee_torque_nm
        if tau != tau or tau in (math.inf, -math.inf):
            tau = 0.0
        mode = int(command.mode)
        th0, w0 = float(self._q[B.Q_P_KNEE]), float(self._qd[B.Q_P_KNEE])
        sea = self._sea
        if sea is None:
            return tau if mode == _TORQUE else (-self._b_pd_nms_rad * w0 if mode == _PASSIVE else 0.0)
        if mode == _TORQUE:
            i_a = self._pi.update(tau, self._tau_meas, 0.001)
        else:
            self._pi.reset()
            i_a = -self._b_pd * sea.omega_m_rad_s if mode == _PASSIVE else 0.0
        return sea.advance(0.00025, 4, i_a, th0, w0)

    def measure_knee_torque(self, knee_nm: float) -> None:
        """After the physics step: the SEA's spring torque at the new knee angle (the frame's torque)."""
        sea = self._sea
        self._tau_meas = sea.spring_torque_nm(float(self._q[B.Q_P_KNEE])) if sea is not None else knee_nm

    def _events(self, touch: list[float]) -> None:
        """Prosthetic heel strike / toe-off from the foot's own contact (debounced)."""
        on = touch[B.S_P_HEEL] + touch[B.S_P_TOE] > 0.02 * 9.81 * self.mass_kg
        t = self._t_s
        self._ev = 0
        if on and not self._contact_p and t - self._t_to_s > 0.1:
            self._ev = 1
            self._contacts_seen += 1
            if touch[B.S_P_HEEL] >= touch[B.S_P_TOE]:
                self._heel_first += 1
            if self._t_to_s == self._t_to_s:
                self._t_stance_s = min(2.0, max(0.3, self._t_to_s - self._t_hs_s))
                self._t_swing_s = min(1.5, max(0.2, t - self._t_to_s))
            self._t_hs_s = t
            self._t_to_s = math.nan
            self._contact_p = True
        elif not on and self._contact_p and t - self._t_hs_s > 0.1:
            self._ev = 2
            self._t_to_s = t
            self._contact_p = False

    # -- inspection -----------------------------------------------------------------------
    def body_pose(self) -> dict[str, tuple[float, float, float]]:
        """Segment -> (x_m, z_m, pitch_rad) of its proximal joint (trunk: the hip), for the 3D view.

        Pitch is the segment's rotation about -y (counter-clockwise, x forward, z up), 0 upright.
        """
        d = self.data
        mujoco.mj_kinematics(self.model, d)
        out = {}
        for name in ("trunk", "p_thigh", "p_shank", "p_foot", "s_thigh", "s_shank", "s_foot"):
            i = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name)
            x, _, z = d.xpos[i]
            R = d.xmat[i].reshape(3, 3)
            out[_POSE_NAMES[name]] = (float(x), float(z), float(math.atan2(-R[0, 2], R[2, 2])))
        return out

    @property
    def handrail_force_n(self) -> float:
        """The handrail force on the trunk this step, N."""
        return float(self._S[H.S_RAIL_F])

    @property
    def handrail_cap_n(self) -> float:
        """The handrail force's bound (``rail_max_bw`` body weights), N."""
        return self.human.rail_max_bw * self.mass_kg * H.G

    def contacts(self) -> dict[str, bool]:
        """Which foot spheres carry load now."""
        th = 0.005 * 9.81 * self.mass_kg
        t = self._touch
        return {"prosthetic_heel": bool(t[B.S_P_HEEL] > th), "prosthetic_toe": bool(t[B.S_P_TOE] > th),
                "sound_heel": bool(t[B.S_S_HEEL] > th), "sound_toe": bool(t[B.S_S_TOE] > th)}

    def strategy_stats(self) -> dict:
        """How much each compensation was used since the last reset."""
        S = self._S
        n = max(1.0, S[H.S_TICKS])
        return {
            "hip_torque_peak_nm_kg": round(float(max(S[H.S_PEAK_PH], S[H.S_PEAK_SH])), 3),
            "hip_torque_peak_prosthetic_nm_kg": round(float(S[H.S_PEAK_PH]), 3),
            "hip_torque_peak_sound_nm_kg": round(float(S[H.S_PEAK_SH]), 3),
            "hip_effort_nm_kg": round(math.sqrt(float(S[H.S_EFF_PH] + S[H.S_EFF_SH]) / (2.0 * n)), 3),
            "hip_effort_prosthetic_nm_kg": round(math.sqrt(float(S[H.S_EFF_PH]) / n), 3),
            "hip_time_at_limit_pct": round(100.0 * float(max(S[H.S_LIM_PH], S[H.S_LIM_SH]) / n), 2),
            "hip_time_at_limit_prosthetic_pct": round(100.0 * float(S[H.S_LIM_PH]) / n, 2),
            "hip_time_at_limit_sound_pct": round(100.0 * float(S[H.S_LIM_SH]) / n, 2),
            "handrail_load_pct_bw": round(100.0 * float(S[H.S_RAIL_SUM] / n), 2),
            "trunk_lean_mean_deg": round(math.degrees(float(S[H.S_PITCH_SUM]) / n), 2),
            "hip_drop_mean_cm": round(100.0 * float(S[H.S_DROP_SUM]) / n, 2),
            "heel_first_contacts": self._heel_first,
            "prosthetic_contacts": self._contacts_seen,
            "adaptation_swing_offset_rad": round(float(S[H.S_ADAPT_OFF]), 4),
            "adaptation_extensor_nm_kg": round(float(S[H.S_ADAPT_EXT]), 4),
            "falls": self.falls,
            "fall_reasons": dict(self.fall_reasons),
            "distance_m": round(self.distance_m, 3),
        }


_POSE_NAMES = {"trunk": "trunk", "p_thigh": "prosthetic_thigh", "p_shank": "prosthetic_shank",
               "p_foot": "prosthetic_foot", "s_thigh": "sound_thigh", "s_shank": "sound_shank",
               "s_foot": "sound_foot"}
