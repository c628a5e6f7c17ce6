"""The device contracts: what each plant states it supports, checked once, and the loop's schedule as readers see it.

- `Plant` and the capabilities (`Tareable`, `TorqueTracking`, `HasDefaultConfig`) of
  `controller.runtime.plant`: each shipped plant class has exactly the capabilities it claims;
  the loop takes them from `PlantCapabilities.of` when it is given a plant and asks nothing later;
  `make_plant` starts a plant that proposes a configuration on that configuration.
- `RingReader.tick_clock`: the deadline of tick 0 and the period, as the loop publishes them.
"""

from __future__ import annotations

import pytest

from controller import law
from controller.hw.angelaa import AngelaaHardware
from controller.law.frames import Command, SensorFrame
from controller.law.params import ControllerConfig, Limits
from controller.runtime.ipc import RingReader, Segment, TickClock
from controller.runtime.loop import Loop
from controller.runtime.plant import HasDefaultConfig, Plant, PlantCapabilities, Tareable, TorqueTracking
from controller.runtime.process import make_plant
from controller.sim.patient_frame import PatientPlant
from controller.sim.walking import WalkingSim

#: the capabilities each shipped plant class claims in its docstring
CLAIMS = {AngelaaHardware: {Tareable, TorqueTracking}, WalkingSim: set(), PatientPlant: set()}


class StillPlant:
    """A whole `Plant` standing still; no capability."""

    kind = "sim"

    def __init__(self) -> None:
        self.frame = SensorFrame()

    def start(self) -> None:
        pass

    def read(self) -> SensorFrame:
        self.frame.t_ns = self.frame.knee_t_ns = self.frame.imu_t_ns = self.frame.t_ns + 1_000_000
        return self.frame

    def write(self, command: Command) -> None:
        pass

    def stop(self) -> None:
        pass


class ConfiguredPlant(StillPlant):
    """A `Plant` that proposes its configuration (`HasDefaultConfig`)."""

    def default_config(self) -> ControllerConfig:
        return ControllerConfig(limits=Limits(torque_max_nm=42.0, adaptive_torque_max_nm=40.0))


@pytest.mark.parametrize("cls", list(CLAIMS), ids=lambda c: c.__name__)
def test_each_plant_class_has_the_capabilities_it_claims(cls):
    have = {cap for cap in (Tareable, TorqueTracking, HasDefaultConfig) if issubclass(cls, cap)}
    assert have == CLAIMS[cls]


def test_capabilities_of_a_plant_a_stand_in_and_nothing():
    caps = PlantCapabilities.of(ConfiguredPlant())
    assert isinstance(ConfiguredPlant(), Plant)
    assert caps.kind == "sim" and caps.defaults is not None and caps.tare is None and caps.torque_loop is None
    assert PlantCapabilities.of(None) == PlantCapabilities(kind="")


def test_the_loop_checks_a_plant_once_when_it_is_given_one():
    lp = Loop(StillPlant(), ControllerConfig())
    lp.state = law.TickState(lp.tcfg)
    lp._frame = SensorFrame()
    # a method added after the loop took the plant is not looked for: what the plant is was checked then
    lp.plant.begin_tare = lambda: None
    lp.plant.finish_tare = lambda: {}
    ok, reason, _ = lp.handle({"op": "tare"})
    assert not ok and "not needed for the simulator" in reason
    tareable = StillPlant()
    tareable.begin_tare = lambda: None
    tareable.finish_tare = lambda: {}
    lp.plant = tareable                       # a plant given anew is checked anew
    assert lp.capabilities.tare is tareable
    ok, reason, _ = lp.handle({"op": "tare"})
    assert ok, reason


def test_make_plant_starts_a_plant_on_the_configuration_it_proposes():
    plant, config, cleanup = make_plant("sim", factory=f"{__name__}:ConfiguredPlant")
    assert isinstance(plant, ConfiguredPlant) and config.limits.torque_max_nm == 42.0
    cleanup()
    _, config, _ = make_plant("sim", factory=f"{__name__}:StillPlant")
    assert config == ControllerConfig()


def test_tick_clock_is_the_schedule_the_loop_publishes():
    seg = Segment.create(64)
    try:
        reader = RingReader(seg)
        assert reader.tick_clock() == (0, 0)            # before the loop set its first deadline
        Loop(StillPlant(), ControllerConfig(), seg, period_ns=2_000_000).run(max_ticks=3)
        clock = reader.tick_clock()
        assert isinstance(clock, TickClock) and clock.period_ns == 2_000_000 and clock.t0_ns > 0
        t0, period = clock
        assert (t0, period) == (clock.t0_ns, clock.period_ns)
        seg.close()
        assert reader.tick_clock() == (0, 0)            # a closed segment has no schedule
    finally:
        seg.close()
        seg.unlink()
