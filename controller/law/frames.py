"""The records that cross the tick boundary: `SensorFrame` in, `Command` out.

Both are small mutable records with ``__slots__``: a plant fills one preallocated frame in
place every tick, and the tick writes one preallocated command, so nothing is allocated per
tick. Units are in the field names; angles follow Winter (2009): absolute segment angles
counter-clockwise from the +x (walking) direction, so a vertical segment is 90 deg; the knee
angle is flexion-positive, knee angle = thigh angle - shank angle.
"""

from __future__ import annotations

import math
from enum import IntEnum, IntFlag
from typing import Any

NAN = math.nan


class DriveMode(IntEnum):
    """What the actuator is asked to do (the board protocol's COMMAND mode byte)."""

    OFF = 0
    PASSIVE_DAMPING = 1
    TORQUE = 2


class _Record:
    __slots__ = ()

    def as_dict(self) -> dict[str, Any]:
        """Field values as a plain dict (not for the tick: it allocates)."""
        names: tuple[str, ...] = self.__slots__
        return {k: getattr(self, k) for k in names}   # a record's fields are its slots, read by name

    def __repr__(self) -> str:
        names: tuple[str, ...] = self.__slots__
        body = ", ".join(f"{k}={getattr(self, k)!r}" for k in names)   # as in as_dict
        return f"{type(self).__name__}({body})"


class Contact(IntFlag):
    """Bits of `SensorFrame.contacts`: which part of which foot touches the ground."""

    PROSTHETIC_HEEL = 1
    PROSTHETIC_TOE = 2
    SOUND_HEEL = 4
    SOUND_TOE = 8


class SensorFrame(_Record):
    """One tick's sensor readings.

    Attributes
    ----------
    t_ns : int
        Monotonic time the frame was assembled, ns.
    knee_t_ns, imu_t_ns : int
        Sample instants of the knee encoder and of the latest complete IMU set, ns (same clock).
    knee_angle_deg, knee_velocity_deg_s : float
        Prosthetic knee, flexion positive.
    knee_torque_nm : float
        Measured joint torque (series-elastic spring), flexion positive; NaN if not measured.
    thigh_angle_deg, thigh_velocity_deg_s : float
        Residual-limb (prosthetic side) thigh, absolute.
    sound_*_deg, sound_*_deg_s : float
        Sound-leg thigh and shank, absolute; inputs of CLME.
    reference_knee_angle_deg, reference_knee_velocity_deg_s : float
        An externally given reference (the simulator's theta_phys); NaN when CLME is to estimate it.
    heel_strike, toe_off : bool
        Gait events of the prosthetic side detected this tick.
    board_estop : bool
        Hardware emergency stop input reported by the board.
    falls : int
        Falls of a simulated patient since the plant started (cumulative; 0 on hardware).
    fallen : bool
        A simulated patient is down after a fall (until it is set back standing).
    contacts : int
        Ground contacts, `Contact` bits; -1 when the plant does not sense them (hardware).
    hip_height_m, trunk_angle_deg : float
        Height of the hip joint above the ground, m, and the absolute trunk (HAT) angle, hip
        to shoulders, deg (upright = 90, leaning forward < 90); NaN when not measured (hardware).
    foot_angle_deg, sound_foot_angle_deg : float
        Absolute angle of the prosthetic and sound foot, heel to toe (flat = 0, toe up > 0),
        deg; NaN when not measured.
    """

    __slots__ = (
        "t_ns", "knee_t_ns", "imu_t_ns",
        "knee_angle_deg", "knee_velocity_deg_s", "knee_torque_nm",
        "thigh_angle_deg", "thigh_velocity_deg_s",
        "sound_thigh_angle_deg", "sound_thigh_velocity_deg_s",
        "sound_shank_angle_deg", "sound_shank_velocity_deg_s",
        "reference_knee_angle_deg", "reference_knee_velocity_deg_s",
        "heel_strike", "toe_off", "board_estop",
        "falls", "fallen", "contacts",
        "hip_height_m", "trunk_angle_deg", "foot_angle_deg", "sound_foot_angle_deg",
    )

    def __init__(self) -> None:
        self.t_ns = 0
        self.knee_t_ns = 0
        self.imu_t_ns = 0
        self.knee_angle_deg = 0.0
        self.knee_velocity_deg_s = 0.0
        self.knee_torque_nm = NAN
        self.thigh_angle_deg = 90.0
        self.thigh_velocity_deg_s = 0.0
        self.sound_thigh_angle_deg = 90.0
        self.sound_thigh_velocity_deg_s = 0.0
        self.sound_shank_angle_deg = 90.0
        self.sound_shank_velocity_deg_s = 0.0
        self.reference_knee_angle_deg = NAN
        self.reference_knee_velocity_deg_s = NAN
        self.heel_strike = False
        self.toe_off = False
        self.board_estop = False
        self.falls = 0
        self.fallen = False
        self.contacts = -1
        self.hip_height_m = NAN
        self.trunk_angle_deg = NAN
        self.foot_angle_deg = NAN
        self.sound_foot_angle_deg = NAN


class Command(_Record):
    """One tick's output.

    Attributes
    ----------
    t_ns : int
        Time of the frame this command answers, ns.
    knee_torque_nm : float
        Commanded knee torque after the safety layer, flexion positive.
    mode : DriveMode
        Drive mode requested from the actuator.
    tau_impedance_nm, tau_adaptive_nm : float
        Impedance moment (eq. 1 or 2) and adaptive moment tau_a (eq. 9), before safety.
    gait_state : int
        FSM state 1-4 after this tick.
    events : int
        `controller.law.safety.Event` flags raised this tick (0: none).
    reference_knee_angle_deg : float
        Reference knee angle used this tick (NaN if none).
    """

    __slots__ = (
        "t_ns", "knee_torque_nm", "mode", "tau_impedance_nm", "tau_adaptive_nm",
        "gait_state", "events", "reference_knee_angle_deg",
    )

    def __init__(self) -> None:
        self.t_ns = 0
        self.knee_torque_nm = 0.0
        self.mode = DriveMode.PASSIVE_DAMPING
        self.tau_impedance_nm = 0.0
        self.tau_adaptive_nm = 0.0
        self.gait_state = 1
        self.events = 0
        self.reference_knee_angle_deg = NAN
