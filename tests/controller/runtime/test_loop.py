"""The 1 kHz loop: missed deadlines, commands applied or refused, real-time set-up, process life cycle.

Timing figures are measured by ``kneetune bench loop``, not asserted here; these tests check
behaviour that holds however noisy the machine is.
"""

from __future__ import annotations

import gc
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from controller.law.params import ControllerConfig, GainSchedule
from controller.runtime import loop as rt
from controller.runtime.ipc import Lifecycle, RingReader, Segment
from controller.sim.walking import WalkingSim

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..", ".."))


class StallingSim(WalkingSim):
    """The walking simulator, but one `write` takes ``stall_s`` (a stuck driver call)."""

    def __init__(self, stall_at: int, stall_s: float):
        super().__init__()
        self.stall_at, self.stall_s = stall_at, stall_s
        self.reads = self.writes = 0

    def read(self):
        self.reads += 1
        return super().read()

    def write(self, command):
        self.writes += 1
        super().write(command)
        if self.writes == self.stall_at:
            time.sleep(self.stall_s)


@pytest.fixture
def segment():
    seg = Segment.create(1024)
    yield seg
    seg.close()
    seg.unlink()


def test_missed_deadlines_are_counted_and_skipped_not_caught_up(segment):
    plant = StallingSim(stall_at=200, stall_s=0.0045)
    lp = rt.Loop(plant, ControllerConfig(), segment)
    lp.warm()
    stats = lp.run(max_ticks=400)
    rec = RingReader(segment, start="oldest").read_new().records
    ticks = rec["tick"]
    # the law ran exactly once per executed tick: no second run to catch up
    assert stats.count == 400 == plant.writes == plant.reads - 1 == rec.size
    # the stall skipped at least 3 deadlines right after the stalled tick
    gap = int(ticks[200] - ticks[199])
    assert gap >= 4
    assert rec["overruns"][200] - rec["overruns"][199] == gap - 1
    assert rec["lateness_ns"][200] >= 3 * rt.PERIOD_NS
    # every skipped schedule slot is an overrun, and nothing else is
    assert stats.overruns == int(ticks[-1]) + 1 - stats.count == rec["overruns"][-1]
    assert (np.diff(ticks) >= 1).all()
    assert stats.late_1ms >= 1
    s = stats.summary()
    assert s["ticks"] == 400 and s["overruns"] == stats.overruns


def test_warm_up_leaves_no_trace(segment):
    lp = rt.Loop(WalkingSim(), ControllerConfig(), segment)
    cfg = lp.config
    lp.warm()
    assert lp.config == cfg and lp.state is None
    assert RingReader(segment).write_count() == 0


def _loop_with_state() -> rt.Loop:
    lp = rt.Loop(WalkingSim(), ControllerConfig())
    from controller import law

    lp.state = law.TickState(lp.tcfg, 5.0)
    return lp


@pytest.mark.parametrize("command", [
    {"op": "set_schedule", "schedule": {"version": 2, "state2": {"exit_theta_deg": 1.0}}},
    {"op": "set_schedule", "schedule": "not a schedule"},
    {"op": "set_schedule", "schedule": {"version": 5}},
    {"op": "set_impedance", "model": "viscimp", "expected_version": 0},
    {"op": "set_humrac", "enabled": 1},
    {"op": "trial_start", "trial_id": -3},
    {"op": "trial_start", "trial_id": True},
    {"op": "nonsense"},
])
def test_refused_command_changes_nothing(command):
    lp = _loop_with_state()
    cfg, tcfg, flags = lp.config, lp.tcfg, lp._base_flags
    ok, reason, _ = lp.handle(command)
    assert not ok and reason
    assert lp.config is cfg and lp.tcfg is tcfg and lp._base_flags == flags
    assert lp.trial_id == 0 and not lp.state.safety.estop


def test_accepted_schedule_is_compiled_for_the_next_tick():
    lp = _loop_with_state()
    doc = GainSchedule(version=2).model_dump()
    doc["state1"]["K"] = 1.0
    ok, reason, detail = lp.handle({"op": "set_schedule", "schedule": doc})
    assert ok, reason
    assert detail["version"] == 2 and lp.tcfg.version == 2 and lp.tcfg.gains[0][0] == 1.0
    assert lp.tcfg.source is lp.config


def test_reset_refused_while_the_board_estop_is_pressed():
    lp = _loop_with_state()
    assert lp.handle({"op": "estop"})[0] and lp.state.safety.estop
    lp._frame = lp.plant.read()
    lp._frame.board_estop = True
    ok, reason, _ = lp.handle({"op": "reset_estop"})
    assert not ok and "hardware e-stop" in reason and lp.state.safety.estop
    lp._frame.board_estop = False
    assert lp.handle({"op": "reset_estop"})[0] and not lp.state.safety.estop


def test_refused_realtime_gives_a_clear_warning(monkeypatch):
    def refuse(*_):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    st = rt.enter_realtime(cpu=None, lock_memory=False)
    assert not st.fifo and st.flags == 0
    assert len(st.warnings) == 1 and "normal priority" in st.warnings[0] and "CAP_SYS_NICE" in st.warnings[0]


RT_CHILD = r"""
import os, subprocess, sys
from controller.runtime.loop import enter_realtime
st = enter_realtime(cpu=-1, lock_memory=False)
if not st.fifo:
    print("skip", st.warnings); sys.exit(0)
child = subprocess.run([sys.executable, "-c", "import os; print(os.sched_getscheduler(0))"],
                       capture_output=True, text=True).stdout.strip()
print(os.sched_getscheduler(0), child, sorted(os.sched_getaffinity(0)))
"""


def test_realtime_policy_is_not_inherited_by_children():
    out = subprocess.run([sys.executable, "-c", RT_CHILD], capture_output=True, text=True, timeout=30,
                         env={**os.environ, "PYTHONPATH": ROOT}).stdout.split(maxsplit=2)
    if out[0] == "skip":
        pytest.skip(f"real-time scheduling not permitted here: {out[1:]}")
    policy, child, cpus = out
    assert int(policy) & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO
    assert int(policy) & os.SCHED_RESET_ON_FORK
    assert int(child) == os.SCHED_OTHER   # a child of the loop cannot starve it
    assert cpus.strip() == f"[{rt.default_cpu()}]"


def test_freeze_heap_disables_the_collector():
    try:
        rt.freeze_heap()
        assert not gc.isenabled() and gc.get_freeze_count() > 0
    finally:
        gc.unfreeze()
        gc.enable()


def test_controller_process_reports_a_plant_that_cannot_start(segment):
    proc = subprocess.run(
        [sys.executable, "-m", "controller.runtime.process", "--shm", segment.name, "--no-rt",
         "--plant-factory", "controller.nonexistent:Plant"],
        capture_output=True, text=True, timeout=60, env={**os.environ, "PYTHONPATH": ROOT})
    assert proc.returncode == 1
    assert segment.state() == Lifecycle.FAILED
    assert "controller.nonexistent" in segment.error()
