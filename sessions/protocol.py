"""Protocols as data (the paper's Table III built in), their expansion into a plan, and progress.

A `Protocol` (a JSON file in ``sessions/protocols`` or ``<data_dir>/protocols``) names the
familiarisation walks, the conditions (each a pair of control modes, Table III), the minimum
walking time per mode and the questionnaire asked after each condition. `make_plan` expands it
into the ordered `Plan` of one session, optionally shuffled (the order of the conditions and,
within each, of the two modes) with a recorded seed. `progress` tells from the trials and
responses stored so far which step is due.

Control modes are named ``viscimp``, ``neurimp``, ``viscimp+humrac``, ``neurimp+humrac``.
"""

from __future__ import annotations

import json
import random
import secrets
from collections.abc import Sequence
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from controller.errors import KneetuneError
from controller.law.params import CONTROL_MODES

from .models import Translations, load_data_file, translated, unknown_translation_keys

if TYPE_CHECKING:
    from .models import Response, Trial

#: Control mode name -> (impedance model, HuMRAC on), and its label as in the paper.
MODES = CONTROL_MODES
MODE_LABELS = {"viscimp": "ViscImp", "neurimp": "NeurImp", "viscimp+humrac": "ViscImp + HuMRAC",
               "neurimp+humrac": "NeurImp + HuMRAC"}
ModeName = Literal["viscimp", "neurimp", "viscimp+humrac", "neurimp+humrac"]


class ProtocolError(KneetuneError, ValueError):
    """A protocol file is missing or invalid; the message names the file and the field."""


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class Condition(_Frozen):
    """One condition of Table III: control mode 1 versus control mode 2."""

    label: str = Field(min_length=1, max_length=40)
    modes: tuple[ModeName, ModeName]

    @model_validator(mode="after")
    def _distinct(self) -> Condition:
        if self.modes[0] == self.modes[1]:
            raise ValueError(f"condition {self.label}: the two control modes must differ")
        return self


class Protocol(_Frozen):
    """A session protocol (a data file)."""

    id: str = Field(pattern=r"^[a-z0-9][a-z0-9_.-]{0,63}$")
    version: int = Field(ge=1)
    title: str = Field(min_length=1, max_length=200)
    description: str = Field(default="", max_length=4000)
    speed_m_s: float = Field(default=0.75, gt=0.1, le=3.0, description="treadmill speed, m/s (paper: 2.7 km/h)")
    familiarisation: tuple[ModeName, ...] = Field(default=("viscimp", "neurimp"))
    familiarisation_min_s: float = Field(default=300.0, ge=0, le=7200,
                                         description="minimum per familiarisation mode, s")
    conditions: tuple[Condition, ...] = Field(min_length=1, max_length=20)
    mode_min_s: float = Field(default=120.0, ge=0, le=7200, description="minimum walking time per mode, s")
    instrument: str = Field(default="pagel2017-table5", description="questionnaire after each condition")
    translations: Translations = Field(default_factory=dict,
                                       description="title and description in other languages")

    @model_validator(mode="after")
    def _unique_labels(self) -> Protocol:
        labels = [c.label for c in self.conditions]
        if len(set(labels)) != len(labels):
            raise ValueError("condition labels must be unique")
        unknown = unknown_translation_keys(self.translations, {"title", "description"})
        if unknown:
            raise ValueError(f"translations name texts a protocol does not have: {', '.join(unknown)}")
        return self

    def title_in(self, lang: str) -> str:
        """The title in ``lang`` (English where the file has none)."""
        return translated(self.translations, lang, "title", self.title)


class Step(_Frozen):
    """One step of a plan: walk one mode, or answer the questionnaire of a condition."""

    index: int
    kind: Literal["walk", "questionnaire"]
    condition: str = Field(description="condition label; 'F' for familiarisation")
    slot: int = Field(description="0 familiarisation, 1 or 2 the control mode of Table III; 0 for questionnaires")
    mode: ModeName | None = None
    min_duration_s: float = 0.0
    mode_1: ModeName | None = None
    mode_2: ModeName | None = None
    presented: tuple[ModeName, ...] = ()


class Plan(_Frozen):
    """A protocol expanded for one session, in the order it is run."""

    protocol: Protocol
    randomised: bool
    blinded: bool
    seed: int | None
    condition_order: tuple[str, ...]
    steps: tuple[Step, ...]


def _load(text: str, where: str) -> Protocol:
    return load_data_file(Protocol, text, where, ProtocolError)


def builtin_protocols() -> dict[str, Protocol]:
    """The protocols shipped in ``sessions/protocols``, by id."""
    out = {}
    for f in resources.files("sessions").joinpath("protocols").iterdir():
        if f.name.endswith(".json"):
            p = _load(f.read_text(), f"sessions/protocols/{f.name}")
            out[p.id] = p
    return out


def load_protocols(data_dir: Path | None = None) -> dict[str, Protocol]:
    """Built-in protocols plus ``<data_dir>/protocols/*.json`` (custom ones; same id overrides)."""
    out = builtin_protocols()
    if data_dir is not None and (Path(data_dir) / "protocols").is_dir():
        for f in sorted((Path(data_dir) / "protocols").glob("*.json")):
            p = _load(f.read_text(), str(f))
            out[p.id] = p
    return out


def make_plan(protocol: Protocol, randomise: bool = False, blinded: bool = False, seed: int | None = None) -> Plan:
    """Expand ``protocol`` into the steps of one session.

    Parameters
    ----------
    randomise : bool
        Shuffle the order of the conditions and of the two modes within each (seeded).
    blinded : bool
        Recorded in the plan; the subject-facing form then names modes only as first/second.
    seed : int or None
        Seed of the shuffle; drawn (and recorded) when None and ``randomise``.
    """
    if randomise and seed is None:
        seed = secrets.randbelow(2**31)
    rng = random.Random(seed)
    conditions = list(protocol.conditions)
    if randomise:
        rng.shuffle(conditions)
    steps: list[Step] = []
    for mode in protocol.familiarisation:
        steps.append(Step(index=len(steps), kind="walk", condition="F", slot=0, mode=mode,
                          min_duration_s=protocol.familiarisation_min_s))
    for c in conditions:
        slots = [1, 2]
        if randomise and rng.random() < 0.5:
            slots.reverse()
        for s in slots:
            steps.append(Step(index=len(steps), kind="walk", condition=c.label, slot=s, mode=c.modes[s - 1],
                              min_duration_s=protocol.mode_min_s))
        steps.append(Step(index=len(steps), kind="questionnaire", condition=c.label, slot=0,
                          mode_1=c.modes[0], mode_2=c.modes[1],
                          presented=tuple(c.modes[s - 1] for s in slots)))
    return Plan(protocol=protocol, randomised=randomise, blinded=blinded, seed=seed if randomise else None,
                condition_order=tuple(c.label for c in conditions), steps=tuple(steps))


def plan_from_json(doc: dict[str, Any] | str) -> Plan:
    """A stored plan."""
    return Plan.model_validate_json(doc if isinstance(doc, str) else json.dumps(doc))


def step_done(step: Step, trials: Sequence[Trial], responses: Sequence[Response]) -> bool:
    """True when a response, or a finished trial covers ``step``: one of at least the minimum duration
    without an e-stop, or one the therapist accepted (``accepted_by``) although it was short or saw one."""
    if step.kind == "questionnaire":
        return any(r.step_index == step.index for r in responses)
    for t in trials:
        if t.step_index != step.index or t.status != "done" or t.ended_at is None:
            continue
        clean = not t.marks.estop and t.ended_at - t.started_at >= step.min_duration_s
        if clean or t.accepted_by:
            return True
    return False


def progress(plan: Plan, trials: Sequence[Trial], responses: Sequence[Response]) -> dict[str, Any]:
    """Where a session is: the due step (None when complete), what comes next, and counts.

    Returns
    -------
    dict
        ``current`` (step index or None), ``done`` (list of step indices), ``next`` (the step
        after the current one or None), ``complete`` (bool), ``running_trial`` (trial id or None).
    """
    done = [s.index for s in plan.steps if step_done(s, trials, responses)]
    current = next((s.index for s in plan.steps if s.index not in done), None)
    nxt = next((s.index for s in plan.steps if current is not None and s.index > current and s.index not in done), None)
    running = next((t.id for t in trials if t.status == "running"), None)
    return {"current": current, "done": done, "next": nxt, "complete": current is None, "running_trial": running}
