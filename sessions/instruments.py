"""Questionnaire instruments as versioned data, and the validation of a response against one.

An instrument (a JSON file in ``sessions/instruments`` or ``<data_dir>/instruments``) has an
id, a version and items of four types, stored as raw codes with their labels kept beside them
(as REDCap stores coded answers):

* ``likert``: integer ``min``..``max`` with anchor texts by value;
* ``vas``: visual analogue scale, a number ``min``..``max`` (default 0-100);
* ``choice``: one of ``choices`` (value, label);
* ``text``: free text up to ``max_length`` characters.

An item may be ``required`` and may ``allow_na`` (the answer ``null`` then means "n/a", as in
Table V); ``applies_if: "humrac_in_pair"`` makes an item apply only to a pair with HuMRAC
(item B). Item texts may use ``{first}`` and ``{second}``: the form fills in the modes in the
order walked, or "the first mode" / "the second mode" when the session is blinded.
"""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from controller.errors import KneetuneError

from .models import Translations, load_data_file, translated, unknown_translation_keys


class InstrumentError(KneetuneError, ValueError):
    """An instrument file is missing or invalid; the message names the file and field."""


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class Choice(_Frozen):
    value: str = Field(min_length=1, max_length=40)
    label: str = Field(min_length=1, max_length=200)


class Item(_Frozen):
    """One question."""

    id: str = Field(pattern=r"^[A-Za-z][A-Za-z0-9_]{0,31}$")
    type: Literal["likert", "vas", "choice", "text"]
    text: str = Field(min_length=1, max_length=500)
    required: bool = True
    allow_na: bool = False
    applies_if: Literal["always", "humrac_in_pair"] = "always"
    min: float | None = None
    max: float | None = None
    anchors: dict[str, str] = Field(default_factory=dict, description="label by value (likert) or by end (vas)")
    choices: tuple[Choice, ...] = ()
    max_length: int = Field(default=2000, ge=1, le=20000)

    @model_validator(mode="after")
    def _check(self) -> Item:
        if self.type == "likert" and (self.min is None or self.max is None or self.min != int(self.min)
                                      or self.max != int(self.max) or self.max <= self.min):
            raise ValueError(f"item {self.id}: a likert item needs integer min < max")
        lo, hi = (self.min if self.min is not None else 0), (self.max if self.max is not None else 100)
        if self.type == "vas" and lo >= hi:
            raise ValueError(f"item {self.id}: vas min must be below max")
        if self.type == "choice" and len(self.choices) < 2:
            raise ValueError(f"item {self.id}: a choice item needs at least two choices")
        return self

    def label(self, value: Any) -> str:
        """The text of a raw answer (anchor, choice label, or the value itself)."""
        if value is None:
            return "n/a"
        if self.type == "choice":
            return next((c.label for c in self.choices if c.value == value), str(value))
        if self.type == "likert":
            anchor = self.anchors.get(str(int(value)))
            return f"{int(value)} ({anchor})" if anchor else str(int(value))
        return str(value)


class Instrument(_Frozen):
    """A versioned questionnaire."""

    id: str = Field(pattern=r"^[a-z0-9][a-z0-9_.-]{0,63}$")
    version: int = Field(ge=1)
    title: str = Field(min_length=1, max_length=200)
    source: str = Field(default="", max_length=1000)
    items: tuple[Item, ...] = Field(min_length=1)
    translations: Translations = Field(default_factory=dict, description="texts in other languages (`text_keys`)")

    @model_validator(mode="after")
    def _unique(self) -> Instrument:
        ids = [i.id for i in self.items]
        if len(set(ids)) != len(ids):
            raise ValueError("item ids must be unique")
        unknown = unknown_translation_keys(self.translations, self.text_keys())
        if unknown:
            raise ValueError(f"translations name texts the instrument does not have: {', '.join(unknown)}")
        return self

    def text_keys(self) -> set[str]:
        """Keys of the texts a translation may replace: the title, each item's text, anchors and choices."""
        keys = {"title"}
        for i in self.items:
            keys |= {f"{i.id}.text", *(f"{i.id}.anchors.{a}" for a in i.anchors),
                     *(f"{i.id}.choices.{c.value}" for c in i.choices)}
        return keys

    def in_language(self, lang: str) -> Instrument:
        """This instrument with its texts in ``lang`` where it has them (English elsewhere)."""
        if lang not in self.translations:
            return self
        t = lambda key, default: translated(self.translations, lang, key, default)  # noqa: E731
        items = tuple(i.model_copy(update={
            "text": t(f"{i.id}.text", i.text),
            "anchors": {a: t(f"{i.id}.anchors.{a}", v) for a, v in i.anchors.items()},
            "choices": tuple(c.model_copy(update={"label": t(f"{i.id}.choices.{c.value}", c.label)})
                             for c in i.choices)}) for i in self.items)
        return self.model_copy(update={"title": t("title", self.title), "items": items})

    def item(self, item_id: str) -> Item:
        """The item of this id (KeyError if none)."""
        return next(i for i in self.items if i.id == item_id)


def _load(text: str, where: str) -> Instrument:
    return load_data_file(Instrument, text, where, InstrumentError)


def load_instruments(data_dir: Path | None = None) -> dict[tuple[str, int], Instrument]:
    """Built-in and ``<data_dir>/instruments/*.json`` instruments by (id, version)."""
    out = {}
    for f in resources.files("sessions").joinpath("instruments").iterdir():
        if f.name.endswith(".json"):
            i = _load(f.read_text(), f"sessions/instruments/{f.name}")
            out[(i.id, i.version)] = i
    if data_dir is not None and (Path(data_dir) / "instruments").is_dir():
        for f in sorted((Path(data_dir) / "instruments").glob("*.json")):
            i = _load(f.read_text(), str(f))
            if (i.id, i.version) in out and out[(i.id, i.version)] != i:
                raise InstrumentError(f"{f}: {i.id} version {i.version} exists with other content: "
                                      "raise the version")
            out[(i.id, i.version)] = i
    return out


def latest(instruments: dict[tuple[str, int], Instrument], instrument_id: str) -> Instrument:
    """The highest version of ``instrument_id`` (InstrumentError if there is none)."""
    versions = [v for (i, v) in instruments if i == instrument_id]
    if not versions:
        raise InstrumentError(f"no instrument {instrument_id!r}; known: {sorted({i for i, _ in instruments})}")
    return instruments[(instrument_id, max(versions))]


def fill(text: str, first: str, second: str) -> str:
    """An item or choice text with ``{first}`` and ``{second}`` filled in."""
    return text.replace("{first}", first).replace("{second}", second)


def validate_answers(inst: Instrument, answers: dict[str, Any], humrac_in_pair: bool = True) -> list[dict[str, Any]]:
    """Problems of ``answers`` against ``inst`` (empty when valid).

    Returns
    -------
    list of dict
        ``{"field": "answers.<item>", "value", "bound", "message"}`` per problem, the same
        shape as the dashboard's other 422 bodies.
    """
    known = {i.id for i in inst.items}
    problems = [_problem(k, answers[k], None, f"item {k} is not in {inst.id} version {inst.version}")
                for k in answers if k not in known]
    for item in inst.items:
        applies = item.applies_if == "always" or humrac_in_pair
        v = answers.get(item.id)
        if v is None:
            message = _unanswered(item, item.id in answers, applies)
            if message is not None:
                problems.append(_problem(item.id, None, None, message))
        elif not applies:
            problems.append(_problem(item.id, v, None,
                                     f"item {item.id} applies only to a pair with HuMRAC: leave it out"))
        elif (problem := _CHECKS[item.type](item, v)) is not None:
            problems.append(_problem(item.id, *problem))
    return problems


def _problem(item_id: str, value: Any, bound: str | None, message: str) -> dict[str, Any]:
    return {"field": f"answers.{item_id}", "value": value, "bound": bound, "message": message}


def _unanswered(item: Item, na: bool, applies: bool) -> str | None:
    """What is wrong with an item left out (``na`` False) or answered n/a (``na`` True); None if nothing."""
    if not (item.required and applies):
        return None
    if not na:
        hint = ", or n/a if it does not apply" if item.allow_na else ""
        return f"question {item.id} needs an answer{hint}"
    if not item.allow_na:
        return f"question {item.id} needs an answer: n/a is not possible here"
    return None


#: A failed check of an answer: (value echoed, bound, message).
Failure = tuple[Any, str | None, str]


def _likert(item: Item, v: Any) -> Failure | None:
    lo, hi = int(item.min or 0), int(item.max or 0)   # whole numbers, never None on a likert item (`Item._check`)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v != int(v):
        return v, None, f"item {item.id} takes a whole number {lo}-{hi}"
    if not lo <= v <= hi:
        return v, f"{lo}..{hi}", f"item {item.id} must be between {lo} and {hi}"
    return None


def _vas(item: Item, v: Any) -> Failure | None:
    lo = item.min if item.min is not None else 0.0
    hi = item.max if item.max is not None else 100.0
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        return v, None, f"item {item.id} takes a number {lo:g}-{hi:g}"
    if not lo <= v <= hi:
        return v, f"{lo:g}..{hi:g}", f"item {item.id} must be between {lo:g} and {hi:g}"
    return None


def _choice(item: Item, v: Any) -> Failure | None:
    values = [c.value for c in item.choices]
    if v not in values:
        return v, " | ".join(values), f"item {item.id} must be one of {', '.join(values)}"
    return None


def _text(item: Item, v: Any) -> Failure | None:
    if not isinstance(v, str):
        return v, None, f"item {item.id} takes text"
    if len(v) > item.max_length:
        return v[:40] + "...", f"length <= {item.max_length}", f"item {item.id} is too long"
    return None


#: The check of an answer (not n/a) per item type: None, or (value echoed, bound, message).
_CHECKS = {"likert": _likert, "vas": _vas, "choice": _choice, "text": _text}
