"""The virtual patient as the product drives it: its frame also carries the body.

`PatientPlant` is `controller.sim.patient.VirtualPatient` whose ``read`` fills the frame's
whole-body fields, which reach the telemetry ring, the recordings and the 3D view: falls so far,
being down after a fall, ground contact of each heel and toe (`controller.law.frames.Contact`),
hip height, trunk and foot angles. The hardware leaves them at their "not measured" defaults.
Real-time: a few float reads of the MuJoCo state per tick (two small lists, as the patient's
own ``read`` takes them; about 1 us on top of it).

Angles from the planar model's joints (``controller.sim.patient.body``: trunk pitch and hips,
ankles counter-clockwise about -y, knees flexion-positive about +y): the trunk stands at
90 deg + pitch, a foot's absolute angle (flat 0, toe up > 0) is pitch + hip - knee + ankle.
"""

from __future__ import annotations

from ..law.frames import Contact, SensorFrame
from ..units import DEG_PER_RAD, G_M_S2
from .patient import PatientOptions, VirtualPatient
from .patient import body as B

#: Load under a heel or toe sphere that counts as contact, share of body weight (as
#: `VirtualPatient.contacts`).
CONTACT_BW = 0.005
_P_HEEL, _P_TOE = int(Contact.PROSTHETIC_HEEL), int(Contact.PROSTHETIC_TOE)
_S_HEEL, _S_TOE = int(Contact.SOUND_HEEL), int(Contact.SOUND_TOE)


class PatientPlant(VirtualPatient):
    """`VirtualPatient` with the whole body in its frame (a `controller.runtime.plant.Plant`)."""

    def __init__(self, options: PatientOptions | None = None) -> None:
        super().__init__(options)
        self._contact_n = CONTACT_BW * G_M_S2 * self.mass_kg
        self._hip0_m = self.geometry.hip_height_m
        self._qpos, self._touch_n = self.data.qpos, self.data.sensordata   # views, made once

    def read(self) -> SensorFrame:
        """The patient's frame plus falls, contacts, hip height, trunk and foot angles."""
        # realtime: two small lists (as the patient's own read), cheaper than nine numpy reads
        f = VirtualPatient.read(self)
        q = self._qpos.tolist()
        t = self._touch_n.tolist()
        n = self._contact_n
        f.falls = self.falls
        f.fallen = self.fallen
        f.contacts = ((_P_HEEL if t[B.S_P_HEEL] > n else 0) | (_P_TOE if t[B.S_P_TOE] > n else 0)
                      | (_S_HEEL if t[B.S_S_HEEL] > n else 0) | (_S_TOE if t[B.S_S_TOE] > n else 0))
        pitch = q[B.Q_PITCH]
        f.hip_height_m = self._hip0_m + q[B.Q_Z]
        f.trunk_angle_deg = 90.0 + pitch * DEG_PER_RAD
        f.foot_angle_deg = (pitch + q[B.Q_P_HIP] - q[B.Q_P_KNEE] + q[B.Q_P_ANKLE]) * DEG_PER_RAD
        f.sound_foot_angle_deg = (pitch + q[B.Q_S_HIP] - q[B.Q_S_KNEE] + q[B.Q_S_ANKLE]) * DEG_PER_RAD
        return f
