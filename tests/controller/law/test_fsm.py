"""The FSM transition table of Table I, including the edge values."""

import math

import pytest

from controller.law.fsm import next_state
from controller.law.params import GainSchedule

S = GainSchedule()
TH = tuple(S.state(i).exit_theta_deg for i in (1, 2, 3, 4))
DTH = tuple(math.nan if S.state(i).exit_dtheta_deg_s is None else S.state(i).exit_dtheta_deg_s for i in (1, 2, 3, 4))


@pytest.mark.parametrize(("s", "theta", "dtheta", "expected"), [
    # 1 -> 2: theta > 10 and dtheta > 5.7
    (1, 10.0, 50.0, 1), (1, 10.001, 50.0, 2), (1, 30.0, 5.7, 1), (1, 30.0, 5.71, 2), (1, 9.0, 100.0, 1),
    # 2 -> 3: theta > 20 and dtheta > 5.7
    (2, 20.0, 50.0, 2), (2, 20.001, 50.0, 3), (2, 25.0, 5.7, 2), (2, 25.0, -10.0, 2),
    # 3 -> 4: theta > 50 and dtheta < 0
    (3, 50.0, -1.0, 3), (3, 50.001, -1.0, 4), (3, 60.0, 0.0, 3), (3, 60.0, 10.0, 3),
    # 4 -> 1: theta < 15
    (4, 15.0, -100.0, 4), (4, 14.999, -100.0, 1), (4, 14.0, 100.0, 1),
])
def test_transition_table(s, theta, dtheta, expected):
    assert next_state(s, theta, dtheta, TH, DTH) == expected


def test_at_most_one_transition_per_tick():
    # values that satisfy 1->2 and 2->3 at once still advance a single state
    assert next_state(1, 60.0, 100.0, TH, DTH) == 2


def test_no_backward_transitions():
    for s in (2, 3, 4):
        for theta in (-10.0, 0.0, 5.0, 9.0):
            for dtheta in (-500.0, -6.0, 0.0):
                assert next_state(s, theta, dtheta, TH, DTH) in (s, s % 4 + 1)
    # standing in late stance, knee back below 10 deg: stays in 2 (no 2 -> 1)
    assert next_state(2, 5.0, -20.0, TH, DTH) == 2


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nonfinite_inputs_do_not_transition_spuriously(bad):
    for s in (1, 2, 3):
        assert next_state(s, math.nan, bad, TH, DTH) == s


def test_thresholds_come_from_the_schedule():
    th = (30.0, 40.0, 60.0, 5.0)
    assert next_state(1, 20.0, 50.0, th, DTH) == 1
    assert next_state(1, 31.0, 50.0, th, DTH) == 2
    assert next_state(4, 10.0, 0.0, th, DTH) == 4
