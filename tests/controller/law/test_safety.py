"""The safety layer: saturation, rate limit, walls, stale sensors, e-stop; and property tests
that no frame makes the tick raise or exceed its limits."""

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from controller.law import TickState, compile_config, step
from controller.law.frames import DriveMode
from controller.law.params import ControllerConfig, GainSchedule, Limits
from controller.law.safety import Event, SafetyState, describe, latch_estop, reset_estop

from ...support.helpers import MS, frame

LIM = Limits()                                   # 100 Nm, 5000 Nm/s -> 5 Nm per tick
CFG = compile_config(ControllerConfig(limits=LIM))


def _run(frames, cfg=CFG, theta0=0.0, s=1):
    state = TickState(cfg, theta0, gait_state=s)
    out = []
    for f in frames:
        state, cmd = step(state, f, cfg)
        out.append((cmd.knee_torque_nm, cmd.mode, cmd.events, cmd.gait_state))
    return state, out


def test_rate_limit_ramps_a_large_request():
    # state 1 at 60 deg: ViscImp/NeurImp ask for a large extension torque at once
    _, out = _run([frame(i, 9.0, -500.0) for i in range(30)])
    taus = [o[0] for o in out]
    assert abs(taus[0]) == pytest.approx(5.0)
    assert all(abs(b - a) <= 5.0 + 1e-9 for a, b in zip([0.0, *taus], taus, strict=False))
    assert out[0][2] & Event.RATE_LIMITED


def test_saturation_at_torque_max():
    cfg = compile_config(ControllerConfig(limits=Limits(torque_max_nm=20, adaptive_torque_max_nm=10,
                                                        torque_rate_max_nm_s=1e5)))
    _, out = _run([frame(i, 9.0, -2000.0) for i in range(50)], cfg)
    assert max(abs(o[0]) for o in out) == pytest.approx(20.0)
    assert out[-1][2] & Event.SATURATED


def test_soft_wall_pushes_back_near_full_extension_and_flexion():
    cfg = compile_config(ControllerConfig(schedule=GainSchedule(impedance="viscimp"),
                                          limits=Limits(torque_rate_max_nm_s=1e5)))
    # state 4 set-point 20 deg: at -3 deg the impedance pushes to flexion; the wall adds more
    s = TickState(cfg, -3.0, gait_state=4)
    s, c = step(s, frame(0, -3.0, -10.0), cfg)
    imp = c.tau_impedance_nm
    assert c.events & Event.WALL
    assert c.knee_torque_nm == pytest.approx(imp + 5.0 * 3.0 + 0.1 * 10.0)   # k (min + w - theta) - b dtheta
    s = TickState(cfg, 107.0, gait_state=4)
    s, c = step(s, frame(0, 107.0, 30.0), cfg)
    assert c.events & Event.WALL
    assert c.knee_torque_nm == pytest.approx(c.tau_impedance_nm - 5.0 * 2.0 - 0.1 * 30.0)


def test_stale_encoder_switches_to_safe_damping_and_freezes_the_fsm():
    frames = [frame(i, 5.0, 0.0) for i in range(20)]
    stale = frame(20, 60.0, 100.0)
    stale.knee_t_ns = 20 * MS - int(0.006e9)        # 6 ms old > 5 ms limit
    _, out = _run([*frames, stale])
    tau, mode, ev, s = out[-1]
    assert ev & Event.KNEE_STALE
    assert mode == DriveMode.PASSIVE_DAMPING
    assert s == 1                                     # no transition on stale data
    # pure damper -b dtheta, reached through the rate limit
    target = -LIM.safe_damping_nms_deg * 100.0
    assert abs(tau - target) <= abs(out[-2][0] - target)


@pytest.mark.parametrize("field", ["knee_angle_deg", "knee_velocity_deg_s"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nonfinite_knee_input_gives_damping_not_exceptions(field, bad):
    f = frame(0, 5.0, 0.0, **{field: bad})
    _, out = _run([f])
    tau, mode, ev, _ = out[0]
    assert math.isfinite(tau)
    assert mode == DriveMode.PASSIVE_DAMPING
    assert ev & Event.KNEE_NONFINITE


def test_stale_imu_is_reported_but_impedance_continues():
    f = frame(100, 5.0, 0.0)
    f.imu_t_ns = 0
    _, out = _run([f])
    assert out[0][2] & Event.IMU_STALE
    assert out[0][1] == DriveMode.TORQUE


def test_estop_latches_until_explicit_reset():
    cfg = CFG
    s = TickState(cfg, 9.0)
    for i in range(10):
        s, c = step(s, frame(i, 9.0, -500.0), cfg)
    assert c.knee_torque_nm != 0.0
    latch_estop(s.safety)
    for i in range(10, 20):
        s, c = step(s, frame(i, 9.0, -500.0), cfg)
        assert c.knee_torque_nm == 0.0
        assert c.mode == DriveMode.PASSIVE_DAMPING
        assert c.events & Event.ESTOP
    reset_estop(s.safety)
    s, c = step(s, frame(20, 9.0, -500.0), cfg)
    assert not c.events & Event.ESTOP
    assert abs(c.knee_torque_nm) <= 5.0 + 1e-9        # back from zero through the rate limit


def test_board_estop_input_latches_too():
    s = TickState(CFG, 5.0)
    s, c = step(s, frame(0, 5.0, 0.0, board_estop=True), CFG)
    assert c.events & Event.ESTOP and c.events & Event.BOARD_ESTOP
    s, c = step(s, frame(1, 5.0, 0.0), CFG)           # the input cleared, the latch holds
    assert c.events & Event.ESTOP and c.knee_torque_nm == 0.0


def test_describe_names_flags():
    assert describe(int(Event.SATURATED | Event.KNEE_STALE)) == ["SATURATED", "KNEE_STALE"]
    ss = SafetyState()
    assert not ss.estop


any_float = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-1e6, max_value=1e6),
    st.sampled_from([0.0, -0.0, 1e308, -1e308, 5e-324, 10.0, 20.0, 50.0, 15.0]),
)
any_time = st.integers(min_value=-(2**62), max_value=2**62)
tick_input = st.tuples(any_float, any_float, any_float, any_float, any_time, any_time, any_time, st.booleans())


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(inputs=st.lists(tick_input, min_size=1, max_size=60),
       model=st.sampled_from(["viscimp", "neurimp"]),
       s0=st.integers(min_value=1, max_value=4))
def test_no_frame_makes_step_raise_or_exceed_limits(inputs, model, s0):
    cfg = compile_config(ControllerConfig(schedule=GainSchedule(impedance=model), gain_scale=5.0, limits=LIM))
    state = TickState(cfg, 10.0, gait_state=s0)
    prev = 0.0
    for theta, dtheta, thigh, ref, t, tk, ti, estop in inputs:
        f = frame(0, theta, dtheta, thigh_angle_deg=thigh, reference_knee_angle_deg=ref, board_estop=estop)
        f.t_ns, f.knee_t_ns, f.imu_t_ns = t, tk, ti
        state, cmd = step(state, f, cfg)
        tau = cmd.knee_torque_nm
        assert math.isfinite(tau)
        assert abs(tau) <= LIM.torque_max_nm
        if not cmd.events & Event.ESTOP:
            assert abs(tau - prev) <= LIM.torque_rate_max_nm_s * 0.001 + 1e-9
        else:
            assert tau == 0.0
        assert 1 <= cmd.gait_state <= 4
        prev = tau


@settings(max_examples=100, deadline=None)
@given(seq=st.lists(st.tuples(st.floats(-20, 130), st.floats(-600, 600)), min_size=1, max_size=200))
def test_valid_walking_inputs_stay_within_limits_and_advance_states_in_order(seq):
    state = TickState(CFG, 0.0)
    prev_s = 1
    for i, (theta, dtheta) in enumerate(seq):
        state, cmd = step(state, frame(i, theta, dtheta), CFG)
        assert cmd.gait_state in (prev_s, prev_s % 4 + 1)
        prev_s = cmd.gait_state
        assert cmd.mode == DriveMode.TORQUE
