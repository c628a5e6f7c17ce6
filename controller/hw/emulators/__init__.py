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

Modules: `faults` (`Fault`, `parse_faults`, `Device`: what the rig drives, and its fault state),
`physics` (`Kinematics`, what the devices read; `TorqueDriven`, a physics the board's actuator
drives), `replay` (`Gait`, Winter's stride played back), `coupled` (`PatientGait`, `SimGait`:
closed-loop physics), `board` (`KneeBoardEmulator`, on `controller.sea.SeriesElasticActuator`),
`imu` (`YostEmulator`), `pty` (`Pty`), `rig` (`EmulatorRig`, `emulated_profile`, the 1 kHz rig loop).
"""

from .faults import FAULT_KINDS, Fault, parse_faults
from .rig import PHYSICS, EmulatorRig, emulated_profile

__all__ = ["FAULT_KINDS", "PHYSICS", "EmulatorRig", "Fault", "emulated_profile", "parse_faults"]
