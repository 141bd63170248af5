"""Load and validate a behaviour file, reporting every problem as ``file:line: problem``.

:func:`check_behaviour` returns the behaviour (or ``None``) and the list of problems;
:func:`load_behaviour` raises :class:`~behaviours.schema.BehaviourError` (a ``ValueError``)
on the first invalid file. Nothing here raises a traceback on bad input: YAML syntax,
wrong types, unknown names and unreachable states all become :class:`Problem` lines.

YAML here is read as YAML 1.2 reads booleans (only ``true``/``false``), so ``on:`` stays a name;
the shipped files still quote it (``"on":``) because YAML 1.1 tools (PyYAML, many editors'
formatters) read an unquoted ``on`` as ``true``: a file they loaded and wrote back says ``true:``,
which is reported with that hint, and a file with ``"on":`` survives them unchanged.

Destinations in ``on:`` are looked up like names in nested scopes: the state's own
children first, then its siblings, then outward up to the top level; a full name such as
``session_exercise_rep`` is accepted too, and ``history`` means "back where I came from".
"""
from __future__ import annotations

import logging
import math
import re
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from adapters.gestures import joint_problem, track_problems
from behaviours.yaml_lines import LineLoader, LineMap, line_of
from behaviours.schema import (
    HISTORY,
    PLACEHOLDERS,
    SEPARATOR,
    Behaviour,
    COACHING_TYPES,
    BehaviourError,
    Coaching,
    Gesture,
    Phrase,
    Problem,
    StateSpec,
    Timeout,
    TransitionSpec,
    coaching_problem,
    placeholders_of,
    reachable_states,
)

logger = logging.getLogger(__name__)

_NAME = re.compile(r"^[a-z][a-z0-9]*$")
_IDENT = re.compile(r"^[a-z][a-z0-9_]*$")
_TOP_FIELDS = ("name", "initial", "languages", "coaching", "triggers", "conditions", "phrases",
               "gestures", "states")
_STATE_FIELDS = ("description", "say", "gesture", "done", "on_failure", "rep_feedback", "timeout", "on", "initial",
                 "states", "history")


def default_behaviour_path() -> Path:
    """The shipped squat coach behaviour."""
    return Path(str(resources.files("behaviours") / "squat_coach.yaml"))


# --- the checker ---------------------------------------------------------------------------

def _names(values: Any) -> str:
    return ", ".join(str(v) for v in values) or "none"


class _Checker:
    """Walks the parsed YAML once, collecting dataclasses and problems."""

    def __init__(self, file: str) -> None:
        self.file = file
        self.problems: list[Problem] = []

    def report(self, line: int, message: str) -> None:
        self.problems.append(Problem(self.file, line, message.replace("\r", "\\r").replace("\n", "\\n")))

    def mapping(self, value: Any, what: str, line: int) -> LineMap:
        if isinstance(value, LineMap):
            return value
        if value is not None:
            kind = "a list" if isinstance(value, list) else repr(value)
            self.report(line, f"{what} must be a mapping, got {kind}")
        empty = LineMap()
        empty.line, empty.key_lines = line, {}
        return empty

    def fields(self, node: LineMap, allowed: tuple[str, ...], what: str) -> None:
        for key in node:
            if key not in allowed:
                self.report(line_of(node, key, node.line),
                            f"unknown field '{key}' in {what} (fields: {_names(allowed)})")

    def text(self, node: LineMap, key: str, what: str, default: str | None = None) -> str | None:
        value = node.get(key, default)
        if value is not None and not isinstance(value, str):
            self.report(line_of(node, key, node.line), f"{what} '{key}' must be text, got {value!r}")
            return default
        return value

    def vocabulary(self, doc: LineMap, key: str) -> dict[str, str]:
        """``triggers:`` / ``conditions:``: identifiers with a description each."""
        node = self.mapping(doc.get(key), key, line_of(doc, key, 1))
        found: dict[str, str] = {}
        for name, description in node.items():
            line = line_of(node, name, node.line)
            if not isinstance(name, str) or not _IDENT.match(name):
                self.report(line, f"{key[:-1]} name {name!r} must be a lower-case identifier")
            elif not isinstance(description, str) or not description.strip():
                self.report(line, f"{key[:-1]} '{name}' needs a one-line description")
            else:
                found[name] = description
        return found

    def languages(self, doc: LineMap) -> tuple[str, ...]:
        value = doc.get("languages")
        line = line_of(doc, "languages", doc.line)
        if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
            self.report(line, "languages must be a non-empty list such as [en, de]")
            return ()
        return tuple(value)

    def coaching(self, doc: LineMap, languages: tuple[str, ...]) -> Coaching:
        node = self.mapping(doc.get("coaching"), "coaching", line_of(doc, "coaching", doc.line))
        self.fields(node, tuple(COACHING_TYPES), "coaching")
        values: dict[str, Any] = {}
        for key in COACHING_TYPES:
            if key in node:
                value, problem = coaching_problem(key, node[key], languages)
                if problem is None:
                    values[key] = value
                else:
                    self.report(line_of(node, key, node.line), f"coaching '{key}' {problem}")
        return Coaching(**values)

    def phrases(self, doc: LineMap, languages: tuple[str, ...]) -> dict[str, Phrase]:
        node = self.mapping(doc.get("phrases"), "phrases", line_of(doc, "phrases", doc.line))
        found: dict[str, Phrase] = {}
        for key, per_language in node.items():
            line = line_of(node, key, node.line)
            per_language = self.mapping(per_language, f"phrase '{key}'", line)
            texts: dict[str, tuple[str, ...]] = {}
            for language in languages:
                if language not in per_language:
                    self.report(line, f"phrase '{key}' has no '{language}' phrasing (languages: {_names(languages)})")
            for language, options in per_language.items():
                lang_line = line_of(per_language, language, line)
                if language not in languages:
                    self.report(lang_line, f"phrase '{key}' uses undeclared language '{language}' "
                                           f"(languages: {_names(languages)})")
                    continue
                options = [options] if isinstance(options, str) else options
                if not isinstance(options, list) or not options or not all(isinstance(o, str) for o in options):
                    self.report(lang_line, f"phrase '{key}' [{language}] must be a non-empty list of texts")
                    continue
                for index, option in enumerate(options):
                    self.placeholders(key, language, option, line_of(options, index, lang_line))
                texts[language] = tuple(options)
            found[key] = Phrase(key, texts, line)
        return found

    def placeholders(self, key: str, language: str, text: str, line: int) -> None:
        try:
            used = placeholders_of(text)
        except ValueError as exc:
            self.report(line, f"phrase '{key}' [{language}] is not a valid template: {exc}")
            return
        for name in used:
            if name not in PLACEHOLDERS:
                self.report(line, f"phrase '{key}' [{language}] uses unknown placeholder '{{{name}}}' "
                                  f"(placeholders: {_names(PLACEHOLDERS)})")

    def gestures(self, doc: LineMap) -> dict[str, Gesture]:
        node = self.mapping(doc.get("gestures"), "gestures", line_of(doc, "gestures", doc.line))
        found: dict[str, Gesture] = {}
        for name, body in node.items():
            line = line_of(node, name, node.line)
            body = self.mapping(body, f"gesture '{name}'", line)
            self.fields(body, ("description", "joints"), f"gesture '{name}'")
            joints = self.mapping(body.get("joints"), f"gesture '{name}' joints", line_of(body, "joints", line))
            if not joints:
                self.report(line, f"gesture '{name}' moves no joints")
            names, angles, times, ok = [], [], [], True
            for joint, keys in joints.items():
                track = self.track(name, joint, keys, line_of(joints, joint, line))
                if track is None:
                    ok = False
                    continue
                names.append(joint)
                angles.append(track[0])
                times.append(track[1])
            if ok and names:
                found[name] = Gesture(tuple(names), tuple(angles), tuple(times), name=name,
                                      description=self.text(body, "description", "gesture", "") or "")
        return found

    def track(self, gesture: str, joint: Any, keys: Any, line: int) -> tuple[tuple[float, ...], ...] | None:
        """One joint's keyframes, checked by the robot's rules (:func:`adapters.gestures.track_problems`)."""
        where = f"gesture '{gesture}' joint '{joint}'"
        why = joint_problem(joint)
        if why is not None:
            self.report(line, f"{where} {why}")
            return None
        keys = self.mapping(keys, where, line)
        self.fields(keys, ("angles", "times"), where)
        angles, times = keys.get("angles"), keys.get("times")
        if not isinstance(angles, list) or not isinstance(times, list):
            angles, times = [], []
        problems = track_problems(joint, angles, times)
        for problem in problems:
            self.report(line, f"{where} {problem}")
        return None if problems else (tuple(map(float, angles)), tuple(map(float, times)))

    def states(self, doc: LineMap) -> dict[str, tuple[LineMap, int, str | None]]:
        """First pass: the tree of names (body, line, parent); transitions come once all names are known."""
        raw: dict[str, tuple[LineMap, int, str | None]] = {}
        node = self.mapping(doc.get("states"), "states", line_of(doc, "states", doc.line))
        if not node:
            self.report(line_of(doc, "states", doc.line), "states: at least one state is needed")
        self._collect(node, None, raw)
        return raw

    def _collect(self, node: LineMap, parent: str | None, raw: dict[str, tuple[LineMap, int, str | None]]) -> None:
        for local, body in node.items():
            line = line_of(node, local, node.line)
            if not isinstance(local, str) or not _NAME.match(local) or local == HISTORY:
                self.report(line, f"state name {local!r} must be lower-case letters and digits, no "
                                  f"'{SEPARATOR}' (it joins nested names) and not '{HISTORY}'")
                continue
            name = local if parent is None else parent + SEPARATOR + local
            body = self.mapping(body, f"state '{name}'", line)
            self.fields(body, _STATE_FIELDS, f"state '{name}'")
            raw[name] = (body, line, parent)
            if "states" in body:
                self._collect(self.mapping(body["states"], f"state '{name}' states", line), name, raw)


    # --- second pass: each state's interface, resolved against every name ----------------

    def state_specs(self, raw: dict[str, tuple[LineMap, int, str | None]], vocab: dict[str, Any]) -> dict[str, StateSpec]:
        specs: dict[str, StateSpec] = {}
        for name, (body, line, parent) in raw.items():
            children = tuple(n for n, (_, _, p) in raw.items() if p == name)
            specs[name] = StateSpec(
                name=name, parent=parent, children=children,
                initial=self.initial_child(name, body, line, children),
                say=self.reference(body, "say", name, vocab["phrases"], "phrase"),
                gesture=self.reference(body, "gesture", name, vocab["gesture_names"], "gesture"),
                timeout=self.timeout(name, body, vocab["triggers"]),
                transitions=self.transitions(name, body, raw, vocab),
                history=self.flag(body, "history", name),
                description=self.text(body, "description", f"state '{name}'", "") or "",
                line=line,
                done=self.reference(body, "done", name, vocab["triggers"], "trigger"),
                on_failure=self.reference(body, "on_failure", name, vocab["triggers"], "trigger"),
                rep_feedback=self.flag(body, "rep_feedback", name))
        return specs

    def initial_child(self, name: str, body: LineMap, line: int, children: tuple[str, ...]) -> str | None:
        initial = self.text(body, "initial", f"state '{name}'")
        if not children:
            if initial is not None:
                self.report(line_of(body, "initial", line), f"state '{name}' has an initial state but no children")
            return None
        full = None if initial is None else name + SEPARATOR + initial
        if full not in children:
            locals_ = [c.rsplit(SEPARATOR, 1)[-1] for c in children]
            self.report(line_of(body, "initial", line), f"state '{name}' needs 'initial:' naming one of its "
                                                         f"children ({_names(locals_)}), got {initial!r}")
            return None
        return full

    def reference(self, body: LineMap, key: str, name: str, known: Any, kind: str) -> str | None:
        value = self.text(body, key, f"state '{name}'")
        if value is not None and value not in known:
            self.report(line_of(body, key, body.line),
                        f"state '{name}' uses unknown {kind} '{value}' ({kind}s: {_names(known)})")
            return None
        return value

    def flag(self, body: LineMap, key: str, name: str) -> bool:
        value = body.get(key, False)
        if not isinstance(value, bool):
            self.report(line_of(body, key, body.line), f"state '{name}' '{key}' must be true or false")
            return False
        return value

    def timeout(self, name: str, body: LineMap, triggers: dict[str, str]) -> Timeout | None:
        if "timeout" not in body:
            return None
        line = line_of(body, "timeout", body.line)
        node = self.mapping(body["timeout"], f"state '{name}' timeout", line)
        self.fields(node, ("seconds", "trigger"), f"state '{name}' timeout")
        seconds, trigger = node.get("seconds"), node.get("trigger", "timeout")
        if isinstance(seconds, bool) or not isinstance(seconds, (int, float)) or not 0 < seconds < math.inf:
            self.report(line, f"state '{name}' timeout seconds must be a positive number, got {seconds!r}")
            return None
        if trigger not in triggers:
            self.report(line, f"state '{name}' timeout fires unknown trigger {trigger!r} (triggers: {_names(triggers)})")
            return None
        return Timeout(float(seconds), trigger)

    def transitions(self, name: str, body: LineMap, raw: dict[str, Any], vocab: dict[str, Any]) -> tuple[TransitionSpec, ...]:
        on = self.mapping(body.get("on"), f"state '{name}' on", line_of(body, "on", body.line))
        found: list[TransitionSpec] = []
        for trigger, choices in on.items():
            line = line_of(on, trigger, on.line)
            if trigger not in vocab["triggers"]:
                self.report(line, f"state '{name}' answers unknown trigger {trigger!r} "
                                  f"(triggers: {_names(vocab['triggers'])})")
                continue
            choices = choices if isinstance(choices, list) else [choices]
            for index, choice in enumerate(choices):
                spec = self.transition(name, trigger, choice, line_of(choices, index, line), raw, vocab)
                if spec is not None:
                    found.append(spec)
        return tuple(found)

    def transition(self, name: str, trigger: str, choice: Any, line: int, raw: dict[str, Any],
                   vocab: dict[str, Any]) -> TransitionSpec | None:
        what = f"transition '{trigger}' of state '{name}'"
        if isinstance(choice, str):
            choice = {"to": choice}
        elif isinstance(choice, LineMap):
            self.fields(choice, ("to", "if", "unless"), what)
        else:
            self.report(line, f"{what} must be a state name or {{to: STATE, if: CONDITION}}")
            return None
        guards, ok = {}, True
        for key in ("if", "unless"):
            value = choice.get(key, [])
            value = [value] if isinstance(value, str) else value
            if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
                self.report(line, f"{what} '{key}' must be a condition name or a list of them")
                ok, value = False, []
            for condition in value:
                if condition not in vocab["conditions"]:
                    self.report(line, f"{what} uses unknown condition '{condition}' "
                                      f"(conditions: {_names(vocab['conditions'])})")
                    ok = False
            guards[key] = tuple(value)
        dest = self.destination(name, choice.get("to"), raw, what, line)
        if dest is None or not ok:
            return None
        return TransitionSpec(trigger, name, dest, guards["if"], guards["unless"], line)

    def destination(self, name: str, to: Any, raw: dict[str, Any], what: str, line: int) -> str | None:
        if to == HISTORY:
            if raw[name][0].get("history") is not True:
                self.report(line, f"{what} goes to '{HISTORY}' but the state has no 'history: true'")
                return None
            return HISTORY
        if isinstance(to, str):
            scope: str | None = name
            while scope is not None:
                if scope + SEPARATOR + to in raw:
                    return scope + SEPARATOR + to
                scope = raw[scope][2]
            if to in raw:
                return to
        self.report(line, f"{what} goes to unknown state {to!r} (states: {_names(raw)})")
        return None

    def unanswered(self, behaviour: Behaviour) -> None:
        """A trigger the state fires itself (timeout, done, on_failure) must be one it answers."""
        for name, spec in behaviour.states.items():
            fired = (("timeout", spec.timeout.trigger if spec.timeout else None), ("done", spec.done),
                     ("on_failure", spec.on_failure))
            for what, trigger in fired:
                if trigger is not None and trigger not in behaviour.answers(name):
                    self.report(spec.line, f"state '{name}' {what} fires '{trigger}' but neither the state nor "
                                           f"its parents answer it (answers: {_names(behaviour.answers(name))})")

    def unreachable(self, behaviour: Behaviour) -> None:
        reached = reachable_states(behaviour)
        for name, spec in behaviour.states.items():
            if name not in reached:
                self.report(spec.line, f"state '{name}' is unreachable from '{behaviour.initial}'")


def check_behaviour(path: str | Path) -> tuple[Behaviour | None, list[Problem]]:
    """Validate a behaviour file; return it (``None`` when invalid) and every problem found."""
    file = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        return None, [Problem(file, 0, f"cannot read behaviour file: {exc}")]
    loader = None
    try:
        loader = LineLoader(text)  # its reader already refuses control characters
        doc = loader.get_single_data()
    except (yaml.YAMLError, RecursionError) as exc:  # RecursionError: nested thousands deep
        mark = getattr(exc, "problem_mark", None)
        reason = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        return None, [Problem(file, mark.line + 1 if mark else 0, f"YAML syntax error: {reason}")]
    finally:
        if loader is not None:
            loader.dispose()
    checker = _Checker(file)
    for line, message in loader.problems:
        checker.report(line, message)
    if not isinstance(doc, LineMap):
        checker.report(1, "a behaviour file must be a mapping with 'states', 'phrases', 'gestures', ...")
        return None, checker.problems
    checker.fields(doc, _TOP_FIELDS, "the behaviour")
    languages = checker.languages(doc)
    coaching = checker.coaching(doc, languages)
    vocab = {"triggers": checker.vocabulary(doc, "triggers"), "conditions": checker.vocabulary(doc, "conditions"),
             "phrases": checker.phrases(doc, languages), "gestures": checker.gestures(doc)}
    # a gesture that is declared but broken is reported once, not again at every state using it
    vocab["gesture_names"] = list(doc["gestures"]) if isinstance(doc.get("gestures"), dict) else []
    raw = checker.states(doc)
    states = checker.state_specs(raw, vocab)
    initial = checker.text(doc, "initial", "behaviour")
    if initial not in states or states[initial].parent is not None:
        checker.report(line_of(doc, "initial", doc.line), f"initial {initial!r} must name a top-level state "
                                                          f"({_names(n for n, s in states.items() if s.parent is None)})")
    if checker.problems:  # reachability only means something once every name resolves
        return None, sorted(checker.problems, key=lambda p: p.line)
    name = checker.text(doc, "name", "behaviour", Path(file).stem) or Path(file).stem
    behaviour = Behaviour(name, file, initial, languages, states, vocab["triggers"], vocab["conditions"],
                          vocab["phrases"], vocab["gestures"], coaching)
    checker.unanswered(behaviour)
    checker.unreachable(behaviour)
    if checker.problems:
        return None, sorted(checker.problems, key=lambda p: p.line)
    return behaviour, []


def load_behaviour(path: str | Path | None = None) -> Behaviour:
    """Load a behaviour file (the shipped squat coach when ``path`` is None) or raise BehaviourError."""
    behaviour, problems = check_behaviour(default_behaviour_path() if path is None else path)
    if behaviour is None:
        raise BehaviourError(problems)
    logger.debug("loaded behaviour %s: %d states", behaviour.name, len(behaviour.states))
    return behaviour
