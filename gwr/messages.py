"""Message types of the wire contract (docs/wire-contract.md), transport-agnostic.

Each type converts to and from a plain JSON-ready ``dict``. ``from_dict`` validates what arrives
from the network and raises ``MessageError`` with one line naming the field and what is wrong;
unknown fields are ignored so newer senders stay compatible.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

from gwr.body25 import N_JOINTS

MAX_DIMENSION = 100_000  # pixels; larger frames are refused as bogus


class MessageError(ValueError):
    """A received message that does not follow the wire contract."""


def _number(data: dict[str, Any], name: str, *, integer: bool = False, default: Any = None) -> Any:
    if name not in data:
        if default is not None:
            return default
        raise MessageError(f"{name}: missing")
    value = data[name]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MessageError(f"{name}: expected a number, got {type(value).__name__}")
    if not finite_number(value):
        raise MessageError(f"{name}: must be a finite number, got {short_repr(value)}")
    if integer and (not isinstance(value, int) and not float(value).is_integer()):
        raise MessageError(f"{name}: expected an integer, got {value!r}")
    return int(value) if integer else float(value)


def finite_number(value: int | float) -> bool:
    """Finite and representable as a float (a JSON integer may be too big for one)."""
    return -1e308 < value < 1e308


def short_repr(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


@dataclass
class Pose:
    """``coach/<robot>/pose``: one frame of BODY_25 keypoints in pixels; ``c == 0`` means missing."""

    seq: int
    stamp: float
    width: int
    height: int
    keypoints: list[list[float]]  # 25 × [x, y, c]

    @classmethod
    def from_dict(cls, data: Any) -> "Pose":
        if not isinstance(data, dict):
            raise MessageError(f"pose: expected an object, got {type(data).__name__}")
        seq = _number(data, "seq", integer=True)
        stamp = _number(data, "stamp")
        width = _number(data, "width", integer=True)
        height = _number(data, "height", integer=True)
        for name, value in (("width", width), ("height", height)):
            if not 0 < value <= MAX_DIMENSION:
                raise MessageError(f"{name}: must lie in 1..{MAX_DIMENSION}, got {value}")
        kps = data.get("keypoints")
        if not isinstance(kps, list) or len(kps) != N_JOINTS:
            got = len(kps) if isinstance(kps, list) else type(kps).__name__
            raise MessageError(f"keypoints: expected {N_JOINTS} [x, y, c] triples, got {got}")
        out = []
        for i, kp in enumerate(kps):
            if not isinstance(kp, list) or len(kp) != 3:
                raise MessageError(f"keypoints[{i}]: expected [x, y, c]")
            triple = []
            for v in kp:
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not finite_number(v):
                    raise MessageError(f"keypoints[{i}]: expected finite numbers, got {short_repr(v)}")
                if abs(v) > 10 * MAX_DIMENSION:
                    raise MessageError(f"keypoints[{i}]: value {v!r} out of range")
                triple.append(float(v))
            if not 0.0 <= triple[2] <= 1.0:
                raise MessageError(f"keypoints[{i}]: confidence must lie in [0, 1], got {triple[2]!r}")
            out.append(triple)
        return cls(seq=seq, stamp=stamp, width=width, height=height, keypoints=out)

    @classmethod
    def of(cls, seq: int, stamp: float, keypoints: Any, width: int, height: int) -> "Pose":
        """The pose a camera or a replay publishes: ``keypoints`` (25, 3) rounded to a thousandth of a pixel."""
        return cls(seq=int(seq), stamp=float(stamp), width=int(width), height=int(height),
                   keypoints=[[round(float(v), 3) for v in kp] for kp in keypoints])

    def to_dict(self) -> dict[str, Any]:
        return {"seq": self.seq, "stamp": self.stamp, "width": self.width, "height": self.height,
                "keypoints": self.keypoints}


@dataclass
class Feedback:
    """``coach/<robot>/feedback``: the per-joint verdict on one pose while an exercise is active."""

    seq: int
    frame: int
    joint_error_px: list[float | None]
    joint_red: list[bool]
    flagged: list[str]
    d_pose_px: float
    rep: int
    phase: float
    tempo: float

    def to_dict(self) -> dict[str, Any]:
        return feedback_dict(self.seq, self.frame, self.joint_error_px, self.joint_red, self.flagged,
                             self.d_pose_px, self.rep, self.phase, self.tempo)

    @classmethod
    def from_dict(cls, data: Any) -> "Feedback":
        if not isinstance(data, dict):
            raise MessageError(f"feedback: expected an object, got {type(data).__name__}")
        errors = data.get("joint_error_px")
        red = data.get("joint_red")
        if not isinstance(errors, list) or len(errors) != N_JOINTS:
            raise MessageError(f"joint_error_px: expected {N_JOINTS} numbers or nulls")
        if not isinstance(red, list) or len(red) != N_JOINTS or not all(isinstance(r, bool) for r in red):
            raise MessageError(f"joint_red: expected {N_JOINTS} booleans")
        flagged = data.get("flagged", [])
        if not isinstance(flagged, list) or not all(isinstance(f, str) for f in flagged):
            raise MessageError("flagged: expected a list of joint names")
        return cls(
            seq=_number(data, "seq", integer=True), frame=_number(data, "frame", integer=True),
            joint_error_px=[None if e is None else float(e) for e in errors], joint_red=list(red),
            flagged=list(flagged), d_pose_px=_number(data, "d_pose_px"),
            rep=_number(data, "rep", integer=True), phase=_number(data, "phase"),
            tempo=_number(data, "tempo"),
        )


def feedback_dict(seq: int, frame: int, joint_error_px: list[float | None], joint_red: list[bool],
                  flagged: list[str], d_pose_px: float, rep: int, phase: float, tempo: float) -> dict[str, Any]:
    """:meth:`Feedback.to_dict` of these fields without the object: the service publishes one a pose
    (thousands a second for a fleet), where the dataclass cost three times the dict alone."""
    return {"seq": seq, "frame": frame, "joint_error_px": joint_error_px, "joint_red": joint_red,
            "flagged": flagged, "d_pose_px": d_pose_px, "rep": rep, "phase": phase, "tempo": tempo}


@dataclass
class Event:
    """``coach/<robot>/events``: ``{"event": name, ...fields}``."""

    event: str
    fields: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"event": self.event, **self.fields}

    @classmethod
    def from_dict(cls, data: Any) -> "Event":
        if not isinstance(data, dict) or not isinstance(data.get("event"), str):
            raise MessageError("event: expected an object with a string 'event'")
        rest = {k: v for k, v in data.items() if k != "event"}
        return cls(event=data["event"], fields=rest)


def _real(value: Any) -> float | None:
    """A finite JSON number as a float (not a bool), else None."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not finite_number(value):
        return None
    return float(value)


def _object(value: Any) -> dict[str, Any]:
    return value if isinstance(value, dict) else {}


@dataclass(frozen=True)
class Positioning:
    """``positioning`` (idle mode, ~2.5 Hz, :mod:`gwr.positioning`): whether the person is framed
    well and, if not, how to move (``moves``: "left", "back", "turn right", ...)."""

    ok: bool
    moves: tuple[str, ...] = ()
    missing: tuple[Any, ...] = ()  # joints cut off or not seen
    offset: float | None = None  # the body's centre from the image's, a fraction of the width
    NAME: ClassVar[str] = "positioning"

    @classmethod
    def from_fields(cls, fields: dict[str, Any]) -> "Positioning":
        moves = fields.get("move")
        missing = _object(fields.get("joints")).get("missing")
        return cls(ok=bool(fields.get("ok")),
                   moves=tuple(m for m in moves if isinstance(m, str)) if isinstance(moves, list) else (),
                   missing=tuple(missing) if isinstance(missing, list) else (),
                   offset=_real(_object(fields.get("centre")).get("offset")))


@dataclass(frozen=True)
class JointVerdict:
    """One joint over a finished repetition: the fraction of its frames it was red, its mean error (px)."""

    red_fraction: float = 0.0
    mean_error_px: float | None = None


def _text(value: Any) -> str | None:
    return value if isinstance(value, str) else None


def _count(value: Any) -> int | None:
    return value if isinstance(value, int) and not isinstance(value, bool) else None


@dataclass(frozen=True)
class RepDone:
    """``rep_done`` (exercise mode): a repetition finished, with its verdict (:mod:`gwr.verdict`)."""

    rep: int | None = None
    tempo: float = 0.0  # the expert's duration over this rep's
    dominant_issue: str | None = None  # a body-part group or "tempo"
    duration_s: float | None = None
    joints: dict[str, JointVerdict] = field(default_factory=dict)
    user: str | None = None
    exercise: str | None = None
    frames: int | None = None
    too_fast: bool = False
    flagged: tuple[str, ...] = ()
    group_red_share: dict[str, float] = field(default_factory=dict)
    depth: float = 1.0  # below 1: turned back short of the bottom, the share of the excursion reached
    NAME: ClassVar[str] = "rep_done"

    @classmethod
    def from_fields(cls, fields: dict[str, Any]) -> RepDone:
        joints = {name: JointVerdict(_real(j.get("red_fraction")) or 0.0, _real(j.get("mean_error_px")))
                  for name, j in _object(fields.get("joints")).items() if isinstance(j, dict)}
        flagged = fields.get("flagged")
        shares = {g: v for g, v in _object(fields.get("group_red_share")).items() if _real(v) is not None}
        return cls(rep=_count(fields.get("rep")), tempo=_real(fields.get("tempo")) or 0.0,
                   dominant_issue=_text(fields.get("dominant_issue")), duration_s=_real(fields.get("duration_s")),
                   joints=joints, user=_text(fields.get("user")), exercise=_text(fields.get("exercise")),
                   frames=_count(fields.get("frames")), too_fast=fields.get("too_fast") is True,
                   flagged=tuple(f for f in flagged if isinstance(f, str)) if isinstance(flagged, list) else (),
                   group_red_share=shares, depth=_real(fields.get("depth")) or 1.0)

    def to_dict(self) -> dict[str, Any]:
        return {"event": self.NAME, "rep": self.rep, "user": self.user, "exercise": self.exercise,
                "frames": self.frames, "duration_s": self.duration_s, "tempo": self.tempo, "too_fast": self.too_fast,
                "joints": {name: {"mean_error_px": j.mean_error_px, "red_fraction": j.red_fraction}
                           for name, j in self.joints.items()},
                "flagged": list(self.flagged), "group_red_share": dict(self.group_red_share),
                "dominant_issue": self.dominant_issue, "depth": self.depth}


@dataclass(frozen=True)
class EnrollmentDone:
    """``enrollment_done`` (enroll mode): the baseline was learnt; ``profile_saved``: it reached disk."""

    triggered: Any = None  # whether Algorithm 2's trigger would have asked for it
    first_frame_d_pose_px: Any = None
    profile_saved: bool = False
    user: str | None = None
    exercise: str | None = None
    NAME: ClassVar[str] = "enrollment_done"

    @classmethod
    def from_fields(cls, fields: dict[str, Any]) -> EnrollmentDone:
        return cls(fields.get("triggered"), fields.get("first_frame_d_pose_px"), bool(fields.get("profile_saved")),
                   _text(fields.get("user")), _text(fields.get("exercise")))

    def to_dict(self) -> dict[str, Any]:
        return {"event": self.NAME, "user": self.user, "exercise": self.exercise, "triggered": self.triggered,
                "first_frame_d_pose_px": self.first_frame_d_pose_px, "profile_saved": self.profile_saved}


@dataclass(frozen=True)
class Selected:
    """``selected``: whose subnodes are followed, and whether the body no longer fits them
    (``learning_needed``, Algorithm 2's trigger as the service applies it)."""

    learning_needed: bool = False
    first_frame_d_pose_px: Any = None
    learning_rule: str | None = None
    user: str | None = None  # the requester, None: anonymous
    followed: str | None = None  # whose subnodes, None: the parent trajectory
    exercise: str | None = None
    mode: str | None = None
    seq: int | None = None  # of the pose the selection was made on
    max_joint_px: float | None = None
    scale: float | None = None  # the person's standing height over the trajectory's
    NAME: ClassVar[str] = "selected"

    @classmethod
    def from_fields(cls, fields: dict[str, Any]) -> Selected:
        return cls(fields.get("learning_needed") is True, fields.get("first_frame_d_pose_px"),
                   _text(fields.get("learning_rule")), _text(fields.get("user")), _text(fields.get("followed")),
                   _text(fields.get("exercise")), _text(fields.get("mode")), _count(fields.get("seq")),
                   _real(fields.get("max_joint_px")), _real(fields.get("scale")))

    def to_dict(self) -> dict[str, Any]:
        return {"event": self.NAME, "user": self.user, "followed": self.followed, "exercise": self.exercise,
                "mode": self.mode, "seq": self.seq, "first_frame_d_pose_px": self.first_frame_d_pose_px,
                "max_joint_px": self.max_joint_px, "learning_needed": self.learning_needed,
                "learning_rule": self.learning_rule, "scale": self.scale}


@dataclass(frozen=True)
class PersonLost:
    """``person_lost`` (every mode): no usable pose for ``seconds``."""

    seconds: float | None = None
    mode: str | None = None
    NAME: ClassVar[str] = "person_lost"

    @classmethod
    def from_fields(cls, fields: dict[str, Any]) -> PersonLost:
        return cls(_real(fields.get("seconds")), _text(fields.get("mode")))

    def to_dict(self) -> dict[str, Any]:
        return {"event": self.NAME, "seconds": self.seconds, "mode": self.mode}


@dataclass(frozen=True)
class StateEntered:
    """``state`` (published by the controller): the coaching machine entered ``state``."""

    state: str
    user: str = ""
    count: int = 0
    stamp: float = 0.0  # wall clock, seconds since the epoch
    NAME: ClassVar[str] = "state"

    @classmethod
    def from_fields(cls, fields: dict[str, Any]) -> "StateEntered":
        state = fields.get("state")
        return cls(state if isinstance(state, str) else "")

    def to_dict(self) -> dict[str, Any]:
        return {"event": self.NAME, "state": self.state, "user": self.user, "count": self.count, "stamp": self.stamp}


ServiceEvent = Positioning | RepDone | EnrollmentDone | Selected | PersonLost | StateEntered
EVENT_TYPES: dict[str, type] = {t.NAME: t for t in (RepDone, EnrollmentDone, Positioning, PersonLost, Selected,
                                                   StateEntered)}
EVENTS = tuple(EVENT_TYPES)


def decode_event(payload: Any) -> ServiceEvent | Event:
    """The typed event of an ``events`` payload (an :class:`Event` for a name this contract does not
    type, e.g. ``summary``); ``MessageError`` when it is no event at all."""
    event = Event.from_dict(payload)
    kind = EVENT_TYPES.get(event.event)
    return event if kind is None else kind.from_fields(event.fields)


COMMANDS = ("start", "stop", "enroll")


@dataclass
class ControlRequest:
    """``coach/<robot>/control`` request: ``{"cmd", "user", "exercise"}``."""

    cmd: str
    user: str = ""
    exercise: str = "squat"

    @classmethod
    def from_dict(cls, data: Any) -> "ControlRequest":
        if not isinstance(data, dict):
            raise MessageError(f"control: expected an object, got {type(data).__name__}")
        cmd = data.get("cmd")
        if cmd not in COMMANDS:
            raise MessageError(f"cmd: expected one of {', '.join(COMMANDS)}, got {cmd!r}")
        user = data.get("user", "")
        exercise = data.get("exercise", "squat")
        if not isinstance(user, str) or not isinstance(exercise, str):
            raise MessageError("user and exercise must be strings")
        return cls(cmd=cmd, user=user, exercise=exercise)

    def to_dict(self) -> dict[str, Any]:
        return {"cmd": self.cmd, "user": self.user, "exercise": self.exercise}


@dataclass
class ControlReply:
    ok: bool
    error: str | None = None
    fields: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"ok": self.ok, **self.fields}
        if self.error is not None:
            out["error"] = self.error
        return out

    @classmethod
    def from_dict(cls, data: Any) -> "ControlReply":
        if not isinstance(data, dict) or not isinstance(data.get("ok"), bool):
            raise MessageError("reply: expected an object with a boolean 'ok'")
        rest = {k: v for k, v in data.items() if k not in ("ok", "error")}
        return cls(ok=data["ok"], error=data.get("error"), fields=rest)


# Key expressions of the wire contract, built in one place: ``<prefix>/<robot>/<kind>``.
KINDS = ("pose", "feedback", "events", "control", "service")
DEFAULT_PREFIX = "coach"


def key(robot: str, kind: str, prefix: str = DEFAULT_PREFIX) -> str:
    """``key("r1", "pose") == "coach/r1/pose"``; ``"*"`` for robot or kind gives a wildcard expression."""
    if kind not in KINDS and kind != "*":
        raise ValueError(f"unknown key kind {kind!r} (kinds: {', '.join(KINDS)})")
    return f"{prefix}/{robot}/{kind}"


def robot_of(key_expr: str, prefix: str = DEFAULT_PREFIX) -> str:
    """The robot id in ``<prefix>/<robot>/<kind>``."""
    parts = key_expr.split("/")
    n = len(prefix.split("/"))
    if len(parts) != n + 2:
        raise ValueError(f"key {key_expr!r} is not {prefix}/<robot>/<kind>")
    return parts[n]
