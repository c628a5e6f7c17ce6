"""The mailbox's operations are one table: the loop dispatches on it and refuses anything else."""

import pytest

from controller import law
from controller.law.params import ControllerConfig
from controller.runtime.commands import COMMANDS
from controller.runtime.loop import Loop
from controller.sim.walking import WalkingSim


@pytest.fixture(scope="module")
def loop() -> Loop:
    lp = Loop(WalkingSim(), ControllerConfig())
    lp.state = law.TickState(lp.tcfg, 5.0)
    return lp


def test_an_unknown_operation_is_refused_naming_every_operation_of_the_table(loop):
    ok, reason, detail = loop.handle({"op": "calibrate_everything"})
    assert not ok and detail == {}
    assert reason == f"unknown command 'calibrate_everything'; known: {', '.join(sorted(COMMANDS))}"


@pytest.mark.parametrize("op", [None, 3, ["estop"], {"op": "estop"}])
def test_an_operation_that_is_not_a_name_is_unknown(loop, op):
    ok, reason, _ = loop.handle({"op": op})
    assert not ok and reason.startswith("unknown command")


@pytest.mark.parametrize("op", sorted(COMMANDS))
def test_every_operation_of_the_table_reaches_its_handler(loop, op):
    # with no fields, each one is either applied or refused by its own validation
    ok, reason, _ = loop.handle({"op": op})
    assert not reason.startswith("unknown command")
    assert COMMANDS[op].fields
    if ok:
        loop.handle({"op": "reset_estop"})          # leave the shared loop as it was
