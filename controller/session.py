"""One coaching session: the model of the coaching HSM, reacting to the feedback service on the bus.

The behaviour file says *what* happens (states, phrases, gestures, timeouts, which trigger a
state's speech fires when done or when a robot call fails); this class is the code behind it: it
turns bus events into triggers, answers the behaviour's conditions, and acts only through the
:class:`~adapters.robot.Robot` (speech, arm gestures, the tablet's web view). It never talks to
NAOqi or Zenoh directly: the bus object is given (``adapters.bus``) and only these of its methods
are used: ``publish(key, dict)``, ``subscribe(key, callback(key, dict))``, ``await query(key,
dict, timeout) -> [reply, ...]`` and ``watch_liveliness(key, callback(key, alive))``. The bus
delivers on the session's loop (a bus made with ``loop=``, or one whose publishers are on it).

What comes from the service (``coach/<robot>/events``, decoded once into the types of
:mod:`gwr.messages`, wire contract in docs/wire-contract.md) and what it fires:

- :class:`~gwr.messages.Positioning`: ``person_seen``/``person_back``, ``positioned`` /
  ``not_positioned`` (:mod:`controller.events`);
- :class:`~gwr.messages.EnrollmentDone`: ``enrollment_done``;
- :class:`~gwr.messages.RepDone`: queued, and fed to the machine one at a time whenever its active
  state answers ``rep_done``, so a rep finished while Pepper is still talking is not lost;
- :class:`~gwr.messages.PersonLost`: ``person_lost``; the liveliness token ``coach/<robot>/service``
  gives ``service_lost`` / ``service_back``;
- :class:`~gwr.messages.Selected`: a known user whose body no longer fits (``learning_needed``)
  fires ``body_changed``, and ``needs_enrollment`` holds again, once per session, and never after
  an enrolment of this session.

What Pepper says is the behaviour's phrases (:mod:`controller.phrases`); what the session keeps
is :mod:`controller.records`. Every state entered is logged and published as
:class:`~gwr.messages.StateEntered` on the same events key; the session ignores those when they
come back.
"""
from __future__ import annotations

import asyncio
import logging
import time
from collections import deque
from collections.abc import Awaitable, Callable
from typing import Any

from adapters.robot import Robot
from behaviours.schema import Behaviour, StateSpec
from controller.control import ServiceControl
from controller.events import Perception
from controller.machine import CoachMachine
from controller.phrases import NAOQI_LANGUAGES, Phrases
from controller.pump import TriggerPump
from controller.records import SessionRecord, persistent_issue, rep_verdict, summarize, summary_line
from gwr.messages import (
    DEFAULT_PREFIX,
    EnrollmentDone,
    Event,
    MessageError,
    PersonLost,
    Positioning,
    RepDone,
    Selected,
    StateEntered,
    decode_event,
    key,
)

logger = logging.getLogger(__name__)

CONTROL_TIMEOUT_S = 5.0
CLOSE_GRACE_S = 5.0  # at the end, robot calls under way get this long to finish before being cancelled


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
        self.phrases = Phrases(behaviour, language or self.coaching.language)
        self.tablet_url, self.prefix, self.on_view = tablet_url, prefix, on_view
        self._enrolled = enrolled
        self.control_timeout = control_timeout
        self.record = SessionRecord(user=user, exercise=exercise)
        self.keys = {k: key(robot_id, k, prefix) for k in ("events", "control", "service")}
        self.machine = CoachMachine(self, behaviour)
        # what the session knows
        self.person = Perception()
        self.control = ServiceControl(bus, self.keys["control"], user, exercise, control_timeout, self.record.errors)
        self.count = 0
        self.clean_streak = 0
        self._pending_reps: deque[RepDone] = deque()
        self._entry = 0  # counts state entries, so a late speech completion cannot end a newer state
        self._body_checked = False  # one re-enrolment per session at most
        self.stop_reason: str | None = None
        # plumbing
        self.pump = TriggerPump(self.machine, self.record.errors)
        self._speech_lock: asyncio.Lock | None = None
        self._handles: list[Any] = []
        self._in_session = False
        self._finished: asyncio.Event | None = None

    @property
    def language(self) -> str:
        """The language Pepper speaks (one of the behaviour's)."""
        return self.phrases.language

    @language.setter
    def language(self, language: str) -> None:
        self.phrases = Phrases(self.behaviour, language)

    # ------------------------------------------------------------------ conditions (behaviour)
    @property
    def visible(self) -> bool:
        """Somebody is in the picture (since the first positioning verdict on them)."""
        return self.person.visible

    @property
    def is_positioned(self) -> bool:
        """The person is fully in the frame right now (the latest positioning verdict)."""
        return self.person.positioned

    @property
    def in_view(self) -> bool:
        """Every joint of the person is in the frame (the latest verdict), though perhaps not where
        the positioning check would have them: after a hint, they are coached where they stand."""
        return self.person.in_view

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
        return persistent_issue(self.record.reps, self.coaching.correct_after)

    def waits_for(self, trigger: str) -> bool:
        """The active state (or one of its parents) answers ``trigger``: what the session waits for now."""
        return trigger in self.machine.answers()

    @property
    def running(self) -> bool:
        """The session has started and not yet ended."""
        return self._finished is not None and not self._finished.is_set() and self.pump.open

    def request_stop(self, reason: str) -> None:
        """End the session as the ``stop`` trigger does (a signal, an operator); thread-unsafe, call on the loop."""
        self.stop_reason = reason
        self.record.events.append({"event": "stop", "reason": reason})
        if self.pump.open:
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
        delivers_on = getattr(self.bus, "loop", None)
        if delivers_on is not None and delivers_on is not asyncio.get_running_loop():
            raise ValueError("the bus delivers on another event loop than the session's")
        self._speech_lock = asyncio.Lock()
        self._finished = asyncio.Event()
        self.pump.start()
        self._handles.append(self.bus.subscribe(self.keys["events"], self._on_event))
        self._handles.append(self.bus.watch_liveliness(self.keys["service"], self._on_liveliness))
        self.robot.on_touch(self._on_touch)

    async def close(self) -> None:
        """Stop the service's exercise, cancel timers and tasks, undeclare subscriptions. Idempotent."""
        if self.control.mode != "idle":
            await self.control.send("stop")
        for handle in self._handles:
            try:
                handle.close()
            except Exception as exc:  # noqa: BLE001 - the transport may be closing already
                logger.debug("undeclare failed: %s", exc)
        self._handles.clear()
        await self.machine.close()
        await self.pump.close(CLOSE_GRACE_S)

    async def fire(self, trigger: str) -> None:
        """Queue a trigger for the machine (processed in order by the pump)."""
        self.enqueue(trigger)

    def enqueue(self, item: str | Callable[[], str | None]) -> None:
        """Queue a trigger, or a callable deciding on the trigger when its turn comes (None: nothing)."""
        if not self.pump.open:
            raise RuntimeError("session is not open")
        self.pump.put(item)

    def quiet(self) -> bool:
        """Nothing left to do now (:meth:`controller.pump.TriggerPump.quiet`)."""
        return self.pump.quiet()

    def _spawn(self, coro: Awaitable[Any], what: str) -> asyncio.Task[Any]:
        return self.pump.spawn(coro, what)

    # ------------------------------------------------------------------ bus input
    def _on_event(self, _key: str, payload: Any) -> None:
        try:
            event = decode_event(payload)
        except MessageError as exc:
            logger.warning("events: ignoring a malformed event (%s): %r", exc, payload)
            return
        if isinstance(event, StateEntered):
            return  # our own
        self.record.events.append({k: v for k, v in payload.items() if k != "joints"})
        match event:
            case Positioning():
                self._on_positioning(event)
            case RepDone():
                self._pending_reps.append(event)
                self.enqueue(self._next_rep)
            case EnrollmentDone():
                self.record.enrollment = {"triggered": event.triggered,
                                          "first_frame_d_pose_px": event.first_frame_d_pose_px,
                                          "profile_saved": event.profile_saved}
                self.record.profile_saved = event.profile_saved
                self.control.mode = "idle"
                self._enrolled = True
                self._body_checked = True  # learnt just now from the body standing there
                self.enqueue("enrollment_done")
            case Selected():
                self._on_selection(event)
            case PersonLost():
                self.person.lost()
                self._pending_reps.clear()
                self.enqueue("person_lost")
            case Event():
                logger.debug("events: %s is not for the session", event.event)

    def _on_positioning(self, event: Positioning) -> None:
        verdict = self.person.positioning(event)
        if verdict is None:
            return  # nobody (or too little of them) in the picture: person_lost comes from the service
        self._view(instruction=verdict.instruction)
        for trigger in verdict.triggers:
            self.enqueue(trigger)

    def _on_selection(self, event: Selected) -> None:
        """A known user whose body no longer fits their subnodes: back to enrolment (once).

        Whether it fits is the service's verdict (``learning_needed``, Algorithm 2's trigger as the
        service applies it); the session has no rule of its own. A user enrolled in this session is
        not asked again: their subnodes are seconds old, and a real person's standing differs from
        the baseline's by a hanging wrist's swing, which the trigger may read as another body."""
        if not event.learning_needed:
            return
        if self.needs_enrollment or self._body_checked or self.control.mode != "exercise":
            return
        self._body_checked = True
        d = event.first_frame_d_pose_px
        logger.info("%s: the body no longer fits the stored subnodes (%s): enrolling again", self.user,
                    event.learning_rule or f"first-frame d_pose {d} px")
        self.record.enrollment = {"reason": "body_changed", "first_frame_d_pose_px": d}
        self._enrolled = False
        self.enqueue("body_changed")

    def _on_liveliness(self, _key: str, alive: bool) -> None:
        logger.info("feedback service %s", "up" if alive else "gone")
        if not alive:
            self.control.mode = "idle"
        self.enqueue("service_back" if alive else "service_lost")

    def _on_touch(self, sensor: str) -> None:
        logger.info("head touched (%s): stopping the session", sensor)
        self.record.events.append({"event": "touch", "sensor": sensor})
        if self.pump.open:
            self.enqueue("stop")

    def _next_rep(self) -> str | None:
        """Feed one finished rep to the machine when it waits for one."""
        if not self._pending_reps or not self.waits_for("rep_done"):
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
        self.bus.publish(self.keys["events"], StateEntered(name, self.user, self.count, time.time()).to_dict())
        if spec.say is None and spec.gesture is None and spec.done is None:
            return
        text = self.phrases.say(spec.say, self._values()) if spec.say is not None else None
        self._spawn(self._perform(spec, self._entry, text), f"{name} speech")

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
        if self.control.mode != "idle":  # positioning verdicts come from the service in idle mode
            self._spawn(self.control.send("stop"), "control stop")
        if self.person.positioned:
            self.enqueue("positioned")

    def on_enter_session_waiting(self) -> None:
        if self.control.mode != "idle":  # idle mode tells us (positioning) when the person is back
            self._spawn(self.control.send("stop"), "control stop")

    def on_enter_session_enrollment(self) -> None:
        self._spawn(self.control.send("enroll"), "control enroll")

    def on_enter_session_exercise(self) -> None:
        if self.control.mode != "exercise":
            self._spawn(self.control.send("start"), "control start")

    def on_enter_session_exercise_rep(self) -> None:
        self.enqueue(self._next_rep)

    def on_enter_session_praise(self) -> None:
        self.clean_streak = 0

    def on_enter_session_farewell(self) -> None:
        self.record.summary = self.summary()
        self._view(instruction=self.summary_line())
        self.bus.publish(self.keys["events"], Event("summary", dict(self.record.summary)).to_dict())
        if self.control.mode != "idle":
            self._spawn(self.control.send("stop"), "control stop")

    def on_enter_idle(self) -> None:
        self._in_session = False
        if self.tablet_url is not None:
            self._spawn(self.robot.hide_tablet(), "tablet")
        if self._finished is not None:
            self._finished.set()

    # ------------------------------------------------------------------ acting through the robot
    def _values(self) -> dict[str, Any]:
        reps = self.record.reps
        summary = self.record.summary or self.summary()
        base = {"user": self.user, "count": self.count, "reps": self.coaching.reps,
                "remaining": max(self.coaching.reps - self.count, 0)}
        return self.phrases.values(base, issue=self.issue_to_correct() or (reps[-1].dominant if reps else None),
                                   main_issue=summary["main_issue"], progress_px=summary["progress_px"],
                                   moves=self.person.moves, visible=self.person.visible)

    async def _perform(self, spec: StateSpec, entry: int, text: str | None) -> None:
        """Say and gesture (together), one state after the other; then, if still in the state, fire its
        ``done`` trigger, or its ``on_failure`` trigger when a robot call failed."""
        assert self._speech_lock is not None
        state = spec.name
        async with self._speech_lock:
            jobs = []
            if text is not None:
                self.record.said.append(text)
                if self.record.reps and spec.rep_feedback:
                    self.record.reps[-1].feedback.append(text)
                jobs.append(self.robot.say(text, NAOQI_LANGUAGES.get(self.language)))
            if spec.gesture is not None:
                g = self.behaviour.gestures[spec.gesture]
                self.record.gestures.append({"name": spec.gesture, "state": state, "joints": list(g.names)})
                jobs.append(self.robot.gesture(g))
            results = await asyncio.gather(*jobs, return_exceptions=True)
        failed = False
        for result in results:
            if isinstance(result, BaseException):
                failed = True
                logger.error("%s: robot call failed: %s", state, result)
                self.record.errors.append(f"{state}: {result}")
        outcome = spec.on_failure if failed else spec.done
        if outcome is not None and entry == self._entry and self.machine.state == state:
            self.enqueue(outcome)

    async def _show_tablet(self, url: str) -> None:
        await self.robot.show_tablet(url)
        self.record.tablet.append(url)

    def _view(self, **update: Any) -> None:
        if self.on_view is not None:
            self.on_view({k: v for k, v in update.items()})

    # ------------------------------------------------------------------ summary
    def summary(self) -> dict[str, Any]:
        """Reps done, the main issue and the progress since the first rep (:func:`controller.records.summarize`)."""
        return summarize(self.record.reps, self.coaching.reps)

    def summary_line(self) -> str:
        return summary_line(self.record.summary or self.summary())
