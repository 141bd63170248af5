"""What Pepper says: a behaviour's phrases in the session's language, placeholders filled.

The placeholders (:data:`behaviours.schema.PLACEHOLDERS`) are the session's numbers and names;
``{move}``, ``{main_issue}`` and ``{progress}`` are themselves phrases of the behaviour
(:data:`behaviours.schema.FRAGMENTS`), ``{joint}`` names an issue with the phrase
``joint_<issue>`` (:func:`behaviours.schema.issue_phrase`; the issue's own name when the behaviour
has no such phrase), and a phrase ``K_one`` or ``K_zero`` is said instead of ``K`` when the number
``K`` counts is 1 or 0 (:data:`behaviours.schema.PLURAL_FORMS`). A phrase with several phrasings
says them in turn.
"""
from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Any

from behaviours.schema import FRAGMENTS, PLURAL_FORMS, Behaviour, issue_phrase, placeholders_of

logger = logging.getLogger(__name__)

NAOQI_LANGUAGES: Mapping[str, str] = {"en": "English", "de": "German"}
"""The behaviour's language codes as NAOqi's text-to-speech names them."""

COUNTED_BY = ("remaining", "count")  # the number a phrase counts: the first of these it uses
PROGRESS_MIN_PX = 0.5  # a change of the mean joint error smaller than this is no progress either way
NO_ISSUE = "upper body"  # what {joint} names before any repetition had an issue


def move_phrase(moves: list[str], visible: bool) -> str:
    """The phrase ``{move}`` is made of: ``move_<direction>`` of the latest positioning verdict's first
    direction, ``move_still`` when framed well, ``move_view`` when nobody is seen."""
    return "move_" + (moves[0].replace(" ", "_") if moves else ("still" if visible else "view"))


def progress_phrase(progress_px: float | None) -> str:
    """The phrase ``{progress}`` is made of, from the change of the mean joint error (first rep - last)."""
    if progress_px is None:
        return "progress_none"
    if progress_px >= PROGRESS_MIN_PX:
        return "progress_better"
    return "progress_worse" if progress_px <= -PROGRESS_MIN_PX else "progress_same"


def plural_key(behaviour: Behaviour, phrase_key: str, language: str, values: Mapping[str, Any]) -> str:
    """``K_one`` (``K_zero``) instead of ``K`` when the number its phrasings count is 1 (0)
    (:data:`behaviours.schema.PLURAL_FORMS`) and the behaviour has that phrase."""
    texts = behaviour.phrases[phrase_key].texts[language]
    counted = next((n for n in COUNTED_BY if any(n in placeholders_of(t) for t in texts)), None)
    if counted is not None:
        form = PLURAL_FORMS.get(values[counted])
        if form is not None and f"{phrase_key}_{form}" in behaviour.phrases:
            return f"{phrase_key}_{form}"
    return phrase_key


class Phrases:
    """A behaviour's phrases in one language, each phrasing said in turn.

    Raises ``ValueError`` when the language is not the behaviour's, or when its phrases use a
    fragment placeholder (``{move}``, ...) without the phrase said when the one wanted is missing.
    """

    def __init__(self, behaviour: Behaviour, language: str) -> None:
        if language not in behaviour.languages:
            raise ValueError(f"language {language!r} is not one of the behaviour's ({', '.join(behaviour.languages)})")
        self.behaviour, self.language = behaviour, language
        self._choices: dict[str, int] = {}
        used = {n for p in behaviour.phrases.values() for texts in p.texts.values() for t in texts
                for n in placeholders_of(t)}
        for name, keys in FRAGMENTS.items():
            if name in used and keys[-1] not in behaviour.phrases:
                raise ValueError(f"{behaviour.path}: phrases use {{{name}}} but there is no phrase "
                                 f"'{keys[-1]}' (its phrases: {', '.join(keys)})")

    def render(self, phrase_key: str, values: Mapping[str, Any]) -> str:
        """The phrase's next phrasing, placeholders filled."""
        choice = self._choices.get(phrase_key, 0)
        self._choices[phrase_key] = choice + 1
        return self.behaviour.phrases[phrase_key].render(self.language, values, choice)

    def say(self, phrase_key: str, values: Mapping[str, Any]) -> str:
        """What Pepper says for ``phrase_key`` (its plural form when there is one), spaces tidied."""
        phrase_key = plural_key(self.behaviour, phrase_key, self.language, values)
        return " ".join(self.render(phrase_key, values).split())  # an empty fragment leaves no gap

    def issue_name(self, issue: str, values: Mapping[str, Any]) -> str:
        """How ``{joint}`` names ``issue`` aloud."""
        phrase_key = issue_phrase(issue)
        return self.render(phrase_key, values) if phrase_key in self.behaviour.phrases else issue

    def values(self, base: Mapping[str, Any], *, issue: str | None, main_issue: str | None,
               progress_px: float | None, moves: list[str], visible: bool) -> dict[str, Any]:
        """Every placeholder's value: ``base`` (user, count, reps, remaining), ``{joint}`` for
        ``issue``, and the fragments (``{main_issue}``'s own ``{joint}`` names the main issue)."""
        values = dict(base, joint=self.issue_name(issue or NO_ISSUE, base))
        keys = {"move": move_phrase(moves, visible),
                "main_issue": "issue_main" if main_issue else "issue_none",
                "progress": progress_phrase(progress_px)}
        fragment_values = dict(values, joint=self.issue_name(main_issue, base) if main_issue else values["joint"])
        phrases = self.behaviour.phrases
        for name, phrase_key in keys.items():
            if phrase_key not in phrases:  # a direction the behaviour has no words for
                phrase_key = FRAGMENTS[name][-1]
            values[name] = self.render(phrase_key, fragment_values) if phrase_key in phrases else ""
        return values
