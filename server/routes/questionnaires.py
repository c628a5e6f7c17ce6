"""Questionnaires: instruments (versioned data) and the responses after each condition.

A response is checked against its instrument (`sessions.instruments.validate_answers`): a
missing required item, a value out of range or an unknown item is a 422 naming the item
(``answers.<id>``). It is stored with the instrument version, the mode pair and the order the
modes were walked. The form text fills ``{first}``/``{second}`` with the modes, or with
"the first mode"/"the second mode" in a blinded session.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException, Path, Query, status
from pydantic import BaseModel, ConfigDict, Field

from sessions.clinic import Clinic
from sessions.instruments import Instrument, fill, latest, load_instruments, validate_answers
from sessions.models import Response, Session
from sessions.protocol import MODE_LABELS, Plan, Step, plan_from_json, step_done

from ..deps import ClinicDep, DataDirDep, TherapistDep, ViewerDep
from .commands import jsonable

router = APIRouter(tags=["questionnaires"])


class ResponseIn(BaseModel):
    """Answers to the questionnaire of one plan step (raw codes; null for n/a)."""

    model_config = ConfigDict(extra="forbid")
    step_index: int = Field(ge=0, le=1000)
    answers: dict[str, Any]
    instrument_version: int | None = Field(default=None, ge=1, description="default: the latest version")


@router.get("/api/instruments", summary="questionnaire instruments (built-in and custom)")
def list_instruments(_: ViewerDep, data_dir: DataDirDep) -> list[Instrument]:
    return list(load_instruments(data_dir).values())


def _step(clinic: Clinic, session_id: int, step_index: int) -> tuple[Session, Plan, Step]:
    sess = clinic.session(session_id)
    plan = plan_from_json(sess.plan)
    if step_index >= len(plan.steps) or plan.steps[step_index].kind != "questionnaire":
        qs = [s.index for s in plan.steps if s.kind == "questionnaire"]
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, {
            "message": "not a questionnaire step, nothing stored",
            "problems": [{"field": "step_index", "value": step_index, "bound": f"one of {qs}",
                          "message": "step_index must name a questionnaire step of the plan"}]})
    return sess, plan, plan.steps[step_index]


#: What a blinded form calls the two modes, by language (German: a noun that keeps its form in every case).
BLINDED_LABELS = {"en": ("the first mode", "the second mode"), "de": ("Variante 1", "Variante 2")}


#: The language of a form's texts.
FormLanguage = Annotated[Literal["en", "de"], Query(description="language of the texts (English where the file "
                                                                "has none)")]


def _labels(plan: Plan, step: Step, lang: str = "en") -> tuple[str, str]:
    if plan.blinded:
        return BLINDED_LABELS[lang]
    return MODE_LABELS[step.presented[0]], MODE_LABELS[step.presented[1]]


@router.get("/api/sessions/{session_id}/questionnaire/{step_index}",
            summary="the form of a questionnaire step, texts filled in (blinded: first/second)")
def get_form(session_id: int, step_index: Annotated[int, Path(ge=0, le=1000)], _: ViewerDep, clinic: ClinicDep,
             data_dir: DataDirDep, lang: FormLanguage = "en") -> dict:
    _sess, plan, step = _step(clinic, session_id, step_index)
    inst = latest(load_instruments(data_dir), plan.protocol.instrument).in_language(lang)
    first, second = _labels(plan, step, lang)
    humrac_pair = humrac_pair_of(step)
    items = []
    for it in inst.items:
        if it.applies_if == "humrac_in_pair" and not humrac_pair:
            continue
        d = it.model_dump()
        d["text"] = fill(it.text, first, second)
        d["choices"] = [{"value": c.value, "label": fill(c.label, first, second)} for c in it.choices]
        items.append(d)
    prev = [r for r in clinic.responses(session_id) if r.step_index == step_index]
    return {"instrument": {"id": inst.id, "version": inst.version, "title": inst.title}, "items": items,
            "condition": step.condition, "blinded": plan.blinded, "first": first, "second": second,
            "answered": prev[-1].model_dump() if prev else None}


def humrac_pair_of(step: Step) -> bool:
    """True when the step's pair has HuMRAC in either mode (item B applies)."""
    return "humrac" in (step.mode_1 or "") or "humrac" in (step.mode_2 or "")


@router.post("/api/sessions/{session_id}/responses", status_code=status.HTTP_201_CREATED,
             summary="store the answers of a questionnaire step (a second one supersedes the first)",
             responses={422: {"description": "an item is missing or out of range; the problem names it"}})
def post_response(session_id: int, body: ResponseIn, user: TherapistDep, clinic: ClinicDep,
                  data_dir: DataDirDep) -> Response:
    sess, plan, step = _step(clinic, session_id, body.step_index)
    if sess.closed_at is not None:
        raise HTTPException(status.HTTP_409_CONFLICT, f"session {session_id} is closed")
    trials = clinic.trials(session_id)
    walks = [s for s in plan.steps if s.kind == "walk" and s.condition == step.condition]
    missing = [s.index + 1 for s in walks if not step_done(s, trials, [])]
    if missing:
        raise HTTPException(status.HTTP_409_CONFLICT,
                            f"condition {step.condition} is not walked yet: steps {missing} first")
    instruments = load_instruments(data_dir)
    inst: Instrument | None
    if body.instrument_version is None:
        inst = latest(instruments, plan.protocol.instrument)
    else:
        inst = instruments.get((plan.protocol.instrument, body.instrument_version))
        if inst is None:
            raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, {
                "message": "unknown instrument version, nothing stored",
                "problems": [{"field": "instrument_version", "value": body.instrument_version, "bound": None,
                              "message": f"{plan.protocol.instrument} has no version {body.instrument_version}"}]})
    problems = validate_answers(inst, body.answers, humrac_in_pair=humrac_pair_of(step))
    if problems:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT,
                            {"message": f"{len(problems)} answer{'' if len(problems) == 1 else 's'} to fix, "
                                        "nothing stored",
                             "problems": jsonable(problems)})
    assert step.mode_1 is not None and step.mode_2 is not None   # a questionnaire step names its pair (make_plan)
    return clinic.add_response(session_id, step.index, step.condition, inst.id, inst.version, step.mode_1,
                               step.mode_2, list(step.presented), body.answers, user.name)
