"""Emulated ANGELAA devices on real pseudo-terminals: the knee board and six 3-Space IMUs.

Each device is a byte-in/byte-out object driven by a rig loop at about 1 kHz; the rig opens
one pty per device (``os.openpty``), puts a stable symlink to its slave in a directory (as
udev's /dev/serial/by-id does), and runs in a child process (default, so the controller's
loop keeps its core) or a thread. The driver under test opens the symlinks with pyserial and
speaks the real byte protocols; nothing of the serial layer is mocked.

Physics: the knee board integrates a series-elastic actuator (motor inertia, gear, spring).
Walking (the default, ``physics="patient"``), its joint side is the virtual patient's
prosthetic knee (`PatientGait` around `controller.sim.patient.VirtualPatient`): the spring
torque drives the patient every 1 ms, the patient's own human controller walks on it, and the
encoder and the IMUs report that body. ``physics="walking"`` couples the older walking
simulator's leg instead (`SimGait` around `controller.sim.walking.WalkingSim`, its thigh
replayed from Winter's stride), ``physics="replay"`` plays Winter's (2009) recorded stride back
whatever the torque (`Gait`); standing and a locked knee are prescribed postures. The IMUs
report the segment kinematics as corrected gyro (rad/s) and specific force (g) in a sensor
frame whose x axis runs along the segment toward its proximal end and whose z axis measures
sagittal rotation, counter-clockwise positive (Winter's convention), tilted by a settable
mounting offset (``mount_offset_deg``) and with a settable gyro bias (``gyro_bias_rad_s``),
which a static tare measures.

Faults (`Fault`), per device: ``drop`` N frames, ``bad_checksum`` on N frames,
``wrong_length`` N frames, ``stall`` (send nothing and ignore input for ``duration_s``),
``stuck`` (repeat one sample for ``duration_s``), ``garbage`` (a burst of N random bytes),
``unplug`` (close the pty; re-create it after ``duration_s``, or never if 0), ``jitter``
(hold the output back by a random 0..N ms, for ``duration_s``: bytes late, none lost).
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import math
import multiprocessing as mp
import os
import random
import struct
import tempfile
import threading
import time
import tty
from pathlib import Path
from typing import ClassVar

from . import kneeboard as kb
from . import yost
from .profile import IMU_NAMES, Actuator, HardwareProfile, default_actuator, default_torque_loop

_WINTER_A3 = Path(__file__).resolve().parents[1] / "sim" / "data" / "winter2009_A3_segment_kinematics.csv"
G_M_S2 = 9.81
FAULT_KINDS = ("drop", "bad_checksum", "wrong_length", "stall", "stuck", "garbage", "unplug", "jitter")


@dataclasses.dataclass(frozen=True)
class Fault:
    """A fault to inject into one device.

    Attributes
    ----------
    kind : str
        One of ``FAULT_KINDS``.
    count : int
        Frames (drop, bad_checksum, wrong_length), bytes (garbage) or the largest delay in ms
        (jitter).
    duration_s : float
        Length of a stall, stuck or jitter period, or time until re-plug (0: stay unplugged), s.
    """

    kind: str
    count: int = 1
    duration_s: float = 0.0

    def __post_init__(self):
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault {self.kind!r}; use one of {FAULT_KINDS}")


def parse_faults(spec: str) -> list[tuple[float, str, Fault]]:
    """Parse ``device:kind[:count[:duration_s]][@t_s],...`` into (t_s, device, Fault).

    Example: ``board:stall:1:0.05@5,thigh_right:garbage:200@8`` stalls the board for 50 ms
    five seconds after start and sends 200 garbage bytes on the right thigh IMU at 8 s.
    """
    out = []
    for item in filter(None, (s.strip() for s in spec.split(","))):
        item, _, at = item.partition("@")
        parts = item.split(":")
        if len(parts) < 2:
            raise ValueError(f"fault {item!r}: write device:kind[:count[:duration_s]][@t_s]")
        if parts[0] != "board" and parts[0] not in IMU_NAMES:
            raise ValueError(f"fault {item!r}: device must be board or one of {', '.join(IMU_NAMES)}")
        try:
            count = int(parts[2]) if len(parts) > 2 else 1
            dur = float(parts[3]) if len(parts) > 3 else 0.0
            t_s = float(at) if at else 0.0
        except ValueError:
            raise ValueError(f"fault {item!r}: count is an integer, duration_s and t_s are seconds") from None
        out.append((t_s, parts[0], Fault(parts[1], count, dur)))
    return sorted(out, key=lambda x: x[0])


# --- kinematics --------------------------------------------------------------------------------

class Gait:
    """Periodic sagittal kinematics of both legs from Winter (2009) Table A.3 (right leg).

    One stride is the toe-off to toe-off cycle (0.987 s); the left leg is the same cycle
    half a stride later. ``walk=False`` gives quiet standing (segments vertical, foot flat).
    """

    SEGMENTS = ("foot", "leg", "thigh")

    def __init__(self, walk: bool = True, knee_locked_deg: float | None = None):
        self.walk = walk
        self.knee_locked_deg = knee_locked_deg
        rows = list(csv.DictReader(_WINTER_A3.open()))
        events = [i for i, r in enumerate(rows) if r["event"] == "TOR"]
        rows = rows[events[0]:events[1] + 1]
        self.t0 = float(rows[0]["time_s"])
        self.period_s = float(rows[-1]["time_s"]) - self.t0
        self.t = [float(r["time_s"]) - self.t0 for r in rows]
        self.cols = {}
        for seg in self.SEGMENTS:
            for q in ("theta_deg", "omega_rad_s", "com_ax_m_s2", "com_ay_m_s2"):
                self.cols[f"{seg}_{q}"] = [float(r[f"{seg}_{q}"]) for r in rows]
        self.stand = {"foot": (self.cols["foot_theta_deg"][rows.index(rows[len(rows) // 3])], 0.0, 0.0, 0.0),
                      "leg": (90.0, 0.0, 0.0, 0.0), "thigh": (90.0, 0.0, 0.0, 0.0)}

        # resampled once at TABLE_DT_S so that a lookup is an index and one interpolation
        n = int(self.period_s / self.TABLE_DT_S)
        self._n = n
        self._tables = {}
        for seg in self.SEGMENTS:
            cols = [self.cols[f"{seg}_{q}"] for q in ("theta_deg", "omega_rad_s", "com_ax_m_s2", "com_ay_m_s2")]
            self._tables[seg] = [tuple(_interp_sorted(self.t, c, k * self.period_s / n) for c in cols)
                                 for k in range(n)]
        self._knee = [(a[0] - b[0], math.degrees(a[1] - b[1]))
                      for a, b in zip(self._tables["thigh"], self._tables["leg"], strict=True)]

    TABLE_DT_S = 0.0005

    def _lookup(self, table: list, side: str, t_s: float):
        x = (t_s / self.period_s + (0.5 if side == "left" else 0.0)) * self._n
        i = int(x)
        w = x - i
        a = table[i % self._n]
        b = table[(i + 1) % self._n]
        return tuple(p + w * (q - p) for p, q in zip(a, b, strict=True))

    def segment(self, seg: str, side: str, t_s: float) -> tuple[float, float, float, float]:
        """(theta_deg, omega_rad_s, com_ax_m_s2, com_ay_m_s2) of one segment at time ``t_s``."""
        if not self.walk:
            return self.stand[seg]
        return self._lookup(self._tables[seg], side, t_s)

    def knee(self, side: str, t_s: float) -> tuple[float, float]:
        """(knee flexion deg, knee velocity deg/s) = thigh - shank."""
        if self.knee_locked_deg is not None:
            return self.knee_locked_deg, 0.0
        if not self.walk:
            return 0.0, 0.0
        return self._lookup(self._knee, side, t_s)


class _CoupledPhysics:
    """What the two closed-loop physics share: 1 ms steps driven by the board's SEA, caught up
    to the rig's clock (`due`); subclasses set ``t_next_s`` and implement ``step``."""

    coupled = True
    walk = True
    DT_S = 0.001
    SUB_STEPS = 4
    #: most 1 ms steps one call catches up; a longer pause of the rig slows simulated time
    MAX_CATCH_UP = 5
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

        from ..law.frames import Command
        from ..sim import kernels as K
        from ..sim.gait import HCR2_FRAME, HCR_FRAME, winter_tables
        from ..sim.walking import WalkingOptions, WalkingSim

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
        ankle = [math.radians(a - b) for a, b in zip(w["foot_theta_deg"][i0:i1 + 1],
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
        seg[("thigh", side)] = (math.degrees(th_t), w_t, hip_x - 0.5 * L_t * rt_x, hip_y - 0.5 * L_t * rt_y)
        seg[("leg", side)] = (math.degrees(th_s), w_s, kn_x - 0.5 * L_s * rs_x, kn_y - 0.5 * L_s * rs_y)
        seg[("foot", side)] = (math.degrees(th_s + ank), w_f, ank_x, ank_y)

    def _refresh(self, tau_nm: float, dt_s: float) -> None:
        K = self.K
        x = self.sim._x
        p = self.sim._p
        th_t, th_s, w_t, w_s = float(x[K.X_TH_T]), float(x[K.X_TH_S]), float(x[K.X_W_T]), float(x[K.X_W_S])
        d2r = math.pi / 180.0
        sth, sdth = float(x[K.X_S_THIGH]) * d2r, float(x[K.X_S_DTHIGH]) * d2r
        ssh, sdsh = float(x[K.X_S_SHANK]) * d2r, float(x[K.X_S_DSHANK]) * d2r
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
        return self.knee_deg, math.degrees(self.knee_rad_s)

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
        from ..law.frames import Command, DriveMode
        from ..sim.patient import PatientOptions, VirtualPatient
        from ..sim.patient import body as B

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
            self._seg[(seg, side)] = (math.degrees(th), w, ax, az)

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
        self.knee_deg = math.degrees(self.knee_rad)

    # -- the Gait interface the devices read ---------------------------------------------------
    def segment(self, seg: str, side: str, t_s: float = 0.0) -> tuple[float, float, float, float]:
        """(theta_deg, omega_rad_s, ax_m_s2, ay_m_s2) of one segment now (``t_s`` is not used)."""
        return self._seg[(seg, side)]

    def knee(self, side: str, t_s: float = 0.0) -> tuple[float, float]:
        """(knee flexion deg, knee velocity deg/s) of the patient's prosthetic knee now."""
        return self.knee_deg, math.degrees(self.knee_rad_s)

    def truth(self) -> dict:
        """Ground truth for tests: the patient now."""
        p = self.patient
        return {"sim_t_s": self.steps * self.DT_S, "sim_knee_deg": self.knee_deg,
                "sim_thigh_deg": self._seg[("thigh", self.side)][0], "sim_torque_nm": self.torque_nm,
                "falls": p.falls, "fallen": p.fallen}


def _interp_sorted(t: list[float], x: list[float], at: float) -> float:
    i = 0
    while i < len(t) - 2 and t[i + 1] < at:
        i += 1
    w = (at - t[i]) / (t[i + 1] - t[i])
    return x[i] + w * (x[i + 1] - x[i])


# --- devices -----------------------------------------------------------------------------------

class _Device:
    """Common fault state of an emulated device."""

    def __init__(self, seed: int):
        self.rng = random.Random(seed)
        self.drop = 0
        self.bad_checksum = 0
        self.wrong_length = 0
        self.stall_until = 0.0
        self.stuck_until = 0.0
        self.garbage = 0
        self.jitter_until = 0.0
        self.jitter_ms = 0
        self.sent = 0
        self.dropped = 0

    def inject(self, fault: Fault, now: float) -> None:
        k = fault.kind
        if k == "drop":
            self.drop += fault.count
        elif k == "bad_checksum":
            self.bad_checksum += fault.count
        elif k == "wrong_length":
            self.wrong_length += fault.count
        elif k == "stall":
            self.stall_until = now + fault.duration_s
        elif k == "stuck":
            self.stuck_until = now + fault.duration_s
        elif k == "garbage":
            self.garbage += fault.count
        elif k == "jitter":
            self.jitter_until = now + fault.duration_s
            self.jitter_ms = fault.count

    def pending_faults(self) -> int:
        """Frames (and garbage bytes) of injected faults not yet sent."""
        return self.drop + self.bad_checksum + self.wrong_length + self.garbage

    def _emit(self, pkt: bytes, corrupt_at: int) -> bytes:
        """Apply the pending per-frame faults to one outgoing frame."""
        if self.drop:
            self.drop -= 1
            self.dropped += 1
            return b""
        if self.bad_checksum:
            self.bad_checksum -= 1
            b = bytearray(pkt)
            b[corrupt_at] ^= 0x5A if b[corrupt_at] ^ 0x5A else 0x33
            pkt = bytes(b)
        out = pkt
        if self.garbage:
            out = bytes(self.rng.getrandbits(8) for _ in range(self.garbage)) + out
            self.garbage = 0
        self.sent += 1
        return out


class SeriesElasticActuator:
    """Motor (inertia, viscous loss) -> gear -> torsion spring -> the joint (prescribed motion).

    ``tau_spring = k (theta_m / N - theta_j)`` acts on the joint, flexion positive;
    ``J_m dw_m/dt = k_t i - tau_spring / N - b_m w_m``, integrated semi-implicitly.
    """

    def __init__(self, act: Actuator, motor_damping_nms_rad: float = 2.0e-4):
        self.act = act
        self.b_m = motor_damping_nms_rad
        self.theta_m_rad = 0.0
        self.omega_m_rad_s = 0.0
        self.current_a = 0.0

    def reset(self, theta_j_rad: float) -> None:
        """Spring relaxed at joint angle ``theta_j_rad``, motor at rest."""
        self.theta_m_rad = theta_j_rad * self.act.gear_ratio
        self.omega_m_rad_s = 0.0

    def spring_torque_nm(self, theta_j_rad: float) -> float:
        """Joint torque of the spring, Nm."""
        return self.act.spring_stiffness_nm_rad * (self.theta_m_rad / self.act.gear_ratio - theta_j_rad)

    def step(self, dt_s: float, current_a: float, theta_j_rad: float) -> None:
        a = self.act
        i = max(-a.current_limit_a, min(a.current_limit_a, current_a))
        self.current_a = i
        tau_m = a.torque_constant_nm_a * i - self.spring_torque_nm(theta_j_rad) / a.gear_ratio
        self.omega_m_rad_s += dt_s * (tau_m - self.b_m * self.omega_m_rad_s) / a.motor_inertia_kg_m2
        self.theta_m_rad += dt_s * self.omega_m_rad_s


class KneeBoardEmulator(_Device):
    """The bridge board: knee encoder, motor encoder, drive, watchdog (docs/protocol.md).

    Parameters
    ----------
    profile : HardwareProfile
        Encoder resolution, calibration offsets and actuator constants to emulate.
    gait : Gait
        Source of the knee motion (the joint side of the spring).
    passive_damping_a_per_rad_s : float
        Drive current per motor speed in passive damping (shorted windings), A s/rad.
    """

    def __init__(self, profile: HardwareProfile, gait: Gait, *, seed: int = 1,
                 passive_damping_a_per_rad_s: float = 0.01, hw_estop: bool = False):
        super().__init__(seed)
        self.p = profile
        self.gait = gait
        self.side = profile.prosthetic_side
        self.sea = SeriesElasticActuator(profile.actuator)
        self.b_pd = passive_damping_a_per_rad_s
        self.decoder = kb.FrameDecoder(accept=frozenset({kb.MsgType.COMMAND, kb.MsgType.ESTOP,
                                                         kb.MsgType.ARM, kb.MsgType.HELLO_REQUEST}))
        self.hw_estop = hw_estop
        #: the protocol's 10 ms; tests of other things may lengthen it on a busy machine
        self.watchdog_us = kb.WATCHDOG_US
        self.boot(0.0)

    def boot(self, now: float) -> None:
        """Power-on state: passive damping, watchdog tripped until a non-TORQUE COMMAND."""
        self.t0 = now
        self.seq = 0
        self.next_sample_us = 0
        self.last_sim_us = 0
        self.mode = 1  # passive damping
        self.setpoint_ma = 0
        self.last_cmd_us = -10 * kb.WATCHDOG_US
        self.tripped = True
        self.estop_latched = False
        self.reset_flag = True
        self.commands = 0
        self.watchdog_trips = 0
        self.ack_seq = 0
        self.decoder.reset()
        self.stuck_sample: tuple | None = None
        self.pending = bytearray()
        kd, _ = self.gait.knee(self.side, 0.0)
        self.sea.reset(math.radians(kd))
        self.true_torque_nm = 0.0
        self.knee_deg = kd
        self.pending += self._hello()

    def _hello(self) -> bytes:
        return self._frame(kb.MsgType.HELLO, 0x0100, self.p.knee_encoder_bits, kb.PROTOCOL_VERSION,
                           0x0A0E1AA0, 0)

    def _frame(self, msg_type: int, *payload: int) -> bytes:
        pkt = kb.encode_frame(msg_type, self.seq, self.last_sim_us, *payload)
        self.seq = (self.seq + 1) & 0xFFFF
        return pkt

    def effective_mode(self) -> int:
        """The drive mode actually applied (0 off, 1 passive damping, 2 torque)."""
        if self.hw_estop or self.estop_latched or self.tripped:
            return 1
        return self.mode

    def feed(self, data: bytes, now: float) -> None:
        """Bytes from the host."""
        if now < self.stall_until:
            return
        dec = self.decoder
        dec.feed(data)
        before = dec.corrupt
        t_us = int((now - self.t0) * 1e6)
        while True:
            fr = dec.next()
            if fr is None:
                break
            msg_type, _seq, _t, payload = fr
            if msg_type == kb.MsgType.COMMAND:
                ma, mode, _flags, ack = payload
                if mode > 2:
                    self.pending += self._frame(kb.MsgType.NACK, _seq, kb.Nack.BAD_VALUE)
                    continue
                self.commands += 1
                self.last_cmd_us = t_us
                self.setpoint_ma = ma
                self.mode = mode
                self.ack_seq = ack
                if mode != 2:
                    self.tripped = False  # the host has seen the trip: TORQUE allowed again
            elif msg_type == kb.MsgType.ESTOP:
                self.estop_latched = True
            elif msg_type == kb.MsgType.ARM:
                if payload[0] == kb.ARM_KEY and self.estop_latched:
                    self.estop_latched = False
                    self.tripped = True  # needs a non-TORQUE COMMAND before TORQUE again
            elif msg_type == kb.MsgType.HELLO_REQUEST:
                self.reset_flag = False
                self.pending += self._hello()
        if dec.corrupt != before:
            code, seq = dec.last_error
            self.pending += self._frame(kb.MsgType.NACK, max(seq, 0), code)

    def _drive_current_a(self, mode: int) -> float:
        if mode == 2:
            return self.setpoint_ma * 1e-3
        if mode == 1:
            return -self.b_pd * self.sea.omega_m_rad_s  # shorted windings: a damper
        return 0.0

    def advance(self, now: float) -> None:
        """Advance the watchdog and the physics to ``now`` (also while the port is unplugged:
        a board on its own power keeps running, and so does the leg)."""
        t_us = int((now - self.t0) * 1e6)
        if t_us - self.last_cmd_us > self.watchdog_us and not self.tripped:
            self.tripped = True
            self.watchdog_trips += 1
        mode = self.effective_mode()
        g = self.gait
        if getattr(g, "coupled", False):
            # the walking simulator behind the joint: the spring torque drives the leg
            h = g.DT_S / g.SUB_STEPS
            for _ in range(g.due(now)):
                th0, w0 = g.knee_rad, g.knee_rad_s
                tau = 0.0
                for j in range(1, g.SUB_STEPS + 1):
                    theta_j = th0 + w0 * (j * h)
                    self.sea.step(h, self._drive_current_a(mode), theta_j)
                    tau += self.sea.spring_torque_nm(theta_j)
                g.step(tau / g.SUB_STEPS)
            self.knee_deg = g.knee_deg
            self.true_torque_nm = self.sea.spring_torque_nm(g.knee_rad)
        else:
            # a prescribed joint: physics in sub-steps of <= 250 us, at most 5 ms per call
            t_sim = max(self.last_sim_us, t_us - 5000)
            while t_sim < t_us:
                h_us = min(250, t_us - t_sim)
                t_sim += h_us
                kd, _ = g.knee(self.side, t_sim * 1e-6)
                self.sea.step(h_us * 1e-6, self._drive_current_a(mode), math.radians(kd))
                self.knee_deg = kd
            self.true_torque_nm = self.sea.spring_torque_nm(math.radians(self.knee_deg))
        self.last_sim_us = t_us

    def tick(self, now: float) -> bytes:
        """Advance physics to ``now`` and return the bytes to send."""
        self.advance(now)
        t_us = self.last_sim_us
        out = bytes(self.pending)
        self.pending.clear()
        if now < self.stall_until:
            return b""
        if t_us < self.next_sample_us:
            return out
        self.next_sample_us = max(self.next_sample_us + kb.SAMPLE_PERIOD_US, t_us - 2 * kb.SAMPLE_PERIOD_US)
        return out + self._sample(now)

    def _sample(self, now: float) -> bytes:
        p = self.p
        cal = p.calibration
        counts = round(cal.knee_offset_counts + cal.knee_direction * self.knee_deg / p.knee_deg_per_count)
        counts = (counts + self.rng.choice((-1, 0, 0, 1))) % p.knee_counts_per_rev  # 1 LSB jitter
        # the motor encoder carries the calibration offset of the spring
        theta_m = self.sea.theta_m_rad + math.radians(cal.spring_offset_deg) * p.actuator.gear_ratio
        motor_counts = round(theta_m / p.motor_rad_per_count)
        motor_counts = (motor_counts + (1 << 31)) % (1 << 32) - (1 << 31)
        status = (self.effective_mode() << 12)
        if self.tripped:
            status |= kb.Status.WATCHDOG_TRIPPED
        if self.effective_mode() == 2:
            status |= kb.Status.DRIVE_ENABLED
        if self.hw_estop:
            status |= kb.Status.HW_ESTOP
        if self.estop_latched:
            status |= kb.Status.ESTOP_LATCHED
        if self.reset_flag:
            status |= kb.Status.RESET
        current_ma = round(self.sea.current_a * 1000 + self.rng.gauss(0.0, 5.0))  # ADC noise
        values = (counts, motor_counts, current_ma, int(status))
        if now < self.stuck_until:
            if self.stuck_sample is None:
                self.stuck_sample = values
            values = self.stuck_sample
        else:
            self.stuck_sample = None
        if self.wrong_length:
            self.wrong_length -= 1
            body = struct.pack("<BHI", kb.MsgType.SAMPLE, self.seq, self.last_sim_us) \
                + kb.PAYLOAD[kb.MsgType.SAMPLE].pack(*values) + b"\x00"
            pkt = kb.cobs_encode(body + struct.pack("<H", kb.crc16(body))) + b"\x00"
            self.seq = (self.seq + 1) & 0xFFFF
        else:
            pkt = self._frame(kb.MsgType.SAMPLE, *values)
        return self._emit(pkt, corrupt_at=5)

    def state(self) -> dict:
        """Ground truth for tests."""
        return {"mode": self.effective_mode(), "commanded_mode": self.mode, "tripped": self.tripped,
                "watchdog_trips": self.watchdog_trips, "estop_latched": self.estop_latched,
                "commands": self.commands, "true_torque_nm": self.true_torque_nm,
                "knee_deg": self.knee_deg, "current_a": self.sea.current_a,
                "corrupt_from_host": self.decoder.corrupt, "sent": self.sent, "dropped": self.dropped,
                "pending_faults": self.pending_faults(),
                **(self.gait.truth() if getattr(self.gait, "coupled", False) else {})}


class YostEmulator(_Device):
    """A 3-Space sensor (binary protocol 2.0) strapped to one segment.

    Answers the set-up commands the driver sends (0x50, 0x52, 0x55, 0x56, 0x5F, 0x60, 0xDD,
    0xDE, 0xE6, 0xED, 0x26, 0x27) and ignores packets with a bad checksum, as the firmware does.
    """

    ARGS: ClassVar[dict[int, int]] = {0x00: 0, 0x26: 0, 0x27: 0, 0x50: 8, 0x52: 12, 0x55: 0, 0x56: 0, 0x5F: 4, 0x60: 0,
            0xDD: 4, 0xDE: 0, 0xE6: 0, 0xED: 0, 0xE8: 0}

    def __init__(self, name: str, gait: Gait, *, serial_number: int, seed: int = 2,
                 noise_gyro_rad_s: float = 0.002, noise_accel_g: float = 0.002):
        super().__init__(seed)
        self.name = name
        self.seg, side = name.split("_")
        self.seg = "leg" if self.seg == "shank" else self.seg
        self.side = side
        self.gait = gait
        self.serial_number = serial_number
        self.noise = (noise_gyro_rad_s, noise_accel_g)
        # a cycled table of standard normal draws: random.gauss per value is too slow at 6 kHz
        self._normal = [self.rng.gauss(0.0, 1.0) for _ in range(6 * 1009)] + [0.0] * 6
        self._k = 0
        #: how the sensor sits on its segment: a mounting tilt in the sagittal plane and a gyro
        #: bias (both zero by default; a static tare measures them)
        self.mount_offset_deg = 0.0
        self.gyro_bias_rad_s = 0.0
        self.boot(0.0)

    def boot(self, now: float) -> None:
        """Power-on: not streaming, no header, default timing."""
        self.t0 = now
        self.ts_offset_us = 0
        self.header_bits = 0
        self.slots = (0xFF,) * 8
        self.interval_us = 0
        self.streaming = False
        self.next_us = 0
        self.inbuf = bytearray()
        self.stuck_values: tuple | None = None
        self.ignored = 0

    def _reply(self, start: int, cmd: int, data: bytes, now: float) -> bytes:
        if start == yost.START:
            return data
        ts = (int((now - self.t0) * 1e6) - self.ts_offset_us) & 0xFFFFFFFF
        return yost.HEADER.pack(0, ts, cmd, yost.checksum(data), len(data)) + data

    def _sample(self, now: float) -> tuple[float, ...]:
        th, om, ax, ay = self.gait.segment(self.seg, self.side, now - self.t0)
        phi = math.radians(th + self.mount_offset_deg)
        om += self.gyro_bias_rad_s
        fx, fy = ax / G_M_S2, ay / G_M_S2 + 1.0  # specific force, g, world frame
        c, s = math.cos(phi), math.sin(phi)
        ng, na = self.noise
        z = self._normal
        k = self._k = (self._k + 6) % len(z)
        return (ng * z[k], ng * z[k + 1], om + ng * z[k + 2],
                fx * c + fy * s + na * z[k + 3], -fx * s + fy * c + na * z[k + 4], na * z[k + 5])

    def feed(self, data: bytes, now: float) -> bytes:
        """Bytes from the host; returns the replies."""
        if now < self.stall_until:
            return b""
        buf = self.inbuf
        buf += data
        out = bytearray()
        while buf:
            if buf[0] not in (yost.START, yost.START_WITH_HEADER):
                del buf[0]
                continue
            if len(buf) < 2:
                break
            cmd = buf[1]
            n = self.ARGS.get(cmd)
            if n is None:
                self.ignored += 1
                del buf[0]
                continue
            if len(buf) < 3 + n:
                break
            args = bytes(buf[2:2 + n])
            if yost.checksum(buf[1:2 + n]) != buf[2 + n]:
                self.ignored += 1  # silently ignored, as the firmware does
                del buf[0]
                continue
            start = buf[0]
            del buf[:3 + n]
            out += self._execute(start, cmd, args, now)
        return bytes(out)

    def _execute(self, start: int, cmd: int, args: bytes, now: float) -> bytes:
        data = b""
        if cmd == yost.GET_SERIAL_NUMBER:
            data = struct.pack(">I", self.serial_number)
        elif cmd == yost.GET_HARDWARE_VERSION_STRING:
            data = b"TSS-EM-R2.0 emulated kneetune".ljust(32)
        elif cmd == yost.SET_WIRED_RESPONSE_HEADER_BITFIELD:
            self.header_bits = struct.unpack(">I", args)[0]
        elif cmd == yost.GET_WIRED_RESPONSE_HEADER_BITFIELD:
            data = struct.pack(">I", self.header_bits)
        elif cmd == yost.SET_STREAMING_SLOTS:
            self.slots = tuple(args)
        elif cmd == yost.SET_STREAMING_TIMING:
            iv, _dur, delay = struct.unpack(">III", args)
            self.interval_us = max(iv, yost.MIN_INTERVAL_US) if iv else yost.MIN_INTERVAL_US
            self.delay_us = delay
        elif cmd == yost.START_STREAMING:
            self.streaming = True
            self.next_us = int((now - self.t0) * 1e6) + self.interval_us
        elif cmd == yost.STOP_STREAMING:
            self.streaming = False
        elif cmd == yost.UPDATE_CURRENT_TIMESTAMP:
            self.ts_offset_us = int((now - self.t0) * 1e6) - struct.unpack(">I", args)[0]
        elif cmd == yost.GET_CORRECTED_GYRO_RATE:
            data = struct.pack(">3f", *self._sample(now)[:3])
        elif cmd == yost.GET_CORRECTED_ACCELEROMETER_VECTOR:
            data = struct.pack(">3f", *self._sample(now)[3:])
        return self._reply(start, cmd, data, now)

    def tick(self, now: float) -> bytes:
        """Streamed packets due by ``now``."""
        if not self.streaming or now < self.stall_until:
            return b""
        t_us = int((now - self.t0) * 1e6)
        if t_us < self.next_us:
            return b""
        self.next_us = max(self.next_us + self.interval_us, t_us - 2 * self.interval_us)
        if self.slots[:2] != yost.SLOTS[:2] or self.header_bits != yost.HEADER_BITS:
            return b""  # only the configuration the driver uses is emulated
        values = self._sample(now)
        if now < self.stuck_until:
            if self.stuck_values is None:
                self.stuck_values = values
            values = self.stuck_values
        else:
            self.stuck_values = None
        ts = t_us - self.ts_offset_us
        pkt = yost.stream_packet(ts, values[:3], values[3:])
        if self.wrong_length:
            self.wrong_length -= 1
            pkt = pkt[:7] + bytes((pkt[7] - 4,)) + pkt[8:-4]
        return self._emit(pkt, corrupt_at=yost.HEADER.size + 3)

    def state(self) -> dict:
        """Ground truth for tests."""
        return {"streaming": self.streaming, "sent": self.sent, "dropped": self.dropped,
                "ignored": self.ignored, "interval_us": self.interval_us,
                "pending_faults": self.pending_faults()}


# --- the rig -----------------------------------------------------------------------------------

class _Pty:
    """One pty pair with a stable symlink to its slave."""

    def __init__(self, link: Path):
        self.link = link
        self.master = -1
        self.slave = -1
        self.plug()

    def plug(self) -> None:
        self.out = bytearray()
        self.hold_until = 0.0
        self.master, self.slave = os.openpty()
        tty.setraw(self.master)
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        tmp = self.link.with_suffix(".new")
        if tmp.is_symlink():
            tmp.unlink()
        os.symlink(os.ttyname(self.slave), tmp)
        os.replace(tmp, self.link)

    def unplug(self) -> None:
        for fd in (self.master, self.slave):
            if fd >= 0:
                os.close(fd)
        self.master = self.slave = -1
        if self.link.is_symlink():
            self.link.unlink()

    @property
    def plugged(self) -> bool:
        return self.master >= 0


def emulated_profile(directory: str | Path, *, prosthetic_side: str = "right",
                     knee_offset_counts: int = 12345, knee_direction: int = 1,
                     spring_offset_deg: float = 0.0) -> HardwareProfile:
    """A profile whose ports are the rig's symlinks in ``directory`` (devices need not exist yet)."""
    d = Path(directory)
    imus = {name: {"port": str(d / name), "serial_number": 0x1000 + i}
            for i, name in enumerate(IMU_NAMES)}
    return HardwareProfile.model_validate({
        "name": "emulated", "board_port": str(d / "board"), "imus": imus,
        "prosthetic_side": prosthetic_side,
        "calibration": {"knee_offset_counts": knee_offset_counts, "knee_direction": knee_direction,
                        "spring_offset_deg": spring_offset_deg},
        "actuator": default_actuator().model_dump(), "torque_loop": default_torque_loop().model_dump(),
    })


#: what moves the emulated knee and segments: the virtual patient walking on the actuator's
#: torque ("patient", `PatientGait`), the older walking simulator's leg driven by it ("walking",
#: `SimGait`: the thigh replays Winter's stride), or Winter's recorded stride played back
#: whatever the torque ("replay", `Gait`)
PHYSICS = ("patient", "walking", "replay")


def _build_devices(profile: HardwareProfile, walk: bool, knee_locked_deg: float | None,
                   physics: str = "patient"):
    if physics not in PHYSICS:
        raise ValueError(f"unknown physics {physics!r}; use one of {PHYSICS}")
    if physics == "patient" and walk and knee_locked_deg is None:
        gait = PatientGait(profile.prosthetic_side)
    elif physics == "walking" and walk and knee_locked_deg is None:
        gait = SimGait(profile.prosthetic_side)
    else:  # standing and a locked knee are postures, not walking: nothing to simulate
        gait = Gait(walk=walk, knee_locked_deg=knee_locked_deg)
    devs: dict[str, _Device] = {"board": KneeBoardEmulator(profile, gait)}
    for i, (name, imu) in enumerate(profile.imus.items()):
        sn = imu.serial_number if imu.serial_number is not None else 0x1000 + i
        devs[name] = YostEmulator(name, gait, serial_number=sn, seed=10 + i)
    return devs


def _raise_priority(realtime: bool) -> None:
    # devices are hardware: they should not stall because the host machine is busy
    if realtime:
        with contextlib.suppress(OSError, AttributeError):
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(REALTIME_PRIORITY))
            return
    with contextlib.suppress(OSError):
        os.nice(-10)


#: SCHED_FIFO priority of a real-time rig: below the controller loop's (controller.runtime.loop).
REALTIME_PRIORITY = 10


def _rig_loop(profile_json: str, directory: str, walk: bool, knee_locked_deg, conn,
              own_process: bool = False, realtime: bool = False, physics: str = "patient") -> None:
    """Run all devices until told to stop; ``conn`` carries faults, queries and 'stop'."""
    profile = HardwareProfile.model_validate_json(profile_json)
    devs = _build_devices(profile, walk, knee_locked_deg, physics)  # compiles before going real-time
    if own_process:
        _raise_priority(realtime)
    ptys = {name: _Pty(Path(directory) / name) for name in devs}
    replug_at: dict[str, float] = {}
    clock = time.monotonic
    board = devs["board"]
    t0 = clock()
    for d in devs.values():
        d.boot(0.0)
    conn.send(("ready", {name: os.ttyname(p.slave) for name, p in ptys.items()}))
    next_t = clock()
    write_drops = 0
    try:
        while True:
            while conn.poll():
                msg = conn.recv()
                if msg[0] == "stop":
                    return
                now = clock() - t0
                if msg[0] == "fault":
                    _, name, fault = msg
                    if fault.kind == "unplug":
                        ptys[name].unplug()
                        if fault.duration_s > 0:
                            replug_at[name] = now + fault.duration_s
                    else:
                        devs[name].inject(fault, now)
                    conn.send(("ok", None))
                elif msg[0] == "replug":
                    replug_at[msg[1]] = now
                    conn.send(("ok", None))
                elif msg[0] == "set":
                    _, name, attr, value = msg
                    setattr(devs[name], attr, value)
                    conn.send(("ok", None))
                elif msg[0] == "query":
                    d = devs[msg[1]]
                    st = d.state()
                    st["plugged"] = ptys[msg[1]].plugged
                    conn.send(("ok", st))
            now = clock() - t0
            for name, t_replug in list(replug_at.items()):
                if now >= t_replug:
                    del replug_at[name]
                    if not ptys[name].plugged:
                        ptys[name].plug()
                        devs[name].boot(now)
            for name, dev in devs.items():
                p = ptys[name]
                if not p.plugged:
                    if dev is board:
                        board.advance(now)
                    continue
                out = b""
                try:
                    data = os.read(p.master, 4096)
                except (BlockingIOError, OSError):
                    data = b""
                if data:
                    r = dev.feed(data, now)
                    if r:
                        out += r
                out += dev.tick(now)
                if out:
                    p.out += out
                if p.out and now < dev.jitter_until:
                    if now < p.hold_until:
                        continue  # held back: late, not lost
                    p.hold_until = now + dev.rng.uniform(0.0, dev.jitter_ms * 1e-3)
                if p.out:
                    try:
                        n = os.write(p.master, p.out)
                        del p.out[:n]  # a full pty takes part: the rest goes next time
                    except BlockingIOError:
                        pass
                    except OSError:
                        p.out.clear()
                    if len(p.out) > 65536:  # nobody reads: a real UART drops too
                        write_drops += 1
                        del p.out[:-4096]
            next_t += 0.001
            delay = next_t - clock()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.005:
                next_t = clock()
    finally:
        for p in ptys.values():
            if p.plugged:
                p.unplug()


class EmulatorRig:
    """The knee board and six IMUs on ptys, in a child process (default) or a thread.

    Parameters
    ----------
    profile : HardwareProfile or None
        Profile to emulate; by default `emulated_profile` in a fresh temporary directory.
    walk : bool
        Emulate level walking (see ``physics``) or quiet standing.
    knee_locked_deg : float or None
        Lock the knee joint at this angle (the torque loop then works against a fixed joint).
    process : bool
        Run in a child process (keeps the GIL and the core of the controller free).
    realtime : bool
        Run that process under SCHED_FIFO (priority ``REALTIME_PRIORITY``) where permitted,
        else at nice -10: on a busy machine the emulated devices keep their 1 kHz like real
        ones. It sleeps between cycles and needs about a tenth of a core.
    physics : {"patient", "walking", "replay"}
        What moves a walking knee: the virtual patient walking on the actuator's torque
        (`PatientGait`, the default), the older walking simulator's leg driven by it (`SimGait`),
        or Winter's stride played back whatever the torque (`Gait`).

    Use as a context manager, or call `start` / `stop`. `profile` holds the ports to open.
    """

    def __init__(self, profile: HardwareProfile | None = None, *, walk: bool = True,
                 knee_locked_deg: float | None = None, process: bool = True, realtime: bool = False,
                 physics: str = "patient"):
        if physics not in PHYSICS:
            raise ValueError(f"unknown physics {physics!r}; use one of {PHYSICS}")
        self.physics = physics
        self._tmp = None
        if profile is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="kneetune-emu-")
            profile = emulated_profile(self._tmp.name)
        self.profile = profile
        self.directory = str(Path(profile.board_port).parent)
        self.walk = walk
        self.knee_locked_deg = knee_locked_deg
        self.process = process
        self.realtime = realtime
        self._conn = None
        self._worker = None
        self._lock = threading.Lock()
        self.slaves: dict[str, str] = {}

    def start(self, timeout_s: float = 60.0) -> EmulatorRig:
        """Create the ptys and start the devices; return when the ports exist."""
        parent, child = mp.Pipe()
        args = (self.profile.model_dump_json(), self.directory, self.walk, self.knee_locked_deg, child)
        if self.process:
            self._worker = mp.get_context("spawn").Process(
                target=_rig_loop, args=(*args, True, self.realtime, self.physics),
                daemon=True, name="kneetune-emulators")
        else:
            self._worker = threading.Thread(target=_rig_loop, args=(*args, False, False, self.physics),
                                            daemon=True, name="kneetune-emulators")
        self._worker.start()
        self._conn = parent
        deadline = time.monotonic() + timeout_s
        while not parent.poll(0.05):
            if not self._worker.is_alive() or time.monotonic() > deadline:
                self.stop()
                raise RuntimeError("the emulators did not start (see the child's traceback above)")
        _, self.slaves = parent.recv()
        return self

    def _call(self, *msg):
        with self._lock:
            self._conn.send(msg)
            if not self._conn.poll(5.0):
                raise RuntimeError("emulators stopped answering")
            return self._conn.recv()[1]

    def inject(self, device: str, fault: Fault | str, count: int = 1, duration_s: float = 0.0) -> None:
        """Inject a fault into ``device`` ('board' or an IMU position)."""
        if isinstance(fault, str):
            fault = Fault(fault, count, duration_s)
        self._call("fault", device, fault)

    def replug(self, device: str) -> None:
        """Plug an unplugged device back in (a new pty behind the same symlink)."""
        self._call("replug", device)

    def set(self, device: str, attr: str, value) -> None:
        """Set a device attribute (e.g. the board's ``hw_estop``)."""
        self._call("set", device, attr, value)

    def query(self, device: str) -> dict:
        """Ground-truth state of a device (see each emulator's ``state``)."""
        return self._call("query", device)

    def stop(self) -> None:
        """Stop the devices and remove the ptys; idempotent."""
        if self._conn is not None:
            try:
                with self._lock:
                    self._conn.send(("stop",))
            except (OSError, BrokenPipeError):
                pass
            self._conn = None
        w, self._worker = self._worker, None
        if w is not None:
            w.join(timeout=3.0)
            if self.process and w.is_alive():
                w.terminate()
                w.join(timeout=1.0)
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def __enter__(self) -> EmulatorRig:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
