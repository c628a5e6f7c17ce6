"""Frozen, validated rows of the clinical tables: subjects, sessions, trials, responses, events.

The ``*In`` models are what a caller may supply (the API's request bodies); the others are
what the store returns. Units in the names; times are Unix seconds.
"""

from __future__ import annotations

import unicodedata
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError

#: Languages a data file (protocol, instrument) may carry texts in besides English, its own.
TranslationLanguage = Literal["de"]

#: Texts of a data file in another language, by language and then by the key of the text they replace
#: (``title``, ``description``; an instrument's ``A1.text``, ``A1.anchors.5``, ``D.choices.none``).
Translations = dict[TranslationLanguage, dict[str, Annotated[str, Field(min_length=1, max_length=4000)]]]


def translated(translations: Translations, lang: str, key: str, default: str) -> str:
    """The text of ``key`` in ``lang`` (``default``, the English, where the file has none)."""
    return translations.get(lang, {}).get(key, default)  # type: ignore[call-overload]  # lang may be any str


def unknown_translation_keys(translations: Translations, keys: set[str]) -> list[str]:
    """``lang: key`` of every translated text that replaces nothing (a typo would never be shown)."""
    return [f"{lang}: {k}" for lang, texts in translations.items() for k in texts if k not in keys]


def load_data_file(model: type[BaseModel], text: str, where: str, error: type[Exception]) -> Any:
    """Validate a JSON data file (instrument, protocol) into ``model``; ``error`` names file and field."""
    try:
        return model.model_validate_json(text)
    except ValidationError as exc:
        first = exc.errors()[0]
        loc = ".".join(str(p) for p in first["loc"]) or "(file)"
        raise error(f"{where}: {loc}: {first['msg']}") from None


#: Longest free-text note (subject or session), characters.
NOTES_MAX = 2000
#: Bidirectional controls: they reorder how text shows, so a note could read differently than it is stored.
_BIDI = {0x061C, 0x200E, 0x200F, *range(0x202A, 0x202F), *range(0x2066, 0x206A)}


def plain_text(text: str) -> str:
    """``text`` if it is plain: no NUL or other control character but line breaks and tabs, no bidi control."""
    for i, ch in enumerate(text):
        cp = ord(ch)
        if ch in "\n\t\r":
            continue
        if cp in _BIDI or unicodedata.category(ch) == "Cc":
            name = unicodedata.name(ch, "control character")
            raise ValueError(f"character {i + 1} is U+{cp:04X} ({name.lower()}), which a note may not hold: "
                             "remove it (paste the text as plain text)")
    return text


#: Free text as a therapist types it (`plain_text`), at most `NOTES_MAX` characters.
FreeText = Annotated[str, Field(max_length=NOTES_MAX), AfterValidator(plain_text)]


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


#: A pseudonym: letters, digits, dash, underscore; no spaces, so no name fits by accident.
CODE_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_-]{0,31}$"


class SubjectIn(_Frozen):
    """A subject as entered: a pseudonymous code and anthropometrics, no name."""

    code: str = Field(pattern=CODE_PATTERN, description="pseudonymous code, e.g. S01 (no names)")
    height_m: float = Field(ge=0.5, le=2.5, description="body height, m")
    mass_kg: float = Field(ge=20, le=300, description="body mass, kg")
    prosthetic_side: Literal["left", "right"] = Field(description="side of the prosthesis")
    amputation_level: str = Field(
        min_length=1, max_length=80,
        description="e.g. knee disarticulation, transfemoral, none (able-bodied with an adapter)")
    notes: FreeText = Field(default="", description="free text; left out of de-identified exports")


class Subject(SubjectIn):
    """A stored subject."""

    notes: str = ""   # as stored (checked when entered)
    id: int
    created_at: float
    created_by: str
    notes_updated_at: float | None = None
    notes_updated_by: str = ""


class NotesIn(_Frozen):
    """New notes of a subject or a session (replacing the old ones; the audit log keeps both)."""

    text: FreeText = Field(description=f"free text, at most {NOTES_MAX} characters; line breaks allowed")
    reason: str = Field(default="", max_length=500, description="why the notes change (optional)")


class SessionIn(_Frozen):
    """A new session: who walks, what runs, which protocol and in what order."""

    subject_id: int = Field(ge=1)
    protocol_id: str = Field(default="pagel2017", pattern=r"^[a-z0-9][a-z0-9_.-]{0,63}$",
                             description="a protocol of sessions/protocols or the data directory")
    randomise: bool = Field(default=False, description="shuffle the conditions and the modes within each")
    blinded: bool = Field(default=False, description="the subject is not told which mode runs")
    seed: int | None = Field(default=None, ge=0, le=2**31 - 1, description="seed of the shuffle (None: drawn)")
    notes: FreeText = ""


class Session(_Frozen):
    """A stored session; ``plan`` is the expanded protocol as run (`sessions.protocol.Plan` JSON)."""

    id: int
    subject_id: int
    started_at: float
    closed_at: float | None
    therapist: str
    plant: str
    notes: str
    plan: dict[str, Any]
    notes_updated_at: float | None = None
    notes_updated_by: str = ""
    start_impedance: Literal["viscimp", "neurimp"] | None = Field(
        default=None, description="the impedance model that ran when the session opened (None: unknown)")
    start_humrac: bool | None = Field(default=None, description="HuMRAC on when the session opened (None: unknown)")


class TrialMarks(_Frozen):
    """Marks on a trial: an e-stop latched while it ran, changes of gains or mode while it ran."""

    estop: bool = False
    gain_changes: int = Field(default=0, ge=0, description="gain or mode changes applied while it ran")


class Trial(_Frozen):
    """One walk in one control mode, with the configuration snapshot that ran and its recording."""

    id: int
    session_id: int
    step_index: int
    condition: str
    slot: int = Field(description="0 familiarisation, 1 control mode 1, 2 control mode 2 (Table III)")
    control_mode: str
    impedance: Literal["viscimp", "neurimp"]
    humrac: bool
    speed_m_s: float
    schedule: dict[str, Any] = Field(description="GainSchedule JSON in force when the trial started")
    config: dict[str, Any] = Field(description="ControllerConfig JSON in force when the trial started")
    started_at: float
    ended_at: float | None
    status: Literal["running", "done", "aborted"]
    recording: str = Field(description="recording file, relative to the data directory")
    started_by: str
    marks: TrialMarks = Field(default_factory=lambda: TrialMarks(),
                              description="what happened during the trial that its analysis must know")
    accepted_by: str | None = Field(default=None, description="who accepted the trial although it was short "
                                                              "or saw an e-stop (then its step counts as walked)")
    accept_reason: str = ""


class Response(_Frozen):
    """One questionnaire response (append-only; a correction supersedes an earlier one)."""

    id: int
    session_id: int
    step_index: int
    condition: str
    instrument_id: str
    instrument_version: int
    mode_1: str
    mode_2: str
    presented: list[str] = Field(description="control modes in the order the subject walked them")
    answers: dict[str, Any]
    supersedes: int | None
    answered_at: float
    entered_by: str


class SafetyEvent(_Frozen):
    """A safety event during a session (e-stop, limit trips, lost samples)."""

    id: int
    session_id: int | None
    trial_id: int | None
    at: float
    kind: str
    detail: str
