"""The hardware profile: ports, encoders, calibration, actuator constants, torque-loop gains.

A profile is a JSON (or TOML) file validated into the frozen `HardwareProfile`; every refused
field is named with its value and bound (`controller.errors.ParameterError`). Example:
``controller/hw/profiles/emulated.json`` (the emulators write their own with real pty paths).
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from ..errors import ParameterError
from ..law.params import parse
from ..sea import Actuator, TorqueLoop

__all__ = ["BAUD_RATES", "IMU_NAMES", "Actuator", "Calibration", "HardwareProfile", "ImuPort", "Segment", "Side",
           "TorqueLoop", "load_profile", "save_profile"]

Segment = Literal["thigh", "shank", "foot"]
Side = Literal["left", "right"]
#: The six IMU positions, prosthetic-side independent names.
IMU_NAMES = ("foot_left", "shank_left", "thigh_left", "foot_right", "shank_right", "thigh_right")
BAUD_RATES = (115200, 230400, 460800, 921600, 1000000, 2000000)


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class ImuPort(_Frozen):
    """One 3-Space sensor: where it is plugged and which sensor it must be."""

    port: str = Field(min_length=1, description="device path, e.g. /dev/serial/by-id/...")
    baud: int = Field(default=921600, description="line rate, baud; >= 460800 for 1 kHz streaming")
    serial_number: int | None = Field(default=None, ge=0, le=0xFFFFFFFF,
                                      description="expected sensor serial number (0xED); none: accept any")
    interval_us: int = Field(default=1000, ge=1000, le=100_000,
                             description="streaming interval, us, 1000..100000 (firmware clamps below 1000)")

    @model_validator(mode="after")
    def _check(self) -> ImuPort:
        if self.baud not in BAUD_RATES:
            raise ValueError(f"baud {self.baud} is not one of {BAUD_RATES}")
        # header 8 B + gyro 12 B + accel 12 B at 10 bits per byte
        need = 32 * 10 * 1e6 / self.interval_us
        if self.baud < need:
            raise ValueError(f"baud {self.baud} cannot carry a 32-byte packet every {self.interval_us} us "
                             f"(needs >= {need:.0f}); raise the baud rate or the interval")
        return self


class Calibration(_Frozen):
    """Encoder offsets and directions (from the static calibration)."""

    knee_offset_counts: int = Field(default=0, ge=0, description="knee encoder count at 0 deg flexion")
    knee_direction: Literal[1, -1] = Field(default=1, description="+1 if counts rise with flexion, else -1")
    spring_offset_deg: float = Field(default=0.0, ge=-30, le=30,
                                     description="spring deflection read at zero torque, deg (joint side)")


class HardwareProfile(_Frozen):
    """Everything `AngelaaHardware` needs to run the real knee.

    The knee board streams SAMPLEs at 1 kHz and is commanded every tick (docs/board-protocol.md);
    the six IMUs stream corrected gyro and accelerometer (Yost binary protocol 2.0).
    """

    version: int = Field(default=1, ge=1, le=1, description="profile format version")
    name: str = Field(default="angelaa", min_length=1)
    board_port: str = Field(min_length=1, description="knee board device path")
    board_baud: int = Field(default=921600, description="knee board line rate, baud (>= 230400)")
    imus: dict[str, ImuPort] = Field(description=f"the IMUs by position: {', '.join(IMU_NAMES)}")
    prosthetic_side: Side = Field(default="right", description="side of the exoprosthesis")
    knee_encoder_bits: int = Field(default=17, ge=10, le=24, description="absolute knee encoder resolution, bits")
    calibration: Calibration = Field(default_factory=Calibration)
    actuator: Actuator
    torque_loop: TorqueLoop
    torque_hold_s: float = Field(default=0.003, gt=0, le=0.02,
                                 description="without a fresh board sample for this long the plant "
                                             "itself replaces TORQUE by passive damping, s")
    imu_dead_s: float = Field(default=0.25, gt=0, le=5,
                              description="no IMU packet for this long: dead, reconfigure it, s "
                                          "(staleness for control is the safety layer's imu_stale_s)")
    reconnect_period_s: float = Field(default=0.2, gt=0, le=10, description="retry period of a lost port, s")
    knee_velocity_tau_s: float = Field(default=0.003, gt=0, le=0.1,
                                       description="low-pass time constant of the knee velocity, s")
    complementary_tau_s: float = Field(default=2.0, gt=0, le=60,
                                       description="complementary filter time constant (Seel 2014), s")

    @model_validator(mode="after")
    def _check(self) -> HardwareProfile:
        unknown = set(self.imus) - set(IMU_NAMES)
        if unknown:
            raise ValueError(f"unknown IMU position(s) {sorted(unknown)}; use {', '.join(IMU_NAMES)}")
        side = self.prosthetic_side
        opposite = "left" if side == "right" else "right"
        need = {f"thigh_{side}", f"foot_{side}", f"thigh_{opposite}", f"shank_{opposite}"}
        missing = need - set(self.imus)
        if missing:
            raise ValueError(f"IMU(s) {sorted(missing)} are required (prosthetic thigh and foot, "
                             "sound thigh and shank)")
        if self.board_baud not in BAUD_RATES or self.board_baud < 230400:
            raise ValueError(f"board_baud {self.board_baud}: a SAMPLE every 1 ms needs >= 230400 "
                             f"and one of {BAUD_RATES}")
        if self.calibration.knee_offset_counts >= 1 << self.knee_encoder_bits:
            raise ValueError("calibration.knee_offset_counts must be below 2**knee_encoder_bits")
        ports = [self.board_port] + [p.port for p in self.imus.values()]
        if len(set(ports)) != len(ports):
            raise ValueError("every device needs its own port; two share one")
        return self

    @property
    def knee_counts_per_rev(self) -> int:
        """Knee encoder counts per joint turn."""
        return 1 << self.knee_encoder_bits

    @property
    def knee_deg_per_count(self) -> float:
        """Knee angle per encoder count, deg."""
        return 360.0 / self.knee_counts_per_rev

    @property
    def motor_rad_per_count(self) -> float:
        """Motor angle per motor encoder count, rad."""
        return 2 * math.pi / self.actuator.motor_counts_per_rev


def load_profile(path: str | Path) -> HardwareProfile:
    """Read and validate a hardware profile (``.json`` or ``.toml``).

    Raises
    ------
    ParameterError
        The file is missing, not JSON/TOML, or a field is out of bounds (each one is named).
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ParameterError([{"field": "(file)", "value": str(path), "bound": None,
                               "message": f"cannot read the hardware profile: {exc.strerror}"}]) from None
    try:
        data = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ParameterError([{"field": "(file)", "value": str(path), "bound": None,
                               "message": f"not valid {path.suffix.lstrip('.') or 'JSON'}: {exc}"}]) from None
    return parse(HardwareProfile, data)


def save_profile(profile: HardwareProfile, path: str | Path) -> None:
    """Write ``profile`` as JSON (round-trips through `load_profile`)."""
    Path(path).write_text(json.dumps(profile.model_dump(mode="json"), indent=2) + "\n")
