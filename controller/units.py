"""Unit conversions and physical constants, in one place.

Multiply by a factor rather than call a function in real-time code: ``x_deg * RAD_PER_DEG`` is
what ``math.radians`` computes (the same double, ``x * (pi / 180)``), without the call.
"""

import math

#: degrees per radian (``math.degrees(1.0)``)
DEG_PER_RAD = 180.0 / math.pi
#: radians per degree (``math.radians(1.0)``)
RAD_PER_DEG = math.pi / 180.0
#: gravitational acceleration, m/s^2 (the value the gait data and the models were built with)
G_M_S2 = 9.81
