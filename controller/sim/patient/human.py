"""The human who walks on the prosthesis: a SIMBICON-style balance controller with amputee
strategies, driven by joint torques only, compiled with numba.

It senses what a person senses: its own joint angles and rates (the prosthetic knee through
the socket), the trunk's pitch and motion (vestibular), and ground contact under each heel
and toe. It never sees the prosthesis' FSM state or its commanded torque.

Control (Yin, Loken & van de Panne 2007, SIMBICON): one leg is the stance leg, the other the
swing leg; they swap when the swing foot touches the ground after ``t_swing_min_s``. The
swing hip tracks an absolute thigh angle ``theta_0 + c_d d + c_v (v - v_des)`` (d: hip ahead of
the stance ankle, m; v: hip speed, m/s), the trunk is held at a forward lean by the stance hip
(``tau_stance = -tau_torso - tau_swing``), the sound knee and ankle run state-dependent PDs, the
sound ankle pushes off late in stance. The prosthetic ankle is passive (in the MJCF).

Amputee strategies, each bounded and reported:

* stance hip extensor moment after prosthetic contact (``A_ext`` for ``T_ext_s``): a closed
  chain, so it extends the knee and may finish a late 4 -> 1 just after heel strike;
* double support after prosthetic contact, until the knee is below ``knee_lock`` (or
  ``T_ds_max_s``), and through the stance the knee felt through the socket: a PD of the hip on
  the knee about ``knee_set`` (``k_knee``, ``kd_knee``) that extends a flexing knee and eases off
  before it reaches its stop;
* pre-swing hip flexion when the prosthetic leg becomes the swing leg (``A_flex`` for
  ``T_flex_s``) to throw the shank, and swing-leg retraction before contact (``retract``,
  optionally more while the knee is still flexed: ``flick``);
* hip hiking: a bounded rise of the prosthetic hip in early swing (slide joint);
* handrails: a bounded support force on the trunk (vertical, fore-aft and pitch);
* per-stride adaptation at each prosthetic contact: the knee angle felt at contact moves the
  prosthetic swing-hip target and the extensor moment, within bounds.

Hip torques are limited by value (``hip_max_nm_kg``) and by rate (``hip_rate_nm_kg_s``); the
time at the value limit is counted.

Arrays: ``P`` parameters (``P_*`` indices; body constants and the `HumanParams` fields), ``S``
state and statistics (``S_*``), ``rn`` a seeded buffer of standard normal draws (one per stride
for variability), ``ctrl`` the MuJoCo controls, ``frc`` the trunk's applied force (MuJoCo
``xfrc_applied`` row: fx, fy, fz, tx, ty, tz).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from pydantic import BaseModel, ConfigDict, Field

from .body import (
    A_HIKE,
    A_P_HIP,
    A_S_ANKLE,
    A_S_HIP,
    A_S_KNEE,
    Q_HIKE,
    Q_P_HIP,
    Q_P_KNEE,
    Q_PITCH,
    Q_S_ANKLE,
    Q_S_HIP,
    Q_S_KNEE,
    Q_X,
    Q_Z,
    S_P_HEEL,
    S_P_TOE,
    S_S_HEEL,
    S_S_TOE,
)

G = 9.81


class HumanParams(BaseModel):
    """The human controller's parameters (found offline, `controller.sim.patient.search`).

    Angles in rad, torques per kg of body mass (Nm/kg), times in s.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    theta0: float = Field(default=0.50, ge=0.0, le=0.7, description="swing thigh target beyond vertical, rad")
    c_d: float = Field(default=0.3, ge=0.0, le=2.0, description="swing target per m of hip ahead of the ankle, rad/m")
    c_v: float = Field(default=0.3, ge=0.0, le=1.5, description="swing target per m/s of speed above v_des, rad s/m")
    kp_hip: float = Field(default=10.0, ge=0.5, le=20.0, description="swing hip stiffness, Nm/rad/kg")
    kd_hip: float = Field(default=1.0, ge=0.05, le=3.0, description="swing hip damping, Nm s/rad/kg")
    lean: float = Field(default=0.06, ge=-0.05, le=0.15, description="trunk forward lean target, rad")
    kp_trunk: float = Field(default=10.0, ge=1.0, le=30.0, description="trunk stiffness, Nm/rad/kg")
    kd_trunk: float = Field(default=1.0, ge=0.1, le=5.0, description="trunk damping, Nm s/rad/kg")
    knee_swing1: float = Field(default=0.9, ge=0.3, le=1.4, description="sound knee flexion target in early swing, rad")
    knee_swing2: float = Field(default=0.1, ge=0.0, le=0.5, description="sound knee target in late swing, rad")
    t_knee_s: float = Field(default=0.35, ge=0.1, le=0.5, description="sound knee early-swing duration, s")
    knee_stance: float = Field(default=0.1, ge=0.0, le=0.25, description="sound knee stance target, rad")
    kp_knee: float = Field(default=4.0, ge=2.0, le=10.0, description="sound knee stiffness, Nm/rad/kg")
    ankle_swing: float = Field(default=0.3, ge=-0.2, le=0.4, description="sound foot toe-up in swing (world), rad")
    kp_ankle: float = Field(default=3.0, ge=0.3, le=10.0, description="sound ankle stiffness, Nm/rad/kg")
    push: float = Field(default=0.8, ge=0.0, le=1.6, description="sound ankle push-off moment, Nm/kg")
    d_push: float = Field(default=0.10, ge=-0.1, le=0.4, description="hip ahead of sound ankle at push-off, m")
    t_swing_min_s: float = Field(default=0.35, ge=0.3, le=0.6, description="earliest swap after the last one, s")
    A_ext: float = Field(default=0.4, ge=0.0, le=1.5, description="prosthetic hip extensor moment after contact, Nm/kg")
    T_ext_s: float = Field(default=0.15, ge=0.0, le=0.4, description="its duration, s")
    A_flex: float = Field(default=0.5, ge=0.0, le=1.5, description="prosthetic pre-swing hip flexion moment, Nm/kg")
    T_flex_s: float = Field(default=0.15, ge=0.0, le=0.4, description="its duration, s")
    retract: float = Field(default=0.15, ge=0.0, le=0.4, description="prosthetic terminal-swing retraction, rad")
    flick: float = Field(default=0.0, ge=0.0, le=2.0, description="more retraction per rad of knee still flexed, -")
    t_retract_s: float = Field(default=0.25, ge=0.1, le=0.6, description="retraction starts this long into swing, s")
    p_offset: float = Field(default=0.0, ge=-0.2, le=0.3, description="prosthetic swing target offset, rad")
    hike_m: float = Field(default=0.04, ge=0.0, le=0.05, description="hip hiking of the prosthetic swing side, m")
    T_hike_s: float = Field(default=0.3, ge=0.0, le=0.6, description="hiking duration from swing start, s")
    rail_max_bw: float = Field(default=0.1, ge=0.0, le=0.2, description="largest handrail force, body weights")
    rail_k: float = Field(default=2.0, ge=0.0, le=10.0, description="handrail vertical support per m of hip drop, BW/m")
    rail_b: float = Field(default=0.2, ge=0.0, le=2.0, description="handrail fore-aft damping on speed error, BW s/m")
    rail_pitch: float = Field(default=1.0, ge=0.0, le=5.0, description="handrail pitch support, Nm/rad/kg")
    k_knee: float = Field(default=3.0, ge=0.0, le=10.0, description="hip extensor per rad of knee felt, Nm/rad/kg")
    kd_knee: float = Field(default=0.2, ge=0.0, le=1.0, description="and per rad/s of knee flexion rate, Nm s/rad/kg")
    knee_set: float = Field(default=0.1, ge=0.0, le=0.25, description="knee flexion the hip holds in stance, rad")
    knee_lock: float = Field(default=0.2, ge=0.05, le=0.4, description="knee flexion to load the prosthesis, rad")
    T_ds_max_s: float = Field(default=0.25, ge=0.0, le=0.6, description="longest wait for the knee, s")
    eta_knee: float = Field(default=0.3, ge=0.0, le=1.0, description="adaptation per rad of knee flexion at contact, -")
    knee_hs_target: float = Field(default=0.2, ge=0.0, le=0.5, description="knee flexion accepted at contact, rad")
    stride_sd: float = Field(default=0.02, ge=0.0, le=0.1, description="stride-to-stride variability of theta0, rad")


#: order of the HumanParams fields in P (after the body constants)
NAMES = tuple(HumanParams.model_fields)

# body and limit constants in P
(P_M, P_LT, P_LS, P_HIP_H, P_V_DES, P_HIP_MAX, P_HIP_RATE, P_KNEE_MAX, P_ANKLE_MAX, P_DT,
 P_HIKE_K, P_HIKE_B) = range(12)
P_H0 = 12
P_SIZE = P_H0 + len(NAMES)
_I = {n: P_H0 + i for i, n in enumerate(NAMES)}
(H_THETA0, H_CD, H_CV, H_KPH, H_KDH, H_LEAN, H_KPT, H_KDT, H_KSW1, H_KSW2, H_TKNEE, H_KST, H_KPK,
 H_ASW, H_KPA, H_PUSH, H_DPUSH, H_TSWMIN, H_AEXT, H_TEXT, H_AFLEX, H_TFLEX, H_RETR, H_FLICK, H_TRETR, H_POFF,
 H_HIKE, H_THIKE, H_RMAX, H_RK, H_RB, H_RPITCH, H_KKNEE, H_KDKNEE, H_KSET, H_KLOCK, H_TDS, H_ETA, H_KHS,
 H_SD) = (_I[n] for n in NAMES)

# state and statistics in S
(S_STANCE, S_T_STATE, S_T, S_ADAPT_OFF, S_ADAPT_EXT, S_NOISE, S_RN_I, S_TAU_PH, S_TAU_SH,
 S_PEAK_PH, S_PEAK_SH, S_LIM_PH, S_LIM_SH, S_RAIL_SUM, S_TICKS, S_SWAPS, S_CONTACT_P, S_CONTACT_S,
 S_RAIL_F, S_LIFTED, S_PITCH_SUM, S_DROP_SUM, S_EFF_PH, S_EFF_SH) = range(24)
S_SIZE = 24
#: human gait phases: prosthetic stance (sound swing), sound stance (prosthetic swing), and double
#: support after prosthetic contact while the knee is not yet extended (sound leg still loaded)
STANCE_PROSTHETIC, STANCE_SOUND, DOUBLE_PROSTHETIC = 0.0, 1.0, 2.0


def fill_params(P: np.ndarray, hp: HumanParams) -> None:
    """Write the `HumanParams` fields into their slots of ``P``."""
    for n in NAMES:
        P[_I[n]] = getattr(hp, n)


@njit(cache=True)
def _clip(x, lo, hi):
    return lo if x < lo else hi if x > hi else x


@njit(cache=True)
def _limit(tau, prev, lim, step):
    """Value then rate limit; returns the torque."""
    tau = _clip(tau, -lim, lim)
    return _clip(tau, prev - step, prev + step)


@njit(cache=True)
def control(q, qd, touch, P, S, rn, ctrl, frc):
    """One 1 ms step of the human: fill ``ctrl`` (hips, sound knee and ankle, hike) and ``frc``.

    Returns 1 at prosthetic contact (into double support), 3 when the prosthesis takes the load, 4
    when the prosthetic foot bounced off before it did (back to its swing),
    2 at sound contact (into sound stance), else 0.
    """
    M = P[P_M]
    dt = P[P_DT]
    W = M * G
    S[S_T] += dt
    S[S_T_STATE] += dt
    S[S_TICKS] += 1.0
    fc = 0.02 * W
    cp = touch[S_P_HEEL] + touch[S_P_TOE] > fc
    cs = touch[S_S_HEEL] + touch[S_S_TOE] > fc
    S[S_CONTACT_P] = 1.0 if cp else 0.0
    S[S_CONTACT_S] = 1.0 if cs else 0.0
    # kinematics (absolute angles, CCW from +x; a vertical segment is pi/2)
    pitch, dpitch = q[Q_PITCH], qd[Q_PITCH]
    th_p, w_p = 0.5 * math.pi + pitch + q[Q_P_HIP], dpitch + qd[Q_P_HIP]
    th_s, w_s = 0.5 * math.pi + pitch + q[Q_S_HIP], dpitch + qd[Q_S_HIP]
    hip_x, hip_z = q[Q_X], P[P_HIP_H] + q[Q_Z]
    vx, vz = qd[Q_X], qd[Q_Z]
    Lt, Ls = P[P_LT], P[P_LS]
    ank_p = hip_x - Lt * math.cos(th_p) - Ls * math.cos(th_p - q[Q_P_KNEE])
    ank_s = hip_x - Lt * math.cos(th_s) - Ls * math.cos(th_s - q[Q_S_KNEE])

    swap = 0
    stance = S[S_STANCE]
    ts = S[S_T_STATE]
    knee_p = q[Q_P_KNEE]
    # a swing foot lands when it touches down ahead of the stance foot (or stays down 50 ms anyway)
    if stance == STANCE_SOUND and cp and ts > P[H_TSWMIN] and (ank_p > ank_s or ts > P[H_TSWMIN] + 0.1):
        # the prosthetic foot lands: feel the knee, adapt within bounds, wait for it in double support
        e = knee_p - P[H_KHS]
        if e < 0.0:
            e = 0.0
        S[S_ADAPT_OFF] = _clip(0.8 * S[S_ADAPT_OFF] - P[H_ETA] * e, -0.15, 0.0)
        S[S_ADAPT_EXT] = _clip(0.8 * S[S_ADAPT_EXT] + P[H_ETA] * e, 0.0, 0.5)
        stance = DOUBLE_PROSTHETIC
        swap = 1
    elif stance == DOUBLE_PROSTHETIC and cp and (knee_p < P[H_KLOCK] or ts > P[H_TDS]):
        stance = STANCE_PROSTHETIC
        swap = 3
    elif stance == DOUBLE_PROSTHETIC and not cp and ts > 0.05:
        # the foot bounced off: the swing goes on, a new touch-down may come at once
        stance = STANCE_SOUND
        swap = 4
    elif stance == STANCE_PROSTHETIC and cs and ts > P[H_TSWMIN] and (ank_s > ank_p or ts > P[H_TSWMIN] + 0.1):
        stance = STANCE_SOUND
        swap = 2
    if swap:
        S[S_STANCE] = stance
        S[S_T_STATE] = 0.0
        S[S_LIFTED] = 0.0
        if swap == 4:
            S[S_T_STATE] = P[H_TSWMIN]
        elif swap != 3:
            S[S_SWAPS] += 1.0
            i = int(S[S_RN_I]) % rn.shape[0]
            S[S_NOISE] = P[H_SD] * rn[i]
            S[S_RN_I] = i + 1
    ts = S[S_T_STATE]
    # the swing leg swings once its foot is off the ground (or after 0.25 s): pre-swing before
    if (stance == STANCE_PROSTHETIC and not cs) or (stance == STANCE_SOUND and not cp) or ts > 0.25:
        S[S_LIFTED] = 1.0
    lifted = S[S_LIFTED] > 0.0

    # trunk: the torque the hips must put on it (CCW); lean forward is clockwise
    phi_err = (-P[H_LEAN]) - pitch
    tau_torso = M * (P[H_KPT] * phi_err - P[H_KDT] * dpitch)

    # swing thigh target (absolute): forward placement with distance and speed (SIMBICON)
    if stance == STANCE_SOUND:
        d = hip_x - ank_s
        th_sw, w_sw = th_p, w_p
        off = S[S_NOISE] + P[H_POFF] + S[S_ADAPT_OFF]
    else:
        d = hip_x - ank_p
        th_sw, w_sw = th_s, w_s
        off = S[S_NOISE]
    target = 0.5 * math.pi + P[H_THETA0] + off + P[H_CD] * d + P[H_CV] * (vx - P[P_V_DES])
    if stance == STANCE_SOUND and ts > P[H_TRETR]:
        # swing-leg retraction before contact: the hip decelerates the thigh, the shank extends the knee
        # (harder while the knee is still flexed beyond the FSM's 15 deg: a hip flick extends it)
        target -= P[H_RETR] + P[H_FLICK] * max(knee_p - 0.26, 0.0)
    tau_sw = M * (P[H_KPH] * (target - th_sw) - P[H_KDH] * w_sw)
    # the trunk first: the swing hip gets what the stance hip can spare (SIMBICON has no limits)
    lim = P[P_HIP_MAX] * M
    room = max(lim - abs(tau_torso), 0.3 * lim)
    tau_sw = _clip(tau_sw, -room, room)
    # the knee felt through the socket: hip extensor against buckling while the prosthesis is loaded
    # (a closed chain only while the foot carries load: scaled by the load felt, up to 30 % BW)
    load_p = min(1.0, (touch[S_P_HEEL] + touch[S_P_TOE]) / (0.3 * W))
    load_s = min(1.0, (touch[S_S_HEEL] + touch[S_S_TOE]) / (0.3 * W))
    # a PD on the knee felt, about the flexion it holds: extends a flexing knee, eases off (down to a
    # little hip flexion) before the knee slams into its hyperextension stop
    knee_fb = load_p * M * _clip(P[H_KKNEE] * (knee_p - P[H_KSET]) + P[H_KDKNEE] * qd[Q_P_KNEE], -0.3, 2.0)
    ext = load_p * M * (P[H_AEXT] + S[S_ADAPT_EXT])
    if stance == STANCE_PROSTHETIC:
        tau_s_hip = tau_sw if lifted else 0.3 * tau_sw
        # a hip balances the trunk only as far as its foot is on the ground
        tau_p_hip = load_p * (-tau_torso - tau_s_hip) - knee_fb
        if ts < P[H_TEXT]:
            tau_p_hip -= ext
    elif stance == DOUBLE_PROSTHETIC:
        # both feet down: the prosthetic hip pulls the knee straight, the sound hip holds the trunk
        tau_p_hip = -ext - knee_fb
        tau_s_hip = -tau_torso - tau_p_hip
    else:
        tau_p_hip = tau_sw
        tau_s_hip = load_s * (-tau_torso - tau_sw)
        if ts < P[H_TFLEX]:
            tau_p_hip += M * P[H_AFLEX]

    step = P[P_HIP_RATE] * M * dt
    tau_p_hip = _limit(tau_p_hip, S[S_TAU_PH], lim, step)
    tau_s_hip = _limit(tau_s_hip, S[S_TAU_SH], lim, step)
    S[S_TAU_PH], S[S_TAU_SH] = tau_p_hip, tau_s_hip
    a_p, a_s = abs(tau_p_hip) / M, abs(tau_s_hip) / M
    S[S_EFF_PH] += a_p * a_p
    S[S_EFF_SH] += a_s * a_s
    if a_p > S[S_PEAK_PH]:
        S[S_PEAK_PH] = a_p
    if a_s > S[S_PEAK_SH]:
        S[S_PEAK_SH] = a_s
    if abs(tau_p_hip) >= 0.99 * lim:
        S[S_LIM_PH] += 1.0
    if abs(tau_s_hip) >= 0.99 * lim:
        S[S_LIM_SH] += 1.0

    # sound knee and ankle
    kp_k, kp_a = P[H_KPK] * M, P[H_KPA] * M
    kd_k, kd_a = 0.1 * kp_k, 0.1 * kp_a
    if stance != STANCE_PROSTHETIC or not lifted:
        k_t = P[H_KST]
        a_t = 0.0
        push = 0.0
        # push-off late in sound stance and in pre-swing; never while waiting for the prosthetic knee
        if (stance == STANCE_SOUND and hip_x - ank_s > P[H_DPUSH]) or stance == STANCE_PROSTHETIC:
            push = P[H_PUSH] * M
    else:
        # flexed for clearance until the thigh is nearly at its target (or the time has passed)
        k_t = P[H_KSW1] if (ts < P[H_TKNEE] and th_s < target - 0.05) else P[H_KSW2]
        # the swing foot is held toe-up in the world (clearance), whatever the shank does
        a_t = _clip(P[H_ASW] - (pitch + q[Q_S_HIP] - q[Q_S_KNEE]), -0.6, 0.5)
        push = 0.0
    tau_k = kp_k * (k_t - q[Q_S_KNEE]) - kd_k * qd[Q_S_KNEE]
    tau_a = kp_a * (a_t - q[Q_S_ANKLE]) - kd_a * qd[Q_S_ANKLE] - push
    lk, la = P[P_KNEE_MAX] * M, P[P_ANKLE_MAX] * M
    ctrl[A_P_HIP] = tau_p_hip
    ctrl[A_S_HIP] = tau_s_hip
    ctrl[A_S_KNEE] = _clip(tau_k, -lk, lk)
    ctrl[A_S_ANKLE] = _clip(tau_a, -la, la)

    # hip hiking of the prosthetic swing side (bounded by the joint's range)
    h_t = P[H_HIKE] if (stance == STANCE_SOUND and ts < P[H_THIKE]) else 0.0
    ctrl[A_HIKE] = _clip(P[P_HIKE_K] * (h_t - q[Q_HIKE]) - P[P_HIKE_B] * qd[Q_HIKE], -0.5 * W, 0.5 * W)

    # handrails: bounded support on the trunk
    fmax = P[H_RMAX] * W
    drop = P[P_HIP_H] * 0.97 - hip_z
    fz = _clip(P[H_RK] * W * drop - 0.1 * W * vz, 0.0, fmax)
    fx = _clip(-P[H_RB] * W * (vx - P[P_V_DES]), -fmax, fmax)
    ty = _clip(M * P[H_RPITCH] * phi_err, -fmax * 0.3, fmax * 0.3)
    f = math.sqrt(fx * fx + fz * fz)
    if f > fmax:
        fx *= fmax / f
        fz *= fmax / f
        f = fmax
    frc[0] = fx
    frc[2] = fz
    frc[4] = -ty         # MuJoCo's y torque; the pitch joint turns about -y
    S[S_RAIL_F] = f
    S[S_RAIL_SUM] += f / W
    S[S_PITCH_SUM] -= pitch
    S[S_DROP_SUM] -= q[Q_Z]
    return swap
