"""Gait states and the pure transition function (Table I).

States: 1 early-mid stance, 2 late stance, 3 swing flexion, 4 late swing. Transitions, all
strict inequalities with the thresholds of the schedule (Table I defaults in brackets)::

    1 -> 2   theta > exit_theta[1] (10 deg)  and  dtheta > exit_dtheta[1] (5.7 deg/s)
    2 -> 3   theta > exit_theta[2] (20 deg)  and  dtheta > exit_dtheta[2] (5.7 deg/s)
    3 -> 4   theta > exit_theta[3] (50 deg)  and  dtheta < exit_dtheta[3] (0 deg/s)
    4 -> 1   theta < exit_theta[4] (15 deg)

At most one transition per call and never backwards: the velocity conditions are what keep
the knee from falling back from 2 to 1 while standing (Sec. II-A). A NaN input compares false
and so never causes a transition.
"""

from __future__ import annotations

STATE_NAMES = {1: "early-mid stance", 2: "late stance", 3: "swing flexion", 4: "late swing"}


def next_state(s: int, theta_deg: float, dtheta_deg_s: float,
               exit_theta_deg: tuple[float, ...], exit_dtheta_deg_s: tuple[float, ...]) -> int:
    """The gait state after this tick.

    Parameters
    ----------
    s : int
        Current state, 1-4.
    theta_deg, dtheta_deg_s : float
        Knee angle (deg, flexion positive) and velocity (deg/s).
    exit_theta_deg, exit_dtheta_deg_s : tuple of 4 float
        Exit thresholds of states 1-4 (index ``s - 1``); the velocity of state 4 is unused.
    """
    i = s - 1
    if s == 1 or s == 2:
        if theta_deg > exit_theta_deg[i] and dtheta_deg_s > exit_dtheta_deg_s[i]:
            return s + 1
    elif s == 3:
        if theta_deg > exit_theta_deg[2] and dtheta_deg_s < exit_dtheta_deg_s[2]:
            return 4
    elif theta_deg < exit_theta_deg[3]:
        return 1
    return s
