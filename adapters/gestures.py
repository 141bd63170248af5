"""Pepper's arm gestures: the joints a gesture may move, their limits, and the one check of a gesture.

A gesture is arm-only keyframes for ``ALMotion.angleInterpolation(names, angles, times, True)``
(absolute angles in radians, times in seconds from the start, one list per joint), or a named
upper-body animation for ``ALAnimationPlayer``. The head carries the camera and the base carries the
person's view of the robot, so a gesture never moves them.

:func:`track_problems` is the rule set for one joint's keyframes, used by both the robot adapter
(:func:`validate_gesture`, which refuses a gesture before any motion) and the behaviour loader
(which reports every problem of a behaviour file with its line).
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple


class JointLimit(NamedTuple):
    """A joint's range in radians (the hands: ALMotion's 0 closed .. 1 open) and its top speed."""

    low: float
    high: float
    speed: float  # rad/s (hands: units/s)


ARM_JOINT_LIMITS: Mapping[str, JointLimit] = {
    # Pepper (pepper_description URDF, NAOqi 2.x)
    "LShoulderPitch": JointLimit(-2.0857, 2.0857, 7.33998),
    "LShoulderRoll": JointLimit(0.0087, 1.5621, 9.22756),
    "LElbowYaw": JointLimit(-2.0857, 2.0857, 7.33998),
    "LElbowRoll": JointLimit(-1.5621, -0.0087, 9.22756),
    "LWristYaw": JointLimit(-1.8239, 1.8239, 17.3835),
    "LHand": JointLimit(0.0, 1.0, 12.56),
    "RShoulderPitch": JointLimit(-2.0857, 2.0857, 7.33998),
    "RShoulderRoll": JointLimit(-1.5621, -0.0087, 9.22756),
    "RElbowYaw": JointLimit(-2.0857, 2.0857, 7.33998),
    "RElbowRoll": JointLimit(0.0087, 1.5621, 9.22756),
    "RWristYaw": JointLimit(-1.8239, 1.8239, 17.3835),
    "RHand": JointLimit(0.0, 1.0, 12.56),
}
"""The only joints a gesture may move, with Pepper's limits."""

ARM_JOINTS = tuple(ARM_JOINT_LIMITS)

NON_ARM_JOINTS = frozenset({"HeadYaw", "HeadPitch", "HipRoll", "HipPitch", "KneePitch",
                            "WheelFL", "WheelFR", "WheelB"})
"""Pepper's other joints, named so a gesture using one gets a precise message."""

GESTURE_ANIMATION_PREFIX = "animations/Stand/Gestures/"
"""Named ALAnimationPlayer animations allowed as gestures (upper-body gestures)."""


class GestureError(ValueError):
    """A gesture spec is malformed or moves something other than the arms."""


@dataclass(frozen=True)
class Gesture:
    """A validated arm gesture: keyframes for ``ALMotion.angleInterpolation``, or a named animation.

    ``name`` and ``description`` are what a behaviour file calls and says of it.
    """

    names: tuple[str, ...] = ()
    angles: tuple[tuple[float, ...], ...] = ()
    times: tuple[tuple[float, ...], ...] = ()
    animation: str | None = None
    name: str = ""
    description: str = ""

    @property
    def duration(self) -> float:
        """Seconds until the last keyframe of the slowest joint (0 for a named animation, whose length NAOqi knows)."""
        return max((t[-1] for t in self.times if t), default=0.0)

    def interpolation_args(self) -> tuple[list[str], list[list[float]], list[list[float]]]:
        """``(names, angleLists, timeLists)`` as plain lists for ``angleInterpolation``."""
        return list(self.names), [list(a) for a in self.angles], [list(t) for t in self.times]


def joint_problem(joint: Any) -> str | None:
    """Why ``joint`` may not be moved by a gesture, or None for an arm joint."""
    if joint in ARM_JOINT_LIMITS:
        return None
    why = ("moves a non-arm joint; gestures are arm-only because the camera is in the head"
           if joint in NON_ARM_JOINTS else "is not a Pepper arm joint")
    return f"{why} (arm joints: {', '.join(ARM_JOINTS)})"


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def track_problems(joint: str, angles: Sequence[Any], times: Sequence[Any]) -> list[str]:
    """Every problem of one arm joint's keyframes (empty: good), each said of the joint:
    finite numbers, as many angles as times, times positive and strictly increasing, angles within
    Pepper's range, no faster than the joint can move between two keyframes."""
    bad = [v for v in list(angles) + list(times) if not _finite(v)]
    if not angles or not times or bad:
        got = f", got {bad[0]!r}" if bad else ""
        return [f"needs 'angles' (radians) and 'times' (seconds): non-empty lists of finite numbers{got}"]
    if len(angles) != len(times):
        return [f"has {len(angles)} angles but {len(times)} times"]
    low, high, speed = ARM_JOINT_LIMITS[joint]
    problems = [f"angle {angle} is outside Pepper's range [{low}, {high}] rad"
                for angle in angles if not low <= angle <= high]
    previous = 0.0
    for index, t in enumerate(times):
        if not t > previous:
            problems.append(f"times must be positive and strictly increasing, got {t} after {previous}")
            break
        if index and abs(angles[index] - angles[index - 1]) / (t - previous) > speed:
            problems.append(f"moves faster than Pepper's {speed} rad/s between t={previous} and t={t}")
        previous = t
    return problems


def _per_joint(value: Any, names: Sequence[str], what: str) -> list[list[Any]]:
    if len(names) == 1 and isinstance(value, Sequence) and value and not isinstance(value[0], Sequence):
        value = [value]  # one joint: its list alone
    if not isinstance(value, Sequence) or isinstance(value, str) or len(value) != len(names):
        raise GestureError(f"gesture: {what} must hold one list per joint ({len(names)})")
    out = []
    for item in value:
        if _finite(item):
            item = [item]
        if not isinstance(item, Sequence) or isinstance(item, str):
            raise GestureError(f"gesture: {what} must hold one list of numbers per joint")
        out.append(list(item))
    return out


def validate_gesture(spec: Mapping[str, Any] | Gesture) -> Gesture:
    """Check a gesture and return it normalised; raise :class:`GestureError` naming the first problem.

    ``spec`` is a :class:`Gesture`, ``{"names": [arm joints], "angles": [[rad, ...], ...],
    "times": [[s, ...], ...]}`` or ``{"animation": "animations/Stand/Gestures/..."}``. Non-arm
    joints are refused, so a gesture can never move the head (and with it the camera) or the base.
    """
    if isinstance(spec, Gesture):
        label = {"name": spec.name, "description": spec.description}
        spec = ({"animation": spec.animation} if spec.animation is not None
                else {"names": spec.names, "angles": spec.angles, "times": spec.times})
    else:
        label = {}
    if not isinstance(spec, Mapping):
        raise GestureError(f"gesture: expected a mapping, got {type(spec).__name__}")
    if "animation" in spec:
        extra = set(spec) - {"animation"}
        name = spec["animation"]
        if extra:
            raise GestureError(f"gesture: 'animation' cannot be combined with {sorted(extra)}")
        if not isinstance(name, str) or not name.startswith(GESTURE_ANIMATION_PREFIX):
            raise GestureError(f"gesture: animation {name!r} must start with {GESTURE_ANIMATION_PREFIX!r}")
        return Gesture(animation=name, **label)
    missing = [k for k in ("names", "angles", "times") if k not in spec]
    if missing:
        raise GestureError(f"gesture: missing field(s) {missing}")
    names = [spec["names"]] if isinstance(spec["names"], str) else spec["names"]
    if not isinstance(names, Sequence) or not names or not all(isinstance(n, str) for n in names):
        raise GestureError("gesture: names must be a non-empty list of joint names")
    not_arm = [n for n in names if joint_problem(n) is not None]
    if not_arm:
        raise GestureError(f"gesture: {not_arm} are not arm joints (allowed: {', '.join(ARM_JOINTS)})")
    if len(set(names)) != len(names):
        raise GestureError(f"gesture: names repeat a joint: {list(names)}")
    angles = _per_joint(spec["angles"], names, "angles")
    times = _per_joint(spec["times"], names, "times")
    for name, a, t in zip(names, angles, times):
        problems = track_problems(name, a, t)
        if problems:
            raise GestureError(f"gesture: {name} {problems[0]}")
    return Gesture(tuple(names), tuple(tuple(float(v) for v in a) for a in angles),
                   tuple(tuple(float(v) for v in t) for t in times), **label)
