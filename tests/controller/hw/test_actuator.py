"""The series-elastic actuator's physics: the patient's 1 ms update is the emulator's sub-steps."""

import math

from controller.sea import SeriesElasticActuator, default_actuator


def test_advance_is_n_steps_bit_for_bit_and_returns_their_mean_spring_torque():
    a, b = SeriesElasticActuator(default_actuator()), SeriesElasticActuator(default_actuator())
    a.reset(0.3)
    b.reset(0.3)
    th, w = 0.3, 2.0
    for k in range(200):
        i_a = 15.0 * math.sin(0.05 * k) + (40.0 if k == 100 else 0.0)    # one step beyond the current limit
        acc = 0.0
        for j in range(1, 5):
            th_j = th + w * (j * 0.00025)
            a.step(0.00025, i_a, th_j)
            acc += a.spring_torque_nm(th_j)
        mean = b.advance(0.00025, 4, i_a, th, w)
        if k == 100:
            assert b.current_a == default_actuator().current_limit_a     # clamped as step clamps it
        assert mean == acc / 4
        assert (b.theta_m_rad, b.omega_m_rad_s, b.current_a) == (a.theta_m_rad, a.omega_m_rad_s, a.current_a)
        th += w * 0.001
    assert abs(mean) > 0.1                 # the spring is loaded: the comparison is not of zeros
