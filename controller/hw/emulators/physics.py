"""What moves the emulated devices: the kinematics they read, and the physics the board's actuator drives.

Every physics offers `Kinematics`: the board's encoder reads the knee, each IMU its segment.
A closed-loop physics (`coupled`: the virtual patient, the walking simulator's leg) is also
`TorqueDriven`: the board's series-elastic actuator drives it in 1 ms steps. `replay.Gait`
(recorded kinematics, standing, a locked knee) is not: its joint moves whatever the torque.
The board checks which it has been given once, when it is built.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable


class Kinematics(Protocol):
    """Sagittal kinematics of both legs at rig time ``t_s`` (a closed-loop physics reports its present)."""

    def segment(self, seg: str, side: str, t_s: float) -> tuple[float, float, float, float]:
        """(theta_deg, omega_rad_s, ax_m_s2, ay_m_s2) of segment ``seg`` ("foot", "leg", "thigh") of leg ``side``."""
        ...

    def knee(self, side: str, t_s: float) -> tuple[float, float]:
        """(knee flexion deg, knee velocity deg/s) of leg ``side``."""
        ...


@runtime_checkable
class TorqueDriven(Kinematics, Protocol):
    """A simulated leg the board's actuator drives: 1 ms steps under the spring torque, caught up to the rig's clock.

    Each step the board integrates the actuator in ``SUB_STEPS`` sub-steps against the knee
    (``knee_rad``, extrapolated with ``knee_rad_s``) and passes the mean spring torque to `step`.
    """

    DT_S: float
    SUB_STEPS: int
    knee_deg: float
    knee_rad: float
    knee_rad_s: float

    def due(self, now_s: float) -> int:
        """1 ms steps due by rig time ``now_s``."""
        ...

    def step(self, tau_nm: float) -> None:
        """Advance the leg by 1 ms under the flexion-positive knee torque ``tau_nm``."""
        ...

    def truth(self) -> dict[str, Any]:
        """Ground truth of the simulated leg now, for tests."""
        ...
