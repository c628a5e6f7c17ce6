"""The mailbox's operations: one table, what each command carries and how the loop applies it.

`COMMANDS` is the list the controller accepts (clients read it; the loop dispatches on it,
`controller.runtime.loop.Loop.handle`). Each operation runs in the idle phase of a tick, never
in its compute, validates its fields and returns ``None`` once applied, or ``(reason, detail)``
when refused; a refused command changes nothing.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from ..law import safety
from ..law.params import GainSchedule, parse
from .ipc import JsonObject

if TYPE_CHECKING:
    from .loop import Loop

#: Why a command was refused, and what the controller reports with the refusal.
Refusal = tuple[str, JsonObject]

#: Static tare: how long the subject stands still (default and bounds), s.
TARE_DURATION_S, TARE_MIN_S, TARE_MAX_S = 1.0, 0.5, 5.0
#: A tare starts only with the leg still (knee and thigh rates, deg/s) and upright (|knee|, deg).
TARE_STILL_KNEE_DEG_S = 5.0
TARE_STILL_THIGH_DEG_S = 10.0
TARE_UPRIGHT_KNEE_DEG = 10.0


@dataclass(frozen=True)
class Operation:
    """One mailbox operation.

    Attributes
    ----------
    fields : str
        What the command carries, for clients.
    apply : callable ``(loop, cmd) -> Refusal | None``
        Validate and apply it to the loop.
    """

    fields: str
    apply: Callable[[Loop, JsonObject], Refusal | None]


def _set_schedule(lp: Loop, cmd: JsonObject) -> Refusal | None:
    version = lp.config.schedule.version
    sched = parse(GainSchedule, cmd.get("schedule"))
    if sched.version != version + 1:
        return (f"schedule version {sched.version} is not the next one: the controller has version "
                f"{version}; reload the gains, edit and send version {version + 1}"), {"version": version}
    lp.apply_config(lp.new_config(schedule=sched.model_dump()))
    return None


def _set_impedance(lp: Loop, cmd: JsonObject) -> Refusal | None:
    version = lp.config.schedule.version
    expected = cmd.get("expected_version", version)
    if expected != version:
        return f"the controller has schedule version {version}, not {expected}; reload and try again", \
            {"version": version}
    sched = lp.config.schedule.model_dump()
    sched.update(impedance=cmd.get("model"), version=version + 1)
    lp.apply_config(lp.new_config(schedule=sched))
    return None


def _set_humrac(lp: Loop, cmd: JsonObject) -> Refusal | None:
    enabled = cmd.get("enabled")
    if not isinstance(enabled, bool):
        return '"enabled" must be true or false', {}
    lp.apply_config(lp.new_config(humrac_enabled=enabled))
    return None


def _estop(lp: Loop, cmd: JsonObject) -> Refusal | None:
    safety.latch_estop(lp.tick_state.safety)
    lp.publish_config()
    return None


def _reset_estop(lp: Loop, cmd: JsonObject) -> Refusal | None:
    if lp.frame is not None and lp.frame.board_estop:
        return "the hardware e-stop is still pressed: release it first", {}
    safety.reset_estop(lp.tick_state.safety)
    lp.publish_config()
    return None


def _trial_start(lp: Loop, cmd: JsonObject) -> Refusal | None:
    tid = cmd.get("trial_id")
    if not isinstance(tid, int) or isinstance(tid, bool) or tid <= 0:
        return '"trial_id" must be a positive integer', {}
    if lp.trial_id:
        return f"trial {lp.trial_id} is running: stop it first", {"trial_id": lp.trial_id}
    lp.set_trial(tid, str(cmd.get("label", ""))[:200])
    return None


def _trial_stop(lp: Loop, cmd: JsonObject) -> Refusal | None:
    tid = cmd.get("trial_id", lp.trial_id)
    if not lp.trial_id:
        return "no trial is running", {}
    if tid != lp.trial_id:
        return f"trial {tid} is not the running trial ({lp.trial_id})", {"trial_id": lp.trial_id}
    lp.set_trial(0, "")
    return None


def _tare(lp: Loop, cmd: JsonObject) -> Refusal | None:
    refusal = tare_refusal(lp, cmd)
    tare = lp.capabilities.tare
    if refusal or tare is None:          # without the capability there is a refusal
        return refusal, {"tare": lp.tare_status}
    duration_s = float(cmd.get("duration_s", TARE_DURATION_S))
    tare.begin_tare()
    lp.begin_tare(time.perf_counter_ns() + int(duration_s * 1e9), duration_s)
    return None


def tare_refusal(lp: Loop, cmd: JsonObject) -> str:
    """Why a tare cannot start now ('' if it can)."""
    caps = lp.capabilities
    if caps.tare is None:
        if caps.kind == "sim":
            return ("a static tare is not needed for the simulator: its segment angles are exact "
                    "(it calibrates the IMUs of the hardware)")
        return "this plant has no IMUs to tare"
    duration = cmd.get("duration_s", TARE_DURATION_S)
    if (not isinstance(duration, int | float) or isinstance(duration, bool)
            or not TARE_MIN_S <= duration <= TARE_MAX_S):
        return f'"duration_s" must be a number of seconds from {TARE_MIN_S:g} to {TARE_MAX_S:g}'
    if lp.tare_running:
        return "a tare is already running: wait for it to finish"
    if lp.trial_id:
        return f"trial {lp.trial_id} is running: stop it first (the tare needs the subject standing still)"
    f = lp.frame
    if f is None:
        return "no sensor frame yet: wait for the controller to run"
    knee, dknee, dthigh = f.knee_angle_deg, f.knee_velocity_deg_s, f.thigh_velocity_deg_s
    if not (math.isfinite(knee) and math.isfinite(dknee) and math.isfinite(dthigh)):
        return "the knee or the thigh IMU is not measured: check the sensors, then tare"
    if abs(dknee) > TARE_STILL_KNEE_DEG_S or abs(dthigh) > TARE_STILL_THIGH_DEG_S:
        return (f"the leg is moving (knee {dknee:.0f} deg/s, thigh {dthigh:.0f} deg/s; limits "
                f"{TARE_STILL_KNEE_DEG_S:g} and {TARE_STILL_THIGH_DEG_S:g}): the subject must stand "
                "still and upright")
    if abs(knee) > TARE_UPRIGHT_KNEE_DEG:
        return (f"the knee is flexed {knee:.0f} deg: the tare posture is standing upright, the knee "
                f"straight (within {TARE_UPRIGHT_KNEE_DEG:g} deg)")
    return ""


#: Operations the controller accepts: what each carries and how it is applied.
COMMANDS: dict[str, Operation] = {
    "set_schedule": Operation("schedule: a GainSchedule whose version is the current version + 1", _set_schedule),
    "set_impedance": Operation("model: 'viscimp' or 'neurimp'; expected_version: the current schedule version",
                               _set_impedance),
    "set_humrac": Operation("enabled: bool", _set_humrac),
    "estop": Operation("latch the e-stop (torque off, passive damping)", _estop),
    "reset_estop": Operation("clear the e-stop latch", _reset_estop),
    "trial_start": Operation("trial_id: int > 0; label: str (optional)", _trial_start),
    "trial_stop": Operation("trial_id: int (optional, must match the running trial)", _trial_stop),
    "tare": Operation("static calibration of the IMUs: duration_s (optional, 0.5-5, default 1); refused unless "
                      "the plant has IMUs and the leg stands still and upright; the outcome is published in "
                      "the configuration's 'tare'", _tare),
}
