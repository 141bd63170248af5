"""The data model of a behaviour file and the vocabularies it is checked against.

A behaviour (``behaviours/squat_coach.yaml``) is data a designer edits: nested states,
the triggers each state answers, per-state timeouts, what Pepper says (several phrasings
per key and language) and the arm-only gesture that goes with it. This module holds the
frozen dataclasses the loader (:mod:`behaviours.loader`) produces and the fixed
vocabularies the project's code implements: the placeholders a session fills in; the
joints a gesture may move and their limits are the robot's (:mod:`adapters.gestures`).

State names are joined with :data:`SEPARATOR` (``"_"``, pytransitions' default), so the
leaf ``rep`` inside ``exercise`` inside ``session`` is ``session_exercise_rep`` and its
entry callback on the model is ``on_enter_session_exercise_rep``. A state's own name may
therefore not contain ``_``.
"""
from __future__ import annotations

import logging
import string
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import get_type_hints

from adapters.gestures import ARM_JOINT_LIMITS, NON_ARM_JOINTS, Gesture
from gwr.body25 import GROUPS
from gwr.subnode import check_exercise

__all__ = ["ARM_JOINT_LIMITS", "FRAGMENTS", "HISTORY", "NON_ARM_JOINTS", "PLACEHOLDERS", "PLURAL_FORMS", "SEPARATOR",
           "Behaviour", "BehaviourError", "COACHING_TYPES", "Coaching", "ISSUES", "Gesture", "Phrase", "Problem", "StateSpec", "Timeout",
           "TransitionSpec", "coaching_problem", "issue_phrase", "placeholders_of", "reachable_states"]

logger = logging.getLogger(__name__)

SEPARATOR = "_"
"""Joins nested state names: ``session_exercise_rep``."""

HISTORY = "history"
"""Reserved destination: back to the state a ``history: true`` state was entered from."""

PLACEHOLDERS: Mapping[str, str] = {
    "user": "the user's name (or a friendly default when unknown)",
    "joint": "the body part most often drawn red in the last repetitions (or the tempo): its phrase joint_<name> "
             "(joint_arms, joint_upper_body, joint_tempo, ...), or its name when the behaviour has no such phrase",
    "count": "repetitions done so far in this exercise",
    "reps": "repetitions in one exercise (coaching.reps)",
    "remaining": "repetitions still to do (reps - count)",
    "move": "what the person should do to be framed: the phrase move_<direction> of the latest positioning "
            "verdict (left, right, back, closer), move_still, or move_view when nobody is seen",
    "main_issue": "the session's most frequent issue: phrase issue_main (its {joint} is that issue) or issue_none",
    "progress": "the mean joint error from the first rep to the last: phrase progress_better, progress_worse, "
                "progress_same, or progress_none before any rep",
}
"""Placeholders a phrase may use; the session supplies their values when it speaks."""

FRAGMENTS: Mapping[str, tuple[str, ...]] = {
    "move": ("move_left", "move_right", "move_back", "move_closer", "move_turn_left", "move_turn_right",
             "move_still", "move_view"),
    "main_issue": ("issue_main", "issue_none"),
    "progress": ("progress_better", "progress_worse", "progress_none", "progress_same"),
}
"""Placeholders whose value is itself a phrase of the behaviour, and the phrase keys it is chosen from;
the last is said when the one wanted is missing (so it is required once the placeholder is used).
A fragment may use the other placeholders but not these three."""

ISSUES: tuple[str, ...] = tuple(GROUPS) + ("tempo",)
"""What a repetition's issue can be: a body-part group (:data:`gwr.body25.GROUPS`) or its tempo."""


def issue_phrase(issue: str) -> str:
    """The phrase that names an issue aloud (the ``{joint}`` placeholder): ``joint_upper_body`` for ``"upper body"``."""
    return "joint_" + issue.replace(" ", "_")


PLURAL_FORMS: Mapping[int, str] = {0: "zero", 1: "one"}
"""A phrase ``K_one`` (``K_zero``) is said instead of ``K`` when the number ``K`` counts -- its
``{remaining}``, else its ``{count}`` -- is 1 (0): "1 squat to do", not "1 squats to do"."""

@dataclass(frozen=True)
class Problem:
    """One thing wrong with a behaviour file, printed as ``file:line: message``."""

    file: str
    line: int
    message: str

    def __str__(self) -> str:
        return f"{self.file}:{self.line}: {self.message}"


class BehaviourError(ValueError):
    """A behaviour file that does not validate; ``problems`` lists every finding."""

    def __init__(self, problems: list[Problem]) -> None:
        self.problems = list(problems)
        first = str(self.problems[0]) if self.problems else "invalid behaviour"
        more = len(self.problems) - 1
        suffix = f" (+{more} more; run 'coach behaviour validate FILE')" if more > 0 else ""
        super().__init__(first + suffix)


def placeholders_of(text: str) -> list[str]:
    """Field names used in a ``str.format`` template (``"Watch your {joint}"`` -> ``["joint"]``)."""
    return [name for _, name, _, _ in string.Formatter().parse(text) if name is not None]


@dataclass(frozen=True)
class Phrase:
    """What Pepper says for one key: several phrasings per language, chosen per use."""

    key: str
    texts: Mapping[str, tuple[str, ...]]
    line: int = 0

    def render(self, language: str, values: Mapping[str, object], choice: int = 0) -> str:
        """The phrasing ``choice`` (modulo their number) in ``language``, placeholders filled."""
        options = self.texts[language]
        return options[choice % len(options)].format(**values)


@dataclass(frozen=True)
class Timeout:
    """After ``seconds`` in the state (without leaving it) the machine fires ``trigger``."""

    seconds: float
    trigger: str


@dataclass(frozen=True)
class TransitionSpec:
    """``trigger`` moves ``source`` to ``dest`` when every ``conditions`` holds and no ``unless`` does.

    ``dest`` is a full state name, or :data:`HISTORY`. Alternatives for one trigger keep
    their file order: the first whose conditions pass is taken.
    """

    trigger: str
    source: str
    dest: str
    conditions: tuple[str, ...] = ()
    unless: tuple[str, ...] = ()
    line: int = 0


@dataclass(frozen=True)
class StateSpec:
    """One state's declared interface: what it says and shows on entry, what it answers, its timeout.

    ``done`` is the trigger fired once what the state says and gestures has finished, ``on_failure``
    the one fired instead when a robot call of it failed (None: nothing is fired, the failure is
    recorded and the state's timeout takes over). ``rep_feedback``: what the state says is feedback
    on the last repetition (the report lists it with the rep).
    """

    name: str
    parent: str | None
    children: tuple[str, ...] = ()
    initial: str | None = None
    say: str | None = None
    gesture: str | None = None
    timeout: Timeout | None = None
    transitions: tuple[TransitionSpec, ...] = ()
    history: bool = False
    description: str = ""
    line: int = 0
    done: str | None = None
    on_failure: str | None = None
    rep_feedback: bool = False

    @property
    def local_name(self) -> str:
        """The name inside its parent (``rep`` for ``session_exercise_rep``)."""
        return self.name.rsplit(SEPARATOR, 1)[-1]

    @property
    def triggers(self) -> tuple[str, ...]:
        """Triggers this state itself answers (not counting its ancestors), in file order."""
        return tuple(dict.fromkeys(t.trigger for t in self.transitions))


@dataclass(frozen=True)
class Coaching:
    """The exercise numbers the session's conditions use."""

    reps: int = 10
    praise_every: int = 3
    correct_after: int = 2
    issue_fraction: float = 0.3
    language: str = "en"
    exercise: str = "squat"  # the model's exercise this behaviour coaches


COACHING_TYPES: Mapping[str, type] = MappingProxyType(get_type_hints(Coaching))
"""Each coaching field and its type: what a behaviour file's (or a script's) ``coaching:`` may set."""


def coaching_problem(key: str, value: object, languages: tuple[str, ...] = ()) -> tuple[object, str | None]:
    """A coaching field's value as the session uses it (an integer where a number is wanted becomes a
    float) and what is wrong with it, said after the field's name (None: nothing). The ranges:
    counts at least 1, ``issue_fraction`` in (0, 1], a ``language`` of ``languages`` (when given),
    an ``exercise`` that is a plain identifier."""
    kind = COACHING_TYPES[key]
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, kind) or isinstance(value, bool):
        return value, f"must be {kind.__name__}, got {value!r}"
    if kind is int and value < 1:
        return value, f"must be at least 1, got {value}"
    if key == "issue_fraction" and not 0.0 < value <= 1.0:
        return value, f"must lie in (0, 1], got {value}"
    if key == "language" and languages and value not in languages:
        return value, f"'{value}' is not declared (languages: {', '.join(languages)})"
    if key == "exercise":
        try:
            check_exercise(value)
        except ValueError as exc:
            return value, f"is not usable: {exc}"
    return value, None


@dataclass(frozen=True)
class Behaviour:
    """A validated behaviour file. ``states`` maps full names to specs, parents before children."""

    name: str
    path: str
    initial: str
    languages: tuple[str, ...]
    states: Mapping[str, StateSpec]
    triggers: Mapping[str, str]
    conditions: Mapping[str, str]
    phrases: Mapping[str, Phrase]
    gestures: Mapping[str, Gesture]
    coaching: Coaching = field(default_factory=Coaching)

    def ancestors(self, state: str) -> list[str]:
        """``state`` and its ancestors, innermost first."""
        chain: list[str] = []
        current: str | None = state
        while current is not None:
            chain.append(current)
            current = self.states[current].parent
        return chain

    def answers(self, state: str) -> tuple[str, ...]:
        """Triggers valid while ``state`` is active: its own, then its ancestors'."""
        return tuple(dict.fromkeys(t for s in self.ancestors(state) for t in self.states[s].triggers))

    def leaves(self, under: str | None = None) -> list[str]:
        """Leaf states (no children), all or those inside ``under`` (itself if it is a leaf)."""
        prefix = None if under is None else under + SEPARATOR
        return [name for name, spec in self.states.items() if not spec.children
                and (under is None or name == under or name.startswith(prefix))]

    def settle(self, state: str) -> str:
        """The leaf actually entered when a transition targets ``state`` (following ``initial``)."""
        while self.states[state].initial is not None:
            state = self.states[state].initial
        return state

    def history_sources(self, state: str) -> list[str]:
        """Leaves a ``history: true`` state can resume to: those its incoming transitions leave from."""
        inside = state + SEPARATOR
        found: dict[str, None] = {}
        for spec in self.states.values():
            for tr in spec.transitions:
                if tr.dest != state:
                    continue
                for leaf in self.leaves(tr.source):
                    if leaf != state and not leaf.startswith(inside):
                        found[leaf] = None
        return list(found)


def reachable_states(behaviour: Behaviour) -> set[str]:
    """States entered on some path from the initial state (ancestors of reached leaves included).

    A ``history`` transition only returns to a state visited before, so it never adds one.
    """
    start = behaviour.settle(behaviour.initial)
    seen, queue = {start}, deque([start])
    while queue:
        leaf = queue.popleft()
        for owner in behaviour.ancestors(leaf):
            for tr in behaviour.states[owner].transitions:
                target = None if tr.dest == HISTORY else behaviour.settle(tr.dest)
                if target is not None and target not in seen:
                    seen.add(target)
                    queue.append(target)
    return {s for leaf in seen for s in behaviour.ancestors(leaf)}
