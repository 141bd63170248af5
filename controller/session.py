"""One coaching session: the model of the coaching HSM, reacting to the feedback service on the bus.

The behaviour file says *what* happens (states, phrases, gestures, timeouts); this class is the code
behind it: it turns bus events into triggers, answers the behaviour's conditions, and acts only
through the :class:`~adapters.robot.Robot` (speech, arm gestures, the tablet's web view). It never
talks to NAOqi or Zenoh directly: the bus object is given (``adapters.bus``) and only these of its
methods are used: ``publish(key, dict)``, ``subscribe(key, callback(key, dict))``,
``await query(key, dict, timeout) -> [reply, ...]`` and ``watch_liveliness(key, callback(key, alive))``.

What comes from the service (``coach/<robot>/events``, wire contract in DESIGN.md):

- ``positioning`` (idle mode, ~2.5 Hz): the first one after nobody was visible fires
  ``person_seen`` (and ``person_back``); a change of its ``ok`` fires ``positioned`` /
  ``not_positioned``;
- ``enrollment_done``: the baseline was learnt (``profile_saved`` says whether it reached disk);
- ``rep_done``: queued, and fed to the machine one at a time whenever it is in the ``rep`` state,
  so a rep finished while Pepper is still talking is not lost;
- ``person_lost``; the liveliness token ``coach/<robot>/service`` gives ``service_lost`` /
  ``service_back``;
- ``selection`` (the first usable frame of an exercise: whose subnodes are followed and the
  first-frame ``d_pose``): a known user whose body no longer fits (``learning`` true, or
  ``first_frame_d_pose_px`` above ``d_learning_px``) fires ``body_changed``, and
  ``needs_enrollment`` holds again, once per session.

What Pepper says is the behaviour's phrases with placeholders filled
(:data:`behaviours.schema.PLACEHOLDERS`): ``{move}``, ``{main_issue}`` and ``{progress}`` are
themselves phrases of the behaviour (:data:`behaviours.schema.FRAGMENTS`), and a phrase ``K_one``
or ``K_zero`` is said instead of ``K`` when the number ``K`` counts is 1 or 0
(:data:`behaviours.schema.PLURAL_FORMS`).

Every state entered is logged and published as ``{"event": "state", "state": name}`` on the same
events key; the session ignores those when they come back.
"""
from __future__ import annotations

import asyncio
import logging
import math
import time
from collections import deque
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from adapters.robot import Robot
from behaviours.schema import (
    FRAGMENTS,
    PLURAL_FORMS,
    Behaviour,
    StateSpec,
    placeholders_of,
)
from controller.machine import CoachMachine
from controller.tasks import spawn
from gwr.body25 import GROUPS, INDEX, N_JOINTS
from gwr.messages import DEFAULT_PREFIX, key

logger = logging.getLogger(__name__)

SPEECH_DONE: Mapping[str, str] = {"feedback": "feedback_done", "praise": "praise_done",
                                  "correct": "correct_done", "farewell": "farewell_done"}
"""States (local names) whose end is Pepper finishing what it says, and the trigger that reports it."""

NAOQI_LANGUAGES: Mapping[str, str] = {"en": "English", "de": "German"}

SPOKEN_ISSUES: Mapping[str, Mapping[str, str]] = {
    "en": {"arms": "arms", "head": "head", "legs": "legs", "upper body": "upper body", "feet": "feet",
           "tempo": "tempo"},
    "de": {"arms": "Arme", "head": "Kopf", "legs": "Beine", "upper body": "Oberkörper", "feet": "Füße",
           "tempo": "Tempo"},
}
"""How the ``{joint}`` placeholder names a body-part group (gwr.body25.GROUPS) in each language."""

CONTROL_TIMEOUT_S = 5.0
CLOSE_GRACE_S = 5.0  # at the end, robot calls under way get this long to finish before being cancelled
STEADY_OFFSET = 0.01  # fraction of the frame width (~5 px, ~4 cm at 3 m): standing still between verdicts
PERSON_MIN_JOINTS = 13  # a positioning verdict on fewer visible joints is not a person (gwr.positioning)
ISSUE_ORDER = tuple(GROUPS) + ("tempo",)
PROGRESS_MIN_PX = 0.5  # a change of the mean joint error smaller than this is no progress either way
COUNTED_BY = ("remaining", "count")  # the number a phrase counts: the first of these it uses


def _instruction(moves: list[str]) -> str:
    """The tablet's line from the service's directions: "Step left, turn right"."""
    parts = [m if m.split(" ", 1)[0] in ("turn", "come") else f"step {m}" for m in moves]
    text = ", ".join(parts)
    return text[:1].upper() + text[1:]


@dataclass
class RepRecord:
    """One repetition as the session judged it."""

    index: int
    flagged: list[str]  # joints red in at least coaching.issue_fraction of the rep's frames
    issues: list[str]  # body-part groups of the flagged joints (and "tempo" when it was the issue)
    dominant: str | None
    tempo: float
    mean_error_px: float | None
    red_fraction: dict[str, float]
    feedback: list[str] = field(default_factory=list)  # what Pepper said about it
    group_error_px: dict[str, float | None] = field(default_factory=dict)  # per body-part group, mean joint error
    duration_s: float | None = None

    def to_report(self) -> dict[str, Any]:
        return {"index": self.index, "flagged": self.flagged, "issues": self.issues, "dominant": self.dominant,
                "tempo": self.tempo, "mean_error_px": self.mean_error_px, "group_error_px": self.group_error_px,
                "duration_s": self.duration_s, "feedback": " ".join(self.feedback)}


@dataclass
class SessionRecord:
    """Everything a session did, in order: the material of report.json."""

    user: str
    exercise: str = "squat"
    states: list[str] = field(default_factory=list)
    said: list[str] = field(default_factory=list)
    gestures: list[dict[str, Any]] = field(default_factory=list)
    tablet: list[str] = field(default_factory=list)
    reps: list[RepRecord] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    profile_saved: bool = False
    enrollment: dict[str, Any] | None = None
    summary: dict[str, Any] | None = None
    errors: list[str] = field(default_factory=list)

    def to_report(self) -> dict[str, Any]:
        return {"states": list(self.states), "said": list(self.said), "gestures": list(self.gestures),
                "tablet": list(self.tablet), "reps": [r.to_report() for r in self.reps], "user": self.user,
                "exercise": self.exercise,
                "profile_saved": self.profile_saved, "enrollment": self.enrollment, "summary": self.summary,
                "errors": list(self.errors)}


def rep_verdict(event: Mapping[str, Any], index: int, issue_fraction: float) -> RepRecord:
    """One ``rep_done`` event as the session judges it: the joints red in at least
    ``issue_fraction`` of the rep's frames and their groups are its issues (how persistent an issue
    must be for Pepper to speak of it, the designer's choice); the dominant issue is the service's
    (one rule, :mod:`gwr.verdict`) when it is one of them, or the rep's tempo."""
    joints = event.get("joints") or {}
    red_fraction = {name: float(j.get("red_fraction") or 0.0) for name, j in joints.items() if isinstance(j, Mapping)}
    flagged = [name for name in INDEX if red_fraction.get(name, 0.0) >= issue_fraction]
    issues = [g for g in GROUPS if any(j in flagged for j in GROUPS[g])]
    dominant = event.get("dominant_issue")
    if dominant == "tempo":
        issues.append("tempo")
    elif dominant not in issues:
        dominant = None
    joint_error = {name: float(j["mean_error_px"]) for name, j in joints.items()
                   if isinstance(j, Mapping) and _number(j.get("mean_error_px"))}
    errors = list(joint_error.values())
    group_error = {}
    for group, names in GROUPS.items():
        seen = [joint_error[n] for n in names if n in joint_error]
        group_error[group] = round(sum(seen) / len(seen), 3) if seen else None
    duration = event.get("duration_s")
    return RepRecord(index=index, flagged=flagged, issues=issues, dominant=dominant,
                     tempo=float(event.get("tempo") or 0.0),
                     mean_error_px=round(sum(errors) / len(errors), 3) if errors else None,
                     red_fraction=red_fraction, group_error_px=group_error,
                     duration_s=float(duration) if _number(duration) else None)


def main_issue(reps: list[RepRecord]) -> tuple[str | None, int]:
    """The most frequent dominant issue over ``reps`` (ties: the first in ``ISSUE_ORDER``) and the
    number of reps it dominated; (None, 0) without one."""
    counts: dict[str, int] = {}
    for r in reps:
        if r.dominant is not None:
            counts[r.dominant] = counts.get(r.dominant, 0) + 1
    if not counts:
        return None, 0
    main = max(counts, key=lambda i: (counts[i], -ISSUE_ORDER.index(i)))
    return main, counts[main]


def move_phrase(moves: list[str], visible: bool) -> str:
    """The phrase ``{move}`` is made of: ``move_<direction>`` of the latest positioning verdict's first
    direction, ``move_still`` when framed well, ``move_view`` when nobody is seen."""
    return "move_" + (moves[0].replace(" ", "_") if moves else ("still" if visible else "view"))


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


def _number(value: Any) -> bool:
    """A finite JSON number (not a bool)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


class CoachSession:
    """The coaching session for one user on one robot: the model of a :class:`CoachMachine`.

    Parameters
    ----------
    behaviour : Behaviour
        Validated behaviour (its ``coaching`` numbers drive the conditions).
    robot : Robot
        Connected robot adapter; the session calls only its coroutines.
    bus : object
        ``publish`` / ``subscribe`` / ``query`` / ``watch_liveliness`` (see the module docstring).
    robot_id : str, default="pepper"
    user : str, default="friend"
        The user's id, also spoken as ``{user}``.
    enrolled : bool or callable returning bool, default=False
        Whether the user already has a stored profile (asked when ``needs_enrollment`` is evaluated).
    tablet_url : str or None
        The live view's page, shown on the tablet for the whole session.
    on_view : callable(dict) or None
        Receives display updates (``instruction``, ``rep``) for the live view.
    """

    def __init__(self, behaviour: Behaviour, robot: Robot, bus: Any, *, robot_id: str = "pepper",
                 user: str = "friend", exercise: str = "squat", enrolled: bool | Callable[[], bool] = False,
                 language: str | None = None, tablet_url: str | None = None, prefix: str = DEFAULT_PREFIX,
                 on_view: Callable[[dict[str, Any]], None] | None = None,
                 control_timeout: float = CONTROL_TIMEOUT_S) -> None:
        self.behaviour, self.robot, self.bus = behaviour, robot, bus
        self.robot_id, self.user, self.exercise = robot_id, user, exercise
        self.coaching = behaviour.coaching
        self.language = language or self.coaching.language
        if self.language not in behaviour.languages:
            raise ValueError(f"language {self.language!r} is not one of the behaviour's "
                             f"({', '.join(behaviour.languages)})")
        self.tablet_url, self.prefix, self.on_view = tablet_url, prefix, on_view
        self._enrolled = enrolled
        self.control_timeout = control_timeout
        self.record = SessionRecord(user=user, exercise=exercise)
        self.keys = {k: key(robot_id, k, prefix) for k in ("events", "control", "service")}
        self.machine = CoachMachine(self, behaviour)
        # what the session knows
        self.visible = False
        self.positioned = False
        self._last_offset: float | None = None
        self.service_mode = "idle"
        self.count = 0
        self.clean_streak = 0
        self._pending_reps: deque[dict[str, Any]] = deque()
        self._rep_events = 0
        self._choices: dict[str, int] = {}
        self._entry = 0  # counts state entries, so a late speech completion cannot end a newer state
        self._moves: list[str] = []  # the latest positioning verdict's directions
        self._body_checked = False  # one re-enrolment per session at most
        self.stop_reason: str | None = None
        self._check_fragments()
        # plumbing
        self._loop: asyncio.AbstractEventLoop | None = None
        self._inbox: asyncio.Queue[str | Callable[[], str | None]] | None = None
        self._tasks: set[asyncio.Task[Any]] = set()
        self._speech_lock: asyncio.Lock | None = None
        self._handles: list[Any] = []
        self._in_session = False
        self._finished: asyncio.Event | None = None
        self._pump_task: asyncio.Task[Any] | None = None

    # ------------------------------------------------------------------ conditions (behaviour)
    @property
    def is_positioned(self) -> bool:
        """The person is fully in the frame right now (the latest positioning verdict)."""
        return self.positioned

    @property
    def needs_enrollment(self) -> bool:
        """The user has no stored profile yet."""
        enrolled = self._enrolled() if callable(self._enrolled) else self._enrolled
        return not enrolled

    @property
    def issue_found(self) -> bool:
        """An issue of the last rep was an issue in ``correct_after`` reps in a row."""
        return self.issue_to_correct() is not None

    @property
    def praise_due(self) -> bool:
        """``praise_every`` reps in a row without an issue since the last praise."""
        return self.clean_streak >= self.coaching.praise_every

    @property
    def all_reps_done(self) -> bool:
        return self.count >= self.coaching.reps

    def issue_to_correct(self) -> str | None:
        """The dominant issue of the last rep if it was an issue in each of the last ``correct_after`` reps."""
        n = self.coaching.correct_after
        recent = self.record.reps[-n:]
        if not recent or len(recent) < n:
            return None
        persistent = [i for i in ISSUE_ORDER if all(i in r.issues for r in recent)]
        if not persistent:
            return None
        last = recent[-1]
        return last.dominant if last.dominant in persistent else persistent[0]

    def waits_for(self, trigger: str) -> bool:
        """The active state (or one of its parents) answers ``trigger``: what the session waits for now."""
        return trigger in self.machine.answers()

    @property
    def running(self) -> bool:
        """The session has started and not yet ended."""
        return self._finished is not None and not self._finished.is_set() and self._inbox is not None

    def request_stop(self, reason: str) -> None:
        """End the session as the ``stop`` trigger does (a signal, an operator); thread-unsafe, call on the loop."""
        self.stop_reason = reason
        self.record.events.append({"event": "stop", "reason": reason})
        if self._inbox is not None:
            self.enqueue("stop")

    # ------------------------------------------------------------------ running
    async def run(self, timeout: float | None = None) -> SessionRecord:
        """Start the session, wait until it is back in ``idle`` (or ``timeout`` s), then clean up."""
        await self.open()
        try:
            await self.fire("start")
            try:
                await asyncio.wait_for(self._finished.wait(), timeout)
            except asyncio.TimeoutError:
                self.record.errors.append(f"session did not end within {timeout} s (state {self.machine.state})")
                logger.warning("session timed out in %s", self.machine.state)
        finally:
            await self.close()
        return self.record

    async def open(self) -> None:
        """Subscribe to the bus and the robot's head, start the trigger pump."""
        self._loop = asyncio.get_running_loop()
        self._inbox = asyncio.Queue()
        self._speech_lock = asyncio.Lock()
        self._finished = asyncio.Event()
        self._pump_task = self._spawn(self._pump(), "trigger pump")
        self._handles.append(self.bus.subscribe(self.keys["events"], self._threadsafe(self._on_event)))
        self._handles.append(self.bus.watch_liveliness(self.keys["service"], self._threadsafe(self._on_liveliness)))
        self.robot.on_touch(self._on_touch)

    async def close(self) -> None:
        """Stop the service's exercise, cancel timers and tasks, undeclare subscriptions. Idempotent."""
        if self.service_mode != "idle":
            await self._control("stop")
        for handle in self._handles:
            try:
                handle.close()
            except Exception as exc:  # noqa: BLE001 - the transport may be closing already
                logger.debug("undeclare failed: %s", exc)
        self._handles.clear()
        await self.machine.close()
        if self._pump_task is not None:
            self._pump_task.cancel()
        tasks = [t for t in self._tasks if not t.done()]
        under_way = [t for t in tasks if t is not self._pump_task]
        if under_way:  # what is under way (the farewell, hiding the tablet) may finish, briefly
            await asyncio.wait(under_way, timeout=CLOSE_GRACE_S)
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        self._tasks.clear()

    async def fire(self, trigger: str) -> None:
        """Queue a trigger for the machine (processed in order by the pump)."""
        self.enqueue(trigger)

    def enqueue(self, item: str | Callable[[], str | None]) -> None:
        """Queue a trigger, or a callable deciding on the trigger when its turn comes (None: nothing)."""
        if self._inbox is None:
            raise RuntimeError("session is not open")
        self._inbox.put_nowait(item)

    async def _pump(self) -> None:
        assert self._inbox is not None
        while True:
            item = await self._inbox.get()
            trigger = item() if callable(item) else item
            if trigger is None:
                continue
            if trigger not in self.machine.answers():
                logger.debug("%s ignores %s", self.machine.state, trigger)
                continue
            try:
                await self.machine.fire(trigger)
            except Exception as exc:  # a failing callback must not stop the session's event handling
                logger.exception("trigger %s failed in %s", trigger, self.machine.state)
                self.record.errors.append(f"{trigger} in {self.machine.state}: {exc}")

    def _spawn(self, coro: Awaitable[Any], what: str) -> asyncio.Task[Any]:
        return spawn(coro, what, self._tasks, self.record.errors)

    def _threadsafe(self, handler: Callable[..., None]) -> Callable[..., None]:
        """Bus callbacks may come from a transport thread: hand them to the loop."""
        loop = self._loop
        assert loop is not None

        def callback(*args: Any) -> None:
            if not loop.is_closed():
                loop.call_soon_threadsafe(handler, *args)
        return callback

    # ------------------------------------------------------------------ bus input
    def _on_event(self, _key: str, payload: Any) -> None:
        if not isinstance(payload, Mapping) or not isinstance(payload.get("event"), str):
            logger.warning("events: ignoring malformed event %r", payload)
            return
        name = payload["event"]
        if name == "state":
            return  # our own
        self.record.events.append({k: v for k, v in payload.items() if k != "joints"})
        if name == "positioning":
            self._on_positioning(payload)
        elif name == "rep_done":
            self._pending_reps.append(dict(payload))
            self.enqueue(self._next_rep)
        elif name == "enrollment_done":
            self.record.enrollment = {k: payload.get(k) for k in ("triggered", "first_frame_d_pose_px", "profile_saved")}
            self.record.profile_saved = bool(payload.get("profile_saved"))
            self.service_mode = "idle"
            self._enrolled = True
            self.enqueue("enrollment_done")
        elif name == "selected":
            self._on_selection(payload)
        elif name == "person_lost":
            self.visible = self.positioned = False
            self._last_offset = None
            self._pending_reps.clear()
            self.enqueue("person_lost")

    def _on_positioning(self, payload: Mapping[str, Any]) -> None:
        joints = payload.get("joints") if isinstance(payload.get("joints"), Mapping) else {}
        missing = joints.get("missing") or []
        if isinstance(missing, list) and len(missing) > N_JOINTS - PERSON_MIN_JOINTS:
            return  # nobody (or too little of them) in the picture: person_lost comes from the service
        centre = payload.get("centre") if isinstance(payload.get("centre"), Mapping) else {}
        offset = centre.get("offset")
        offset = float(offset) if isinstance(offset, (int, float)) else None
        previous, self._last_offset = self._last_offset, offset
        # positioned = framed well on two verdicts in a row without moving: someone walking through
        # the tolerance is not yet standing where the exercise will be scored
        steady = offset is not None and previous is not None and abs(offset - previous) <= STEADY_OFFSET
        ok = bool(payload.get("ok")) and (steady or self.positioned)
        moves = [m for m in payload.get("move") or [] if isinstance(m, str)]
        self._moves = moves
        self._view(instruction=_instruction(moves) if moves and not ok else None)
        changed = ok != self.positioned
        self.positioned = ok
        if not self.visible:
            self.visible = True
            self.enqueue("person_seen")
            self.enqueue("person_back")
        if changed:
            self.enqueue("positioned" if ok else "not_positioned")

    def _on_selection(self, payload: Mapping[str, Any]) -> None:
        """A known user whose body no longer fits their subnodes: back to enrolment (once).

        Whether it fits is the service's verdict (``learning_needed``, Algorithm 2's trigger as the
        service applies it); the session has no rule of its own."""
        d = payload.get("first_frame_d_pose_px")
        if payload.get("learning_needed") is not True:
            return
        if self.needs_enrollment or self._body_checked or self.service_mode != "exercise":
            return
        self._body_checked = True
        logger.info("%s: the body no longer fits the stored subnodes (%s): enrolling again", self.user,
                    payload.get("learning_rule") or f"first-frame d_pose {d} px")
        self.record.enrollment = {"reason": "body_changed", "first_frame_d_pose_px": d}
        self._enrolled = False
        self.enqueue("body_changed")

    def _on_liveliness(self, _key: str, alive: bool) -> None:
        logger.info("feedback service %s", "up" if alive else "gone")
        if not alive:
            self.service_mode = "idle"
        self.enqueue("service_back" if alive else "service_lost")

    def _on_touch(self, sensor: str) -> None:
        logger.info("head touched (%s): stopping the session", sensor)
        self.record.events.append({"event": "touch", "sensor": sensor})
        if self._inbox is not None:
            self.enqueue("stop")

    def _next_rep(self) -> str | None:
        """Feed one finished rep to the machine when it waits for one."""
        if not self._pending_reps or self.machine.state != "session_exercise_rep":
            return None
        event = self._pending_reps.popleft()
        self.count += 1
        rep = rep_verdict(event, self.count, self.coaching.issue_fraction)
        self.record.reps.append(rep)
        self.clean_streak = 0 if rep.issues else self.clean_streak + 1
        logger.info("rep %d: issues %s, tempo %.2f", rep.index, rep.issues or "none", rep.tempo)
        self._view(rep=self.count)
        return "rep_done"

    # ------------------------------------------------------------------ entry hooks
    def on_state(self, name: str, spec: StateSpec) -> None:
        """Every state entered: record, log, publish; start its speech and gesture."""
        self._entry += 1
        self.record.states.append(name)
        logger.info("state %s", name)
        self.bus.publish(self.keys["events"], {"event": "state", "state": name, "user": self.user,
                                               "count": self.count, "stamp": time.time()})
        local = spec.local_name
        if spec.say is None and spec.gesture is None and local not in SPEECH_DONE:
            return
        text = self._phrase(spec.say) if spec.say is not None else None
        self._spawn(self._perform(name, self._entry, text, spec.gesture, SPEECH_DONE.get(local)), f"{name} speech")

    def on_enter_session(self) -> None:
        if self._in_session:  # back from ``paused``: the session goes on where it was
            return
        self._in_session = True
        self.count = self.clean_streak = 0
        self._body_checked = False
        self._pending_reps.clear()
        if self.tablet_url is not None:
            self._spawn(self._show_tablet(self.tablet_url), "tablet")

    def on_enter_session_greet(self) -> None:
        if self.visible:
            self.enqueue("person_seen")

    def on_enter_session_positioning(self) -> None:
        if self.service_mode != "idle":  # positioning verdicts come from the service in idle mode
            self._spawn(self._control("stop"), "control stop")
        if self.positioned:
            self.enqueue("positioned")

    def on_enter_session_waiting(self) -> None:
        if self.service_mode != "idle":  # idle mode tells us (positioning) when the person is back
            self._spawn(self._control("stop"), "control stop")

    def on_enter_session_enrollment(self) -> None:
        self._spawn(self._control("enroll"), "control enroll")

    def on_enter_session_exercise(self) -> None:
        if self.service_mode != "exercise":
            self._spawn(self._control("start"), "control start")

    def on_enter_session_exercise_rep(self) -> None:
        self.enqueue(self._next_rep)

    def on_enter_session_praise(self) -> None:
        self.clean_streak = 0

    def on_enter_session_farewell(self) -> None:
        self.record.summary = self.summary()
        self._view(instruction=self.summary_line())
        self.bus.publish(self.keys["events"], {"event": "summary", **self.record.summary})
        if self.service_mode != "idle":
            self._spawn(self._control("stop"), "control stop")

    def on_enter_idle(self) -> None:
        self._in_session = False
        if self.tablet_url is not None:
            self._spawn(self._hide_tablet(), "tablet")
        if self._finished is not None:
            self._finished.set()

    # ------------------------------------------------------------------ acting through the robot
    def _values(self) -> dict[str, Any]:
        issue = self.issue_to_correct() or (self.record.reps[-1].dominant if self.record.reps else None)
        spoken = SPOKEN_ISSUES.get(self.language, SPOKEN_ISSUES["en"])
        values: dict[str, Any] = {
            "user": self.user, "count": self.count, "reps": self.coaching.reps,
            "remaining": max(self.coaching.reps - self.count, 0),
            "joint": spoken.get(issue, issue) if issue else spoken["upper body"]}
        summary = self.record.summary or self.summary()
        main = summary["main_issue"]
        progress = summary["progress_px"]
        keys = {"move": move_phrase(self._moves, self.visible),
                "main_issue": "issue_main" if main else "issue_none",
                "progress": ("progress_none" if progress is None else "progress_better" if progress >= PROGRESS_MIN_PX
                             else "progress_worse" if progress <= -PROGRESS_MIN_PX else "progress_same")}
        fragment_values = dict(values, joint=spoken.get(main, main) if main else values["joint"])
        for name, phrase_key in keys.items():
            if phrase_key not in self.behaviour.phrases:  # a direction the behaviour has no words for
                phrase_key = FRAGMENTS[name][-1]
            values[name] = self._render(phrase_key, fragment_values) if phrase_key in self.behaviour.phrases else ""
        return values

    def _phrase(self, phrase_key: str) -> str:
        values = self._values()
        phrase_key = plural_key(self.behaviour, phrase_key, self.language, values)
        return " ".join(self._render(phrase_key, values).split())  # an empty fragment leaves no gap

    def _render(self, phrase_key: str, values: Mapping[str, Any]) -> str:
        choice = self._choices.get(phrase_key, 0)
        self._choices[phrase_key] = choice + 1
        return self.behaviour.phrases[phrase_key].render(self.language, values, choice)

    def _check_fragments(self) -> None:
        """A behaviour whose phrases use ``{move}`` etc. must have the phrases those are made of."""
        used = {n for p in self.behaviour.phrases.values() for texts in p.texts.values() for t in texts
                for n in placeholders_of(t)}
        for name, keys in FRAGMENTS.items():
            missing = [k for k in keys if k not in self.behaviour.phrases]
            if name in used and keys[-1] in missing:
                raise ValueError(f"{self.behaviour.path}: phrases use {{{name}}} but there is no phrase "
                                 f"'{keys[-1]}' (its phrases: {', '.join(keys)})")

    async def _perform(self, state: str, entry: int, text: str | None, gesture: str | None,
                       done: str | None) -> None:
        """Say and gesture (together), one state after the other; then report completion if still there."""
        assert self._speech_lock is not None
        async with self._speech_lock:
            jobs = []
            if text is not None:
                self.record.said.append(text)
                if self.record.reps and state.rsplit("_", 1)[-1] in SPEECH_DONE and state != "session_farewell":
                    self.record.reps[-1].feedback.append(text)
                jobs.append(self.robot.say(text, NAOQI_LANGUAGES.get(self.language)))
            if gesture is not None:
                g = self.behaviour.gestures[gesture]
                self.record.gestures.append({"name": gesture, "state": state, "joints": list(g.names)})
                jobs.append(self.robot.gesture(g))
            results = await asyncio.gather(*jobs, return_exceptions=True)
        for result in results:
            if isinstance(result, BaseException):
                logger.error("%s: robot call failed: %s", state, result)
                self.record.errors.append(f"{state}: {result}")
        if done is not None and entry == self._entry and self.machine.state == state:
            self.enqueue(done)

    async def _show_tablet(self, url: str) -> None:
        await self.robot.show_tablet(url)
        self.record.tablet.append(url)

    async def _hide_tablet(self) -> None:
        await self.robot.hide_tablet()

    async def _control(self, cmd: str) -> dict[str, Any]:
        """Ask the feedback service to start / stop / enroll; the reply, or ``{"ok": False}``."""
        request = {"cmd": cmd, "user": self.user, "exercise": self.exercise}
        self.service_mode = {"start": "exercise", "enroll": "enroll"}.get(cmd, "idle")
        try:
            replies = await self.bus.query(self.keys["control"], request, self.control_timeout)
            reply = replies[0] if replies else {"ok": False, "error": "no reply (is the feedback service up?)"}
        except Exception as exc:  # noqa: BLE001 - a closed bus: the liveliness watch handles a lost service
            reply = {"ok": False, "error": str(exc)}
        if not isinstance(reply, Mapping) or not reply.get("ok"):
            error = reply.get("error") if isinstance(reply, Mapping) else reply
            logger.error("control %s refused: %s", cmd, error)
            self.record.errors.append(f"control {cmd}: {error}")
            return dict(reply) if isinstance(reply, Mapping) else {"ok": False, "error": str(reply)}
        logger.info("control %s: %s", cmd, reply)
        return dict(reply)

    def _view(self, **update: Any) -> None:
        if self.on_view is not None:
            self.on_view({k: v for k, v in update.items()})

    # ------------------------------------------------------------------ summary
    def summary(self) -> dict[str, Any]:
        """Reps done, the main issue (the most frequent dominant issue over the reps) and the
        progress since the first rep."""
        reps = self.record.reps
        main, main_reps = main_issue(reps)
        first = reps[0].mean_error_px if reps else None
        last = reps[-1].mean_error_px if reps else None
        progress = round(first - last, 3) if first is not None and last is not None else None
        return {"reps": len(reps), "target": self.coaching.reps, "main_issue": main,
                "main_issue_reps": main_reps,
                "clean_reps": sum(1 for r in reps if not r.issues),
                "first_rep_error_px": first, "last_rep_error_px": last, "progress_px": progress}

    def summary_line(self) -> str:
        s = self.record.summary or self.summary()
        parts = [f"{s['reps']} reps"]
        parts.append(f"main issue: {s['main_issue']}" if s["main_issue"] else "no issue")
        if s["progress_px"] is not None:
            parts.append(f"error {s['first_rep_error_px']:.1f} -> {s['last_rep_error_px']:.1f} px")
        return ", ".join(parts)
