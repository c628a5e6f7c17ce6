"""The one place where limits are enforced.

Every tick ends here. In order:

1. **E-stop latch.** A software e-stop (`latch_estop`) or the board's hardware e-stop input
   latches; only `reset_estop` clears it. While latched the torque is cut to 0 at once (not
   rate-limited: removing torque is the stop) and the drive is asked for passive damping,
   so a patient standing on the knee is not dropped into a free-swinging joint.
2. **Safe damping mode.** A stale or non-finite knee encoder sample freezes the FSM and asks
   the drive for passive damping; the host adds a pure software damper
   ``tau = -safe_damping_nms_deg * dtheta`` while the velocity reading is finite, and ramps to
   0 otherwise.
3. **Soft virtual walls** within ``wall_width_deg`` of the knee's range: a spring-damper
   pushing back toward the range, added to the requested torque.
4. **Non-finite guard** on the requested torque (treated as 0).
5. **Saturation** at ``torque_max_nm``, then the **rate limit** ``torque_rate_max_nm_s``
   against the previous tick's command.

Before that, within the tick: `clamp_adaptive` bounds HuMRAC's moment, and
`clme_inputs_in_range` keeps HuMRAC from tracking a CLME estimate whose inputs lie outside the
estimator's training range (the reference is then invalid, as a NaN one is).

Interventions are reported as `Event` flags in the command, never as exceptions.
"""

from __future__ import annotations

import math
from enum import IntFlag

from .frames import DriveMode, SensorFrame
from .params import Limits


class Event(IntFlag):
    """Safety interventions and input faults of one tick (bit flags of `Command.events`)."""

    SATURATED = 1
    RATE_LIMITED = 2
    WALL = 4
    KNEE_NONFINITE = 8
    KNEE_STALE = 16
    IMU_STALE = 32
    ESTOP = 64
    OUTPUT_NONFINITE = 128
    ADAPTIVE_LIMITED = 256
    REFERENCE_INVALID = 512
    BOARD_ESTOP = 1024
    IMU_NONFINITE = 2048


KNEE_INVALID = Event.KNEE_NONFINITE | Event.KNEE_STALE
IMU_INVALID = Event.IMU_STALE | Event.IMU_NONFINITE

_KNEE_INVALID = int(KNEE_INVALID)
_ESTOP = int(Event.ESTOP)
_BOARD_ESTOP = int(Event.BOARD_ESTOP)
_SATURATED = int(Event.SATURATED)
_RATE_LIMITED = int(Event.RATE_LIMITED)
_WALL = int(Event.WALL)
_KNEE_NONFINITE = int(Event.KNEE_NONFINITE)
_KNEE_STALE = int(Event.KNEE_STALE)
_IMU_STALE = int(Event.IMU_STALE)
_OUTPUT_NONFINITE = int(Event.OUTPUT_NONFINITE)
_ADAPTIVE_LIMITED = int(Event.ADAPTIVE_LIMITED)
_IMU_NONFINITE = int(Event.IMU_NONFINITE)
_TORQUE = DriveMode.TORQUE
_DAMPING = DriveMode.PASSIVE_DAMPING


def describe(events: int) -> list[str]:
    """Names of the flags set in ``events`` (for logs and the dashboard, not the tick)."""
    return [str(e.name) for e in Event if events & e]


class CompiledLimits:
    """`controller.law.params.Limits` as plain floats in tick units (per tick, ns)."""

    __slots__ = ("torque_max_nm", "dtau_max_nm", "tau_a_max_nm", "knee_min_deg", "knee_max_deg",
                 "wall_w_deg", "wall_k", "wall_b", "b_safe", "knee_stale_ns", "imu_stale_ns")

    def __init__(self, limits: Limits, dt_s: float) -> None:
        self.torque_max_nm = float(limits.torque_max_nm)
        self.dtau_max_nm = float(limits.torque_rate_max_nm_s) * dt_s
        self.tau_a_max_nm = float(limits.adaptive_torque_max_nm)
        self.knee_min_deg = float(limits.knee_min_deg)
        self.knee_max_deg = float(limits.knee_max_deg)
        self.wall_w_deg = float(limits.wall_width_deg)
        self.wall_k = float(limits.wall_stiffness_nm_deg)
        self.wall_b = float(limits.wall_damping_nms_deg)
        self.b_safe = float(limits.safe_damping_nms_deg)
        self.knee_stale_ns = int(limits.knee_stale_s * 1e9)
        self.imu_stale_ns = int(limits.imu_stale_s * 1e9)


class SafetyState:
    """What the safety layer remembers between ticks."""

    __slots__ = ("estop", "tau_prev_nm")

    def __init__(self) -> None:
        self.estop = False
        self.tau_prev_nm = 0.0


def latch_estop(ss: SafetyState) -> None:
    """Latch the e-stop: torque off from the next tick until `reset_estop`."""
    ss.estop = True


def reset_estop(ss: SafetyState) -> None:
    """Clear the e-stop latch; torque comes back from 0 at the rate limit."""
    ss.estop = False
    ss.tau_prev_nm = 0.0


def check_inputs(frame: SensorFrame, lim: CompiledLimits) -> int:
    """Input fault flags of a frame: stale or non-finite knee and IMU data, board e-stop."""
    ev = 0
    t = frame.t_ns
    age = t - frame.knee_t_ns
    if age < 0 or age > lim.knee_stale_ns:
        ev |= _KNEE_STALE
    if not (math.isfinite(frame.knee_angle_deg) and math.isfinite(frame.knee_velocity_deg_s)):
        ev |= _KNEE_NONFINITE
    age = t - frame.imu_t_ns
    if age < 0 or age > lim.imu_stale_ns:
        ev |= _IMU_STALE
    if not (math.isfinite(frame.thigh_angle_deg) and math.isfinite(frame.thigh_velocity_deg_s)):
        ev |= _IMU_NONFINITE
    if frame.board_estop:
        ev |= _BOARD_ESTOP
    return ev


def clme_inputs_in_range(r: tuple[float, ...], x0: float, x1: float, x2: float, x3: float, x4: float,
                         x5: float) -> bool:
    """True if the six CLME inputs lie within the model's valid range (real-time, no allocation).

    ``r`` is `controller.law.clme.ClmeModel.range_flat`: (lo_0..lo_5, hi_0..hi_5), the training
    range widened by a margin. Outside it (or for a NaN) the estimate is an extrapolation, and
    the tick treats the reference as invalid: HuMRAC fades out with ``REFERENCE_INVALID``.
    """
    return (r[0] <= x0 <= r[6] and r[1] <= x1 <= r[7] and r[2] <= x2 <= r[8]
            and r[3] <= x3 <= r[9] and r[4] <= x4 <= r[10] and r[5] <= x5 <= r[11])


def clamp_adaptive(tau_a_nm: float, lim: CompiledLimits) -> tuple[float, int]:
    """Bound the HuMRAC moment tau_a to ``adaptive_torque_max_nm``; returns (tau_a, events)."""
    m = lim.tau_a_max_nm
    if tau_a_nm > m:
        return m, _ADAPTIVE_LIMITED
    if tau_a_nm < -m:
        return -m, _ADAPTIVE_LIMITED
    if tau_a_nm != tau_a_nm:  # NaN
        return 0.0, _ADAPTIVE_LIMITED
    return tau_a_nm, 0


def enforce(ss: SafetyState, tau_req_nm: float, theta_deg: float, dtheta_deg_s: float,
            ev: int, lim: CompiledLimits) -> tuple[float, DriveMode, int]:
    """Apply every limit to the requested torque.

    Parameters
    ----------
    ss : SafetyState
        Updated in place (e-stop latch, previous command).
    tau_req_nm : float
        Requested flexion-positive knee torque (impedance + adaptive), Nm.
    theta_deg, dtheta_deg_s : float
        Knee angle and velocity of this tick.
    ev : int
        Input flags from `check_inputs`.
    lim : CompiledLimits

    Returns
    -------
    tau_nm : float
        The torque to command, Nm.
    mode : DriveMode
    events : int
        ``ev`` with this layer's interventions added.
    """
    if ev & _BOARD_ESTOP:
        ss.estop = True
    if ss.estop:
        ss.tau_prev_nm = 0.0
        return 0.0, _DAMPING, ev | _ESTOP

    mode = _TORQUE
    if ev & _KNEE_INVALID:
        mode = _DAMPING
        tau_req_nm = -lim.b_safe * dtheta_deg_s if math.isfinite(dtheta_deg_s) else 0.0
    else:
        w = lim.wall_w_deg
        pen = lim.knee_min_deg + w - theta_deg
        if pen > 0.0:
            tau_req_nm += lim.wall_k * pen - (lim.wall_b * dtheta_deg_s if dtheta_deg_s < 0.0 else 0.0)
            ev |= _WALL
        else:
            pen = theta_deg - (lim.knee_max_deg - w)
            if pen > 0.0:
                tau_req_nm -= lim.wall_k * pen + (lim.wall_b * dtheta_deg_s if dtheta_deg_s > 0.0 else 0.0)
                ev |= _WALL

    if not math.isfinite(tau_req_nm):
        tau_req_nm = 0.0
        ev |= _OUTPUT_NONFINITE

    m = lim.torque_max_nm
    if tau_req_nm > m:
        tau_req_nm = m
        ev |= _SATURATED
    elif tau_req_nm < -m:
        tau_req_nm = -m
        ev |= _SATURATED

    prev = ss.tau_prev_nm
    d = lim.dtau_max_nm
    if tau_req_nm > prev + d:
        tau_req_nm = prev + d
        ev |= _RATE_LIMITED
    elif tau_req_nm < prev - d:
        tau_req_nm = prev - d
        ev |= _RATE_LIMITED
    # a lowered torque limit wins over the rate limit
    if tau_req_nm > m:
        tau_req_nm = m
    elif tau_req_nm < -m:
        tau_req_nm = -m
    ss.tau_prev_nm = tau_req_nm
    return tau_req_nm, mode, ev
