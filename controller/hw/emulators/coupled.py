"""Closed-loop physics behind the devices: the board's SEA drives a simulated leg every 1 ms.

`PatientGait` couples the virtual patient (the default), `SimGait` the walking simulator's
leg; both are `physics.TorqueDriven`: the `physics.Kinematics` the devices read (``segment``,
``knee``), driven by the board's actuator.
"""

from __future__ import annotations

import math

from ...units import DEG_PER_RAD, RAD_PER_DEG
from .physics import TorqueDriven


class _CoupledPhysics(TorqueDriven):
    """What the two closed-loop physics share: 1 ms steps driven by the board's SEA, caught up
    to the rig's clock (`due`); subclasses set ``t_next_s`` and implement ``step``."""

    walk = True
    DT_S = 0.001
    SUB_STEPS = 4
    #: most 1 ms steps one call catches up; a longer pause of the rig slows simulated time. A
    #: busy real-time rig is paused by the kernel's RT throttling (50 ms of every second at the
    #: default sched_rt_runtime_us), which this catches up so the stride keeps the host's clock.
    MAX_CATCH_UP = 100
    t_next_s = 0.0

    def due(self, now_s: float) -> int:
        """1 ms steps due by ``now_s`` (rig time); a pause longer than `MAX_CATCH_UP` is skipped."""
        n = int((now_s - self.t_next_s) / self.DT_S) + 1 if now_s >= self.t_next_s else 0
        if n > self.MAX_CATCH_UP:
            self.t_next_s = now_s - (self.MAX_CATCH_UP - 1) * self.DT_S
            n = self.MAX_CATCH_UP
        return n


class SimGait(_CoupledPhysics):
    """The walking simulator (`controller.sim.walking.WalkingSim`) as the physics behind the devices.

    The knee board's series-elastic actuator is coupled to the simulated leg: every 1 ms the
    actuator is integrated in four 250 us sub-steps against the simulated knee (extrapolated
    with its velocity over the step), and the mean spring torque ``k (theta_m / N - theta_j)``
    drives the next RK4 step of the leg (`step`). The joint encoder reads the simulated knee;
    the IMUs read the simulated segments (`segment`):

    - prosthetic thigh and shank: the simulator's state (angles, rates; angular accelerations
      from successive rates);
    - prosthetic foot: the simulated shank plus Winter's foot-to-shank angle at the stride's
      phase (the prosthetic ankle is passive, so the foot follows the shank the way the data's
      foot follows the data's shank);
    - sound thigh and shank: the data half a stride apart, as `WalkingSim` produces them; the
      sound foot as the prosthetic one, on the sound shank.

    Accelerations are those of the IMU points (mid-thigh, mid-shank, the ankle) from the
    segment kinematics: the stance ankle is the fixed pivot of the chain (model c), the swing
    hip follows Winter's hip acceleration at the stride's phase (model a). `segment` returns
    them in the world frame, as `Gait.segment` does, and the IMU emulator adds gravity and
    rotates them into the sensor frame.

    Parameters
    ----------
    side : {"right", "left"}
        The prosthetic side.
    options : controller.sim.walking.WalkingOptions or None
        The simulator's options (default: those of ``kneetune serve``'s simulator).
    """

    def __init__(self, side: str = "right", options=None):
        from scipy.interpolate import CubicSpline

        from ...law.frames import Command
        from ...sim import kernels as K
        from ...sim.gait import HCR2_FRAME, HCR_FRAME, winter_tables
        from ...sim.walking import WalkingOptions, WalkingSim

        self.K = K
        self.sim = WalkingSim(options or WalkingOptions())
        self.side = side
        p = self.sim._p
        self.L_t, self.L_s = float(p[K.P_ST + 5]), float(p[K.P_ST + 6])
        self._cmd = Command()
        # Winter's foot-to-shank angle over the stride's phase (rad, and per unit of phase)
        w = winter_tables()
        i0, i1 = HCR_FRAME - 1, HCR2_FRAME - 1
        t = w["time_s"][i0:i1 + 1]
        ph = (t - t[0]) / (t[-1] - t[0])
        ankle = [(a - b) * RAD_PER_DEG for a, b in zip(w["foot_theta_deg"][i0:i1 + 1],
                                                     w["leg_theta_deg"][i0:i1 + 1], strict=True)]
        ankle[-1] = ankle[0]
        spl = CubicSpline(ph, ankle, bc_type="periodic")
        n = 1000
        grid = [k / n for k in range(n + 1)]
        self._n = n
        self._ankle = [float(v) for v in spl(grid)]
        self._dankle = [float(v) for v in spl(grid, 1)]
        self._tab = self.sim._tab
        self._seg: dict[tuple[str, str], tuple[float, float, float, float]] = {}
        self._w_prev = None
        self.t_next_s = 0.0
        self.steps = 0
        self.knee_deg = 0.0
        self.knee_rad = 0.0
        self.knee_rad_s = 0.0
        self.torque_nm = 0.0
        self.start()

    def start(self) -> None:
        """Compile or load the simulator's kernel and put the leg at heel strike."""
        self.sim.start()
        self.sim.reset()
        self.steps = 0
        self._w_prev = None
        self._refresh(0.0, 0.0)

    # -- the coupling ------------------------------------------------------------------------
    def step(self, tau_nm: float) -> None:
        """Advance the leg by 1 ms under the flexion-positive joint torque ``tau_nm``."""
        self._cmd.knee_torque_nm = tau_nm
        self.torque_nm = tau_nm
        self.sim.write(self._cmd)
        self.t_next_s += self.DT_S
        self.steps += 1
        self._refresh(tau_nm, self.DT_S)

    def _phase(self, t: float) -> tuple[float, float]:
        K = self.K
        p = self.sim._p
        T, sig, sig_w = float(p[K.P_T_STRIDE]), float(p[K.P_SIGMA]), float(p[K.P_SIGMA_W])
        if t < sig * T:
            r = sig_w / (sig * T)
            return t * r, r
        r = (1.0 - sig_w) / ((1.0 - sig) * T)
        return sig_w + (t - sig * T) * r, r

    def _lookup(self, table, ph: float) -> float:
        u = (ph - math.floor(ph)) * self._n
        i = min(int(u), self._n - 1)
        f = u - i
        return table[i] + f * (table[i + 1] - table[i])

    def _hip_accel(self, ph: float, r: float) -> tuple[float, float]:
        K = self.K
        tab = self._tab
        n = tab.shape[0] - 1
        u = (ph - math.floor(ph)) * n
        i = min(int(u), n - 1)
        f = u - i
        ax = tab[i, K.C_HIP_AX] + f * (tab[i + 1, K.C_HIP_AX] - tab[i, K.C_HIP_AX])
        ay = tab[i, K.C_HIP_AY] + f * (tab[i + 1, K.C_HIP_AY] - tab[i, K.C_HIP_AY])
        return float(ax) * r * r, float(ay) * r * r

    def _leg(self, side: str, stance: bool, ph: float, r: float, th_t: float, th_s: float,
             w_t: float, w_s: float, a_t: float, a_s: float) -> None:
        """Fill the three segments of one leg (angles deg, rates rad/s, IMU-point accelerations)."""
        ct, st, cs, ss = math.cos(th_t), math.sin(th_t), math.cos(th_s), math.sin(th_s)
        # acceleration of a point at distance L toward the proximal joint: L (alpha e' - w^2 e)
        rt_x, rt_y = -a_t * st - w_t * w_t * ct, a_t * ct - w_t * w_t * st
        rs_x, rs_y = -a_s * ss - w_s * w_s * cs, a_s * cs - w_s * w_s * ss
        L_t, L_s = self.L_t, self.L_s
        if stance:   # the ankle is the chain's fixed pivot
            ank_x = ank_y = 0.0
            kn_x, kn_y = L_s * rs_x, L_s * rs_y
            hip_x, hip_y = kn_x + L_t * rt_x, kn_y + L_t * rt_y
        else:        # the hip follows the data
            hip_x, hip_y = self._hip_accel(ph, r)
            kn_x, kn_y = hip_x - L_t * rt_x, hip_y - L_t * rt_y
            ank_x, ank_y = kn_x - L_s * rs_x, kn_y - L_s * rs_y
        ank = self._lookup(self._ankle, ph)
        w_f = w_s + self._lookup(self._dankle, ph) * r
        seg = self._seg
        seg[("thigh", side)] = (th_t * DEG_PER_RAD, w_t, hip_x - 0.5 * L_t * rt_x, hip_y - 0.5 * L_t * rt_y)
        seg[("leg", side)] = (th_s * DEG_PER_RAD, w_s, kn_x - 0.5 * L_s * rs_x, kn_y - 0.5 * L_s * rs_y)
        seg[("foot", side)] = ((th_s + ank) * DEG_PER_RAD, w_f, ank_x, ank_y)

    def _refresh(self, tau_nm: float, dt_s: float) -> None:
        K = self.K
        x = self.sim._x
        p = self.sim._p
        th_t, th_s, w_t, w_s = float(x[K.X_TH_T]), float(x[K.X_TH_S]), float(x[K.X_W_T]), float(x[K.X_W_S])
        sth, sdth = float(x[K.X_S_THIGH]) * RAD_PER_DEG, float(x[K.X_S_DTHIGH]) * RAD_PER_DEG
        ssh, sdsh = float(x[K.X_S_SHANK]) * RAD_PER_DEG, float(x[K.X_S_DSHANK]) * RAD_PER_DEG
        wp = self._w_prev
        if wp is None or dt_s <= 0:
            acc = (0.0, 0.0, 0.0, 0.0)
        else:
            acc = ((w_t - wp[0]) / dt_s, (w_s - wp[1]) / dt_s, (sdth - wp[2]) / dt_s, (sdsh - wp[3]) / dt_s)
        self._w_prev = (w_t, w_s, sdth, sdsh)
        t = float(x[K.X_T])
        T = float(p[K.P_T_STRIDE])
        sig_w = float(p[K.P_SIGMA_W])
        ph, r = self._phase(t)
        prosthetic = self.side
        sound = "left" if prosthetic == "right" else "right"
        self._leg(prosthetic, x[K.X_MODE] == 0.0, ph, r, th_t, th_s, w_t, w_s, acc[0], acc[1])
        t2 = t + 0.5 * T
        if t2 >= T:
            t2 -= T
        ph2, r2 = self._phase(t2)
        self._leg(sound, ph2 < sig_w, ph2, r2, sth, ssh, sdth, sdsh, acc[2], acc[3])
        self.knee_rad = th_t - th_s
        self.knee_rad_s = w_t - w_s
        self.knee_deg = float(x[K.X_KNEE])

    # -- the Gait interface the devices read ---------------------------------------------------
    def segment(self, seg: str, side: str, t_s: float = 0.0) -> tuple[float, float, float, float]:
        """(theta_deg, omega_rad_s, ax_m_s2, ay_m_s2) of one segment now (``t_s`` is not used)."""
        return self._seg[(seg, side)]

    def knee(self, side: str, t_s: float = 0.0) -> tuple[float, float]:
        """(knee flexion deg, knee velocity deg/s) of the simulated prosthetic knee now."""
        return self.knee_deg, self.knee_rad_s * DEG_PER_RAD

    def truth(self) -> dict:
        """Ground truth for tests: the simulated leg now."""
        K = self.K
        x = self.sim._x
        return {"sim_t_s": self.steps * self.DT_S, "stride_t_s": float(x[K.X_T]),
                "in_stance": x[K.X_MODE] == 0.0, "sim_knee_deg": self.knee_deg,
                "sim_thigh_deg": float(x[K.X_THIGH]), "sim_torque_nm": self.torque_nm,
                "stride_s": self.sim.stride_s}


class PatientGait(_CoupledPhysics):
    """The virtual patient (`controller.sim.patient.VirtualPatient`) as the physics behind the devices.

    The default physics of the emulators. The knee board's series-elastic actuator is coupled
    to the patient's prosthetic knee as it is to `SimGait`'s leg: every 1 ms the actuator runs
    four 250 us sub-steps against the knee (extrapolated with its velocity) and the mean spring
    torque drives the patient's next step as an ideal joint torque (``actuator="ideal"``: the
    SEA is the board's, not the patient's own). The human walks on it with its own controller,
    so the joint encoder and the six IMUs report a person who reacts to the prosthesis.

    The IMUs read the patient's segments from the MuJoCo state: absolute angles and rates of
    both thighs and shanks (Winter's convention), the foot as Winter's foot segment (toe to
    ankle, so a flat foot reads 180 deg minus the ankle-over-toe angle), and the world-frame
    accelerations of mid-thigh, mid-shank and the ankle from the planar kinematics (the
    velocities exact, one 1 ms difference for the acceleration). The trunk's translation and
    pitch and the prosthetic hip hike enter the hip. While the patient lies after a fall its
    segments are still (zero rates); being set back standing is a jump in angle that no gyro
    sees, which the plant's inclination filters follow within their time constant (~1 s).

    Parameters
    ----------
    side : {"right", "left"}
        The prosthetic side.
    options : controller.sim.patient.PatientOptions or None
        The patient (default: ``kneetune serve``'s, subject S1); its actuator is replaced by
        the ideal source the board's SEA drives.
    """

    def __init__(self, side: str = "right", options=None):
        from ...law.frames import Command, DriveMode
        from ...sim.patient import PatientOptions, VirtualPatient
        from ...sim.patient import body as B

        self.B = B
        opts = (options or PatientOptions()).model_copy(update={"actuator": "ideal"})
        self.patient = VirtualPatient(opts)
        g = self.patient.geometry
        self.L_t, self.L_s = g.L_t, g.L_s
        # Winter's foot segment runs toe -> ankle: its angle on a flat foot, rad
        self.foot_flat_rad = math.pi - math.atan2(g.ankle_height_m, g.foot_length_m - g.heel_back_m)
        self.side = side
        self._cmd = Command()
        self._cmd.mode = DriveMode.TORQUE
        self._q, self._qd = self.patient.data.qpos, self.patient.data.qvel
        self._zero = [0.0] * len(self._qd)
        self._seg: dict[tuple[str, str], tuple[float, float, float, float]] = {}
        self._v_prev: dict[tuple[str, str], tuple[float, float]] = {}
        self.t_next_s = 0.0
        self.steps = 0
        self.knee_deg = self.knee_rad = self.knee_rad_s = self.torque_nm = 0.0
        self.start()

    def start(self) -> None:
        """Compile or load the human controller and put the patient at its start pose."""
        self.patient.start()
        self.patient.reset()
        self.steps = 0
        self._v_prev.clear()
        self._refresh(0.0)

    def step(self, tau_nm: float) -> None:
        """Advance the patient by 1 ms under the flexion-positive knee torque ``tau_nm``."""
        self._cmd.knee_torque_nm = tau_nm
        self.torque_nm = tau_nm
        self.patient.write(self._cmd)
        self.t_next_s += self.DT_S
        self.steps += 1
        self._refresh(self.DT_S)

    def _leg(self, side: str, vx: float, vz: float, th_t: float, w_t: float,
             knee: float, dknee: float, ankle: float, dankle: float, dt_s: float) -> None:
        th_s, w_s = th_t - knee, w_t - dknee
        ct, st, cs, ss = math.cos(th_t), math.sin(th_t), math.cos(th_s), math.sin(th_s)
        L_t, L_s = self.L_t, self.L_s
        # points below the hip along -e(theta): p = hip - L e, v = v_hip - L w (-sin, cos)
        kvx, kvz = vx + L_t * w_t * st, vz - L_t * w_t * ct
        pts = {"thigh": (vx + 0.5 * L_t * w_t * st, vz - 0.5 * L_t * w_t * ct),
               "leg": (kvx + 0.5 * L_s * w_s * ss, kvz - 0.5 * L_s * w_s * cs),
               "foot": (kvx + L_s * w_s * ss, kvz - L_s * w_s * cs)}
        angles = {"thigh": (th_t, w_t), "leg": (th_s, w_s),
                  "foot": (th_s - 0.5 * math.pi + ankle + self.foot_flat_rad, w_s + dankle)}
        for seg, (pvx, pvz) in pts.items():
            prev = self._v_prev.get((seg, side))
            ax, az = ((pvx - prev[0]) / dt_s, (pvz - prev[1]) / dt_s) if prev is not None and dt_s > 0 else (0.0, 0.0)
            self._v_prev[(seg, side)] = (pvx, pvz)
            th, w = angles[seg]
            self._seg[(seg, side)] = (th * DEG_PER_RAD, w, ax, az)

    def _refresh(self, dt_s: float) -> None:
        B, q = self.B, self._q
        # a patient down after a fall lies still (its MuJoCo state is frozen, its velocities
        # stale): rates and accelerations are zero, and none is differenced across the reset
        qd = self._zero if self.patient.fallen else self._qd
        if self.patient.fallen:
            self._v_prev.clear()
        pitch, dpitch = float(q[B.Q_PITCH]), float(qd[B.Q_PITCH])
        vx, vz = float(qd[B.Q_X]), float(qd[B.Q_Z])
        h, dh = float(q[B.Q_HIKE]), float(qd[B.Q_HIKE])
        sp, cp = math.sin(pitch), math.cos(pitch)
        # the hike slides along the trunk's axis, (-sin, cos) of its pitch
        pvx, pvz = vx - dh * sp - h * dpitch * cp, vz + dh * cp - h * dpitch * sp
        sound = "left" if self.side == "right" else "right"
        self._leg(self.side, pvx, pvz, 0.5 * math.pi + pitch + float(q[B.Q_P_HIP]),
                  dpitch + float(qd[B.Q_P_HIP]), float(q[B.Q_P_KNEE]), float(qd[B.Q_P_KNEE]),
                  float(q[B.Q_P_ANKLE]), float(qd[B.Q_P_ANKLE]), dt_s)
        self._leg(sound, vx, vz, 0.5 * math.pi + pitch + float(q[B.Q_S_HIP]), dpitch + float(qd[B.Q_S_HIP]),
                  float(q[B.Q_S_KNEE]), float(qd[B.Q_S_KNEE]), float(q[B.Q_S_ANKLE]), float(qd[B.Q_S_ANKLE]), dt_s)
        self.knee_rad, self.knee_rad_s = float(q[B.Q_P_KNEE]), float(qd[B.Q_P_KNEE])
        self.knee_deg = self.knee_rad * DEG_PER_RAD

    # -- the Gait interface the devices read ---------------------------------------------------
    def segment(self, seg: str, side: str, t_s: float = 0.0) -> tuple[float, float, float, float]:
        """(theta_deg, omega_rad_s, ax_m_s2, ay_m_s2) of one segment now (``t_s`` is not used)."""
        return self._seg[(seg, side)]

    def knee(self, side: str, t_s: float = 0.0) -> tuple[float, float]:
        """(knee flexion deg, knee velocity deg/s) of the patient's prosthetic knee now."""
        return self.knee_deg, self.knee_rad_s * DEG_PER_RAD

    def truth(self) -> dict:
        """Ground truth for tests: the patient now."""
        p = self.patient
        return {"sim_t_s": self.steps * self.DT_S, "sim_knee_deg": self.knee_deg,
                "sim_thigh_deg": self._seg[("thigh", self.side)][0], "sim_torque_nm": self.torque_nm,
                "falls": p.falls, "fallen": p.fallen}
