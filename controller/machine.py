"""The coaching state machine: a pytransitions ``HierarchicalAsyncMachine`` built from a behaviour.

The behaviour file (:mod:`behaviours.loader`) is the definition; this module only turns it
into a machine bound to a *model*, the session object that acts through the robot adapter.

Contract with the model (the session):

* **State names** are full paths joined by ``_`` (pytransitions' separator):
  ``"idle"``, ``"session_exercise_rep"``, ``"paused"``. ``model.state`` holds the active leaf.
* **Triggers** are fired with ``await CoachMachine.fire("rep_done")`` (never the convenience
  methods pytransitions binds: a session method called ``start`` would shadow them). Events are
  queued: a trigger fired from inside a callback runs after the current transition. A trigger
  the active state does not answer is ignored (logged at debug level); a trigger not declared in
  the behaviour raises ``ValueError``. Fire without arguments: callbacks and conditions receive none.
* **Conditions** named in the YAML (``all_reps_done``, ``issue_found``, ...) are looked up on the
  model, as methods (sync or ``async``) or properties; building the machine fails if one is missing.
* **Entry hooks**: entering a state (parents before children) calls ``model.on_state(name, spec)``
  with the :class:`~behaviours.schema.StateSpec` (its ``say`` phrase key and ``gesture``), then
  ``model.on_enter_<name>()`` if the model defines it; building the machine fails if the model has
  an ``on_enter_<name>`` for a state the behaviour does not have. Either may be a coroutine; they should start
  speech/gestures and return, with completion coming back as a trigger (``praise_done``).
  The initial state (``idle``) is entered at construction without hooks.
* **Timeouts** are the ``AsyncTimeout`` state feature: ``seconds`` after entering a state that is
  still active, the state's timeout trigger is fired (queued like any other event).
* **History**: a ``history: true`` state (``paused``, ``session_waiting``) records the leaf it was
  entered from; its ``to: history`` transition returns there. This is built as one guarded
  transition per possible leaf, so it shows in the diagram and needs no ``auto_transitions``.
"""
from __future__ import annotations

import asyncio
import inspect
import logging
from typing import Any

from transitions.extensions.asyncio import AsyncTimeout, HierarchicalAsyncMachine
from transitions.extensions.factory import HierarchicalAsyncGraphMachine
from transitions.extensions.states import add_state_features

from behaviours.schema import HISTORY, Behaviour, StateSpec

logger = logging.getLogger(__name__)


@add_state_features(AsyncTimeout)
class _TimedMachine(HierarchicalAsyncMachine):
    """Nested async states with timeouts."""


@add_state_features(AsyncTimeout)
class _TimedGraphMachine(HierarchicalAsyncGraphMachine):
    """The same, able to draw itself (mermaid backend)."""


class _ResumesTo:
    """Guard of one history transition: true when the history state was entered from ``leaf``."""

    def __init__(self, machine: CoachMachine, state: str, leaf: str) -> None:
        self._machine, self._state, self._leaf = machine, state, leaf
        self.__name__ = f"came_from_{leaf}"  # how pytransitions' diagrams label the guard

    def __call__(self, *args: Any, **kwargs: Any) -> bool:
        return self._machine.history(self._state) == self._leaf


class CoachMachine:
    """The hierarchical state machine of one coaching session, built from a :class:`Behaviour`.

    Parameters
    ----------
    model : object
        The session: receives ``state``, implements the behaviour's conditions and entry hooks.
    behaviour : Behaviour
        A validated behaviour (:func:`behaviours.loader.load_behaviour`).
    graph : bool, default=False
        Build the diagram-capable variant (mermaid backend); used by :func:`mermaid_diagram`.
    """

    def __init__(self, model: Any, behaviour: Behaviour, *, graph: bool = False) -> None:
        self.model = model
        self.behaviour = behaviour
        self._history: dict[str, str] = {}
        if not graph:
            _check_conditions(model, behaviour)
            _check_entry_hooks(model, behaviour)
        cls = _TimedGraphMachine if graph else _TimedMachine
        extra: dict[str, Any] = {"graph_engine": "mermaid", "show_conditions": True,
                                 "title": behaviour.name} if graph else {}
        self.machine = cls(model=model, states=self._state_tree(None), initial=behaviour.initial,
                           auto_transitions=False, queued=True, ignore_invalid_triggers=True,
                           name=f"{behaviour.name}: ", **extra)
        for spec in behaviour.states.values():
            for tr in spec.transitions:
                if tr.dest == HISTORY:
                    self._add_resume(tr.trigger, spec.name)
                else:
                    before = [self._recorder(tr.dest)] if behaviour.states[tr.dest].history else []
                    self.machine.add_transition(tr.trigger, tr.source, tr.dest, conditions=list(tr.conditions),
                                                unless=list(tr.unless), before=before)

    # --- building -------------------------------------------------------------------------

    def _state_tree(self, parent: str | None) -> list[dict[str, Any]]:
        tree = []
        for spec in self.behaviour.states.values():
            if spec.parent != parent:
                continue
            node: dict[str, Any] = {"name": spec.local_name, "on_enter": [self._entry_hook(spec)]}
            if spec.children:
                node["children"] = self._state_tree(spec.name)
                node["initial"] = self.behaviour.states[spec.initial].local_name
            if spec.timeout is not None:
                node["timeout"] = spec.timeout.seconds
                node["on_timeout"] = [self._timeout_hook(spec.name, spec.timeout.trigger)]
            tree.append(node)
        return tree

    def _entry_hook(self, spec: StateSpec) -> Any:
        async def entered(*args: Any, **kwargs: Any) -> None:
            logger.debug("enter %s", spec.name)
            hook = getattr(self.model, "on_state", None)
            if hook is not None:
                result = hook(spec.name, spec)
                if inspect.isawaitable(result):
                    await result
        entered.__name__ = "on_state"
        return entered

    def _timeout_hook(self, state: str, trigger: str) -> Any:
        async def expired(*args: Any, **kwargs: Any) -> None:
            logger.info("state %s timed out: firing %s", state, trigger)
            await self.fire(trigger)
        expired.__name__ = f"fire_{trigger}"
        return expired

    def _recorder(self, history_state: str) -> Any:
        def remember(*args: Any, **kwargs: Any) -> None:
            current = self.model.state
            if current != history_state and not current.startswith(history_state + "_"):
                self._history[history_state] = current
        remember.__name__ = "remember_state"
        return remember

    def _add_resume(self, trigger: str, state: str) -> None:
        for leaf in self.behaviour.history_sources(state):
            self.machine.add_transition(trigger, state, leaf, conditions=[_ResumesTo(self, state, leaf)],
                                        after=[lambda *a, **k: self._history.pop(state, None)])

    # --- the API the session uses -------------------------------------------------------------

    @property
    def state(self) -> str:
        """The active leaf state's full name."""
        return self.model.state

    async def fire(self, trigger: str) -> None:
        """Fire ``trigger`` (queued); ignored when the active state does not answer it."""
        if trigger not in self.behaviour.triggers:
            raise ValueError(f"unknown trigger '{trigger}' (triggers: {', '.join(self.behaviour.triggers)})")
        if trigger not in self.answers():
            logger.debug("%s ignores %s", self.state, trigger)
        await self.model.trigger(trigger)

    def answers(self, state: str | None = None) -> tuple[str, ...]:
        """Triggers the state (default: the active one) answers, its own first, then its parents'."""
        return self.behaviour.answers(self.state if state is None else state)

    def spec(self, state: str | None = None) -> StateSpec:
        """The declared interface of a state (default: the active one)."""
        return self.behaviour.states[self.state if state is None else state]

    def history(self, state: str) -> str | None:
        """The leaf a ``history: true`` state was entered from, while it is remembered."""
        return self._history.get(state)

    def timer(self, state: str | None = None) -> asyncio.Task[Any] | None:
        """The running timeout task of a state (default: the active one), if any."""
        return self.machine.get_state(self.state if state is None else state).runner.get(id(self.model))

    async def close(self) -> None:
        """Cancel every pending timeout so no trigger fires after the session ends."""
        tasks = [t for name in self.behaviour.states if (t := self.timer(name)) is not None and not t.done()]
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)


class _DiagramModel:
    """Stands in for a session when only the drawing is wanted (conditions are never evaluated)."""


def mermaid_diagram(behaviour: Behaviour) -> str:
    """Mermaid ``stateDiagram-v2`` text of the behaviour, from pytransitions' mermaid backend."""
    machine = CoachMachine(_DiagramModel(), behaviour, graph=True)
    source = machine.model.get_graph().source
    lines = source.splitlines()
    if lines and lines[0] == "---":  # drop mermaid's front matter (title) so the text starts with the diagram
        end = lines.index("---", 1)
        lines = lines[end + 1:] + [f"%% {behaviour.name}"]
    return "\n".join(lines) + "\n"


def _check_conditions(model: Any, behaviour: Behaviour) -> None:
    used = {c for spec in behaviour.states.values() for tr in spec.transitions for c in tr.conditions + tr.unless}
    missing = sorted(c for c in used if not hasattr(type(model), c) and c not in vars(model))
    if missing:
        raise ValueError(f"{type(model).__name__} does not implement condition(s) {', '.join(missing)} "
                         f"used in {behaviour.path}")


ENTRY_HOOK = "on_enter_"


def _check_entry_hooks(model: Any, behaviour: Behaviour) -> None:
    """Every ``on_enter_<state>`` of the model names a state of the behaviour (a renamed state would
    otherwise leave its hook silently unused)."""
    stray = sorted(name for name in dir(type(model))
                   if name.startswith(ENTRY_HOOK) and name[len(ENTRY_HOOK):] not in behaviour.states)
    if stray:
        raise ValueError(f"{type(model).__name__} has entry hook(s) {', '.join(stray)} for no state of "
                         f"{behaviour.path} (states: {', '.join(behaviour.states)})")
