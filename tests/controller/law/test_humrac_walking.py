"""HuMRAC in continuous simulated walking: 60 s without drift, live on/off mid-stride."""

import math

import numpy as np
import pytest

from controller.law import TickState, compile_config, step
from controller.law.params import ControllerConfig, GainSchedule, HumracParams
from controller.sim.walking import WalkingOptions, WalkingSim


def _walk(seconds, cfg_for_tick, seed=1):
    sim = WalkingSim(WalkingOptions(seed=seed, stride_cv=0.02, noise_angle_deg=0.2, noise_rate_deg_s=2.0))
    sim.start()
    f = sim.read()
    st = TickState(cfg_for_tick(0), f.knee_angle_deg)
    n = int(seconds * 1000)
    out = np.zeros((n, 6))
    for i in range(n):
        f = sim.read()
        st, c = step(st, f, cfg_for_tick(i))
        sim.write(c)
        out[i] = (c.tau_adaptive_nm, c.knee_torque_nm, max(abs(k) for k in st.hum.k + st.hum.k_sw),
                  f.knee_angle_deg, c.gait_state, f.reference_knee_angle_deg)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("reference", ["given", "clme"])
def test_sixty_seconds_of_walking_without_drift(reference):
    cfg = compile_config(ControllerConfig(schedule=GainSchedule(impedance="neurimp"), humrac_enabled=True,
                                          humrac=HumracParams(reference=reference)))
    out = _walk(60.0, lambda i: cfg)
    assert np.isfinite(out).all()
    assert np.abs(out[:, 0]).max() <= cfg.source.limits.adaptive_torque_max_nm
    assert np.abs(out[:, 1]).max() <= cfg.source.limits.torque_max_nm
    # the estimate is reset at every stance/swing fade: its size in the last 10 s is no larger
    # than in the first 20 s (no drift across strides)
    first, last = out[:20_000, 2].max(), out[-10_000:, 2].max()
    assert last <= 1.5 * first + 1.0, (first, last)


def test_switching_humrac_on_and_off_mid_stride_has_no_torque_step():
    on = compile_config(ControllerConfig(humrac_enabled=True, humrac=HumracParams(reference="given", fade_s=0.1)))
    off = compile_config(ControllerConfig(humrac_enabled=False, humrac=HumracParams(reference="given", fade_s=0.1)))
    # off for 2 s, on for 3 s, off again: switch times fall mid-stride
    out = _walk(7.0, lambda i: on if 2000 <= i < 5000 else off)
    ta, tau = out[:, 0], out[:, 1]
    assert np.all(ta[:2000] == 0.0)
    assert np.abs(ta[2000:5000]).max() > 1.0                  # it did act
    assert abs(ta[2000]) < 1.0                                 # no step at switch-on
    d_ta = np.abs(np.diff(ta[4999:5200]))
    assert d_ta.max() <= np.abs(ta[4999]) * 0.001 / 0.1 + 1e-6  # a linear fade-out at switch-off
    assert np.all(ta[5100:] == 0.0)
    assert np.abs(np.diff(tau)).max() <= 5000 * 0.001 + 1e-9     # the commanded torque never steps
    assert math.isfinite(tau.sum())
