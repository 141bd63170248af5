"""Scripted coaching sessions: who stands in front of Pepper and what they do, as YAML.

A script (``sim/scenarios/default.yaml`` is the demo's) names the user and their body, the reps and
the error each carries, when the person steps out of view, faults to inject, and how fast the
simulated world runs. ``load_scenario`` checks every field and raises ``ValueError`` with one line
naming the file, the field and what is wrong.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from behaviours.schema import COACHING_TYPES, coaching_problem
from gwr.messages import finite_number, short_repr
from gwr.service import check_robot_id
from gwr.subnode import check_user_id
from sim.avatars import AVATAR_IDS
from sim.motions import EXECUTIONS
from sim.user import SimulatedUser

logger = logging.getLogger(__name__)

DEFAULT_SCENARIO = Path(__file__).with_name("scenarios") / "default.yaml"
FAULT_KINDS = ("service_down", "naoqi_drop", "person_leaves")
SERVICE_MODES = ("inprocess", "process")
COACHING_FIELDS = tuple(k for k, kind in COACHING_TYPES.items() if kind in (int, float))
"""The coaching numbers a script may set (the behaviour's language and exercise stay the behaviour's)."""
_FIELDS = ("name", "robot", "user", "avatar", "new_user", "model_avatar", "fps", "time_scale", "timeout_s", "service",
           "coaching", "enter_shift_m", "baseline", "reps", "step_out", "faults", "jitter_px", "seed",
           "rest_frames", "rep_frames", "reaction_frames")


@dataclass(frozen=True)
class Fault:
    """Something going wrong on purpose, for ``seconds`` (simulated), once the coach has counted rep
    ``after_rep`` (or, with ``at_s``, at the first rep boundary after that many simulated seconds):

    - ``service_down``: the feedback service stops (a ``coach serve`` process is killed with
      SIGKILL), then a new one starts on the same data directory;
    - ``naoqi_drop``: the simulated Pepper stops (the NAOqi link drops), then a new one listens on
      the same port;
    - ``person_leaves``: the person steps out of the image, then comes back.
    """

    kind: str
    after_rep: int = 0
    seconds: float = 1.0
    at_s: float | None = None


@dataclass(frozen=True)
class Scenario:
    """One scripted session (see ``sim/scenarios/default.yaml`` for every field with comments)."""

    name: str = "scenario"
    robot: str = "pepper"
    user: str = "alex"
    avatar: str = "04"
    new_user: bool = True
    model_avatar: str = "01"
    fps: float = 30.0
    time_scale: float = 1.0
    timeout_s: float = 60.0
    service: str = "inprocess"
    coaching: dict[str, Any] = field(default_factory=dict)
    enter_shift_m: float = 0.6
    baseline: str = "correct"
    reps: tuple[str, ...] = ("correct",)
    step_out: dict[int, int] = field(default_factory=dict)
    faults: tuple[Fault, ...] = ()
    jitter_px: float = 0.0
    seed: int = 0
    rest_frames: int = 20
    rep_frames: int = 100
    reaction_frames: int = 15
    path: str = "<scenario>"

    def make_user(self) -> SimulatedUser:
        """The simulated person this script describes."""
        return SimulatedUser(self.avatar, self.reps, baseline=self.baseline, enter_shift_m=self.enter_shift_m,
                             step_out=self.step_out, rep_frames=self.rep_frames, rest_frames=self.rest_frames,
                             reaction_frames=self.reaction_frames, jitter_px=self.jitter_px, seed=self.seed)

    @property
    def scripted_issues(self) -> dict[int, str]:
        """Rep index (1-based) -> its scripted error, for the reps that carry one."""
        return {i: r for i, r in enumerate(self.reps, start=1) if r != "correct"}


def _items(c: "_Check", name: str) -> list[Any]:
    value = c.data.get(name, []) or []
    if not isinstance(value, list):
        c.fail(name, f"expected a list, got {type(value).__name__}")
    return value


class _Check:
    """Field checks that raise one line: ``FILE: FIELD: problem``."""

    def __init__(self, path: str, data: dict[str, Any]) -> None:
        self.path, self.data = path, data

    def fail(self, name: str, problem: str) -> None:
        raise ValueError(f"{self.path}: {name}: {problem}")

    def number(self, name: str, default: float, *, low: float = 0.0, integer: bool = False,
               strict: bool = False) -> Any:
        value = self.data.get(name, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(name, f"expected {'an integer' if integer else 'a number'}, got {short_repr(value)}")
        if not finite_number(value):  # NaN, inf, or an integer too big for a float
            self.fail(name, f"expected a finite number, got {short_repr(value)}")
        if integer and not float(value).is_integer():
            self.fail(name, f"expected an integer, got {value!r}")
        if value < low or (strict and value == low):
            self.fail(name, f"must be {'>' if strict else '>='} {low}, got {value!r}")
        return int(value) if integer else float(value)

    def choice(self, name: str, default: str, options: tuple[str, ...]) -> str:
        value = self.data.get(name, default)
        if value not in options:
            self.fail(name, f"expected one of {', '.join(options)}, got {value!r}")
        return str(value)

    def text(self, name: str, default: str) -> str:
        value = self.data.get(name, default)
        if not isinstance(value, str) or not value:
            self.fail(name, f"expected a non-empty string, got {value!r}")
        return value


def parse_scenario(data: Any, path: str = "<scenario>") -> Scenario:
    """Validate a script already parsed from YAML."""
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping of fields, got {type(data).__name__}")  # noqa: TRY004
    unknown = sorted(set(data) - set(_FIELDS), key=str)
    if unknown:
        raise ValueError(f"{path}: {unknown[0]}: unknown field (fields: {', '.join(_FIELDS)})")
    c = _Check(path, data)
    user = c.text("user", "alex")
    try:
        check_user_id(user)
    except ValueError as exc:
        c.fail("user", str(exc))
    new_user = data.get("new_user", True)
    if not isinstance(new_user, bool):
        c.fail("new_user", f"expected true or false, got {new_user!r}")
    reps = data.get("reps", ["correct"])
    if not isinstance(reps, list) or not reps:
        c.fail("reps", "expected a non-empty list of executions")
    for i, r in enumerate(reps):
        if r not in EXECUTIONS:
            c.fail(f"reps[{i}]", f"expected one of {', '.join(EXECUTIONS)}, got {r!r}")
    coaching = data.get("coaching", {}) or {}
    if not isinstance(coaching, dict):
        c.fail("coaching", "expected a mapping")
    checked = {}
    for k in coaching:
        if k not in COACHING_FIELDS:
            c.fail(f"coaching.{k}", f"unknown (fields: {', '.join(COACHING_FIELDS)})")
        checked[k], problem = coaching_problem(k, coaching[k])
        if problem is not None:
            c.fail(f"coaching.{k}", problem)
    step_out = {}
    for i, item in enumerate(_items(c, "step_out")):
        if not isinstance(item, dict):
            c.fail(f"step_out[{i}]", "expected {after_rep: N, frames: N}")
        sc = _Check(f"{path}: step_out[{i}]", item)
        step_out[sc.number("after_rep", -1, low=1, integer=True)] = sc.number("frames", -1, low=1, integer=True)
    faults = [_fault(path, i, item) for i, item in enumerate(_items(c, "faults"))]
    service = c.choice("service", "inprocess", SERVICE_MODES)
    if service == "process" and data.get("time_scale", 1.0) != 1:
        c.fail("time_scale", "must be 1 with service: process (coach serve keeps real time)")
    return Scenario(
        name=c.text("name", Path(path).stem), robot=_robot(c), user=user,
        avatar=c.choice("avatar", "04", AVATAR_IDS), new_user=new_user,
        model_avatar=c.choice("model_avatar", "01", AVATAR_IDS),
        fps=c.number("fps", 30.0, strict=True), time_scale=c.number("time_scale", 1.0, strict=True),
        timeout_s=c.number("timeout_s", 60.0, strict=True), service=service, coaching=checked,
        enter_shift_m=c.number("enter_shift_m", 0.6, low=-1.0), baseline=c.choice("baseline", "correct", EXECUTIONS),
        reps=tuple(reps), step_out=step_out, faults=tuple(faults), jitter_px=c.number("jitter_px", 0.0),
        seed=c.number("seed", 0, integer=True), rest_frames=c.number("rest_frames", 20, integer=True),
        rep_frames=c.number("rep_frames", 100, low=10, integer=True),
        reaction_frames=c.number("reaction_frames", 15, integer=True), path=path)


def _robot(c: _Check) -> str:
    robot = c.text("robot", "pepper")
    try:
        return check_robot_id(robot)
    except ValueError as exc:
        c.fail("robot", str(exc))
        raise


def _fault(path: str, i: int, item: Any) -> Fault:
    if not isinstance(item, dict):
        raise ValueError(f"{path}: faults[{i}]: expected {{kind: service_down, after_rep: N, seconds: S}}")
    unknown = sorted(set(item) - {"kind", "after_rep", "at_s", "seconds"}, key=str)
    fc = _Check(f"{path}: faults[{i}]", item)
    if unknown:
        fc.fail(str(unknown[0]), "unknown field (fields: kind, after_rep, at_s, seconds)")
    if ("after_rep" in item) == ("at_s" in item):
        fc.fail("after_rep", "give after_rep or at_s (one of them)")
    kind = fc.choice("kind", "", FAULT_KINDS)
    seconds = fc.number("seconds", -1, low=0, strict=True)
    if "at_s" in item:
        return Fault(kind, 0, seconds, fc.number("at_s", -1, low=0))
    return Fault(kind, fc.number("after_rep", -1, low=1, integer=True), seconds)


def load_scenario(path: str | Path | None = None) -> Scenario:
    """Read and validate a script (default: the embedded demo script)."""
    path = Path(path) if path is not None else DEFAULT_SCENARIO
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise OSError(f"{path}: cannot read scenario: {exc.strerror or exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f":{mark.line + 1}" if mark is not None else ""
        problem = str(getattr(exc, "problem", None) or exc).splitlines()[0] if str(exc) else "unreadable"
        raise ValueError(f"{path}{where}: not valid YAML: {problem}") from None
    except (RecursionError, ValueError) as exc:  # nesting thousands deep; integers of 4300+ digits
        raise ValueError(f"{path}: not a usable scenario: {type(exc).__name__}: "
                         f"{str(exc).splitlines()[0] if str(exc) else 'too deep'}") from None
    return parse_scenario(data, str(path))
