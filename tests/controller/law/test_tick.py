"""The whole tick: bumpless schedule changes, purity, no per-tick allocation of containers."""


import pytest

from controller.law import TickState, compile_config, step
from controller.law.params import ControllerConfig, GainSchedule, parse

from ...support.helpers import bytes_kept, frame


def _schedule(**state2):
    d = GainSchedule(impedance="viscimp").model_dump(mode="json")
    d["state2"].update(state2)
    d["version"] = 2
    return parse(GainSchedule, d)


def test_new_schedule_takes_effect_at_the_next_entry_into_the_state():
    old = compile_config(ControllerConfig(schedule=GainSchedule(impedance="viscimp")))
    new = compile_config(ControllerConfig(schedule=_schedule(K=4.0)))
    st = TickState(old, 12.0, gait_state=2)
    for i in range(50):
        st, cmd = step(st, frame(i, 12.0, 0.0), old)
    before = cmd.tau_impedance_nm
    assert before == pytest.approx(2.09 * (7 - 12.0))
    st, cmd = step(st, frame(50, 12.0, 0.0), new)        # still in state 2: old gains
    assert cmd.tau_impedance_nm == pytest.approx(before)
    # walk once round the cycle: 2 -> 3 -> 4 -> 1 -> 2 with the new config
    for i, (th, dth) in enumerate([(25, 10), (55, -1), (10, -50), (12, 10), (12, 0)]):
        st, cmd = step(st, frame(51 + i, th, dth), new)
    assert cmd.gait_state == 2
    assert cmd.tau_impedance_nm == pytest.approx(4.0 * (7 - 12.0))


def test_a_gain_change_never_steps_the_torque_beyond_the_rate_limit():
    old = compile_config(ControllerConfig(schedule=GainSchedule(impedance="viscimp")))
    new = compile_config(ControllerConfig(schedule=_schedule(K=10.0, theta_set_deg=60)))
    st = TickState(old, 15.0, gait_state=1)
    prev = None
    cfg = old
    for i in range(400):
        if i == 100:
            cfg = new
        theta = 15.0 + 10.0 * (i / 400)
        st, cmd = step(st, frame(i, theta, 25.0), cfg)
        if prev is not None:
            assert abs(cmd.knee_torque_nm - prev) <= 5.0 + 1e-9
        prev = cmd.knee_torque_nm


def test_step_is_deterministic_in_its_inputs():
    cfg = compile_config(ControllerConfig(gain_scale=5))

    def run():
        st = TickState(cfg, 1.0)
        out = []
        for i in range(300):
            st, cmd = step(st, frame(i, 1.0 + 0.1 * i, 100.0 - i), cfg)
            out.append((cmd.knee_torque_nm, cmd.gait_state, cmd.events))
        return out

    assert run() == run()


def test_step_returns_the_preallocated_records():
    cfg = compile_config(ControllerConfig())
    st = TickState(cfg, 0.0)
    f = frame(0, 1.0, 0.0)
    st2, c1 = step(st, f, cfg)
    st3, c2 = step(st2, f, cfg)
    assert st2 is st and st3 is st and c1 is c2


@pytest.mark.parametrize("model", ["viscimp", "neurimp"])
def test_step_allocates_no_lasting_memory(model):
    cfg = compile_config(ControllerConfig(schedule=GainSchedule(impedance=model)))
    st = TickState(cfg, 0.0)
    frames = [frame(i, 5.0 + (i % 50), 30.0 - (i % 60)) for i in range(2000)]
    for f in frames[:200]:
        step(st, f, cfg)
    def run():
        for f in frames:
            step(st, f, cfg)

    grown = bytes_kept(run)
    assert grown < 4096, f"{grown} bytes kept after 2000 ticks"
