"""Hyper-parameters of the GWR variants: the paper's table as defaults (Table gwr-parameters)."""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

FRAME_WIDTH = 480
"""Width in pixels of the frame poses are measured in: the paper's 480x320 camera frame."""
FRAME_HEIGHT = 320
"""Its height in pixels; the feedback thresholds are in pixels of this frame."""
MIN_CONFIDENCE = 0.3
"""A joint the pose estimator reports below this confidence is not relied on: it is taken as missing
for scoring (``GWRParams.min_confidence``) and does not count towards a person in view
(:mod:`gwr.positioning`). OpenPose's flickering limbs and background parts come at 0.05-0.3."""


@dataclass(frozen=True)
class GWRParams:
    """One set of hyper-parameters shared by Gamma-, Episodic- and Subnode-GWR.

    Defaults are the paper's parameter table, with the resolutions of docs/design.md:
    ``epsilon_n`` is the table's ε_i (neighbours); ``max_nodes`` is μ_size; ``alpha0`` weights the
    pose term of Eq. (distance) and the remaining ``1 - alpha0`` is shared over the K contexts with
    weights ∝ e^{-k}; the two feedback thresholds are in pixels of the ``width`` × ``height`` frame.

    Feedback on real people (not in the paper's table): a rep whose tempo (the expert's duration
    over the rep's) exceeds ``too_fast_tempo`` is too fast; a joint is red above ``d_pose_px`` plus
    ``noise_k`` times its wobble measured on the person's standing frames (at most
    ``max_noise_px`` of wobble counts); a frame is compared with the trajectory within
    ``timing_tolerance_steps`` of its tracked phase; the person's body height may differ from the
    followed trajectory's by ``max_scale_change`` (a fraction) before the difference is left to
    the positioning check. A joint reported below ``min_confidence`` is taken as missing
    (:func:`gwr.poses.drop_unreliable`), as if the estimator had not found it.
    """

    alpha0: float = 0.5
    beta: float = 0.5
    n_contexts: int = 1
    epsilon_b: float = 0.2
    epsilon_n: float = 0.001
    kappa: float = 1.05
    tau_b: float = 0.3
    tau_n: float = 0.1
    a_t: float = 0.99
    h_t: float = 0.3
    max_age: int = 20
    max_nodes: int = 200
    n_epochs: int = 20
    d_pose_px: float = 5.0
    d_learning_px: float = 15.0
    width: int = FRAME_WIDTH
    height: int = FRAME_HEIGHT
    max_shift_px: float = 20.0
    max_roll_deg: float = 5.0
    too_fast_tempo: float = 1.5
    noise_k: float = 3.0
    max_noise_px: float = 3.0
    timing_tolerance_steps: float = 1.0
    max_scale_change: float = 0.3
    min_confidence: float = MIN_CONFIDENCE

    # name -> (low, high, low_open, high_open); checked at fit time.
    _RANGES = {
        "alpha0": (0.0, 1.0, True, False),
        "beta": (0.0, 1.0, False, False),
        "n_contexts": (1, 50, False, False),
        "epsilon_b": (0.0, 1.0, True, False),
        "epsilon_n": (0.0, 1.0, False, False),
        "kappa": (0.0, math.inf, True, True),
        "tau_b": (0.0, 1.0, True, False),
        "tau_n": (0.0, 1.0, False, False),
        "a_t": (0.0, 1.0, True, False),
        "h_t": (0.0, 1.0, True, False),
        "max_age": (1, math.inf, False, True),
        "max_nodes": (2, 100_000, False, False),
        "n_epochs": (1, 100_000, False, False),
        "d_pose_px": (0.0, math.inf, True, True),
        "d_learning_px": (0.0, math.inf, True, True),
        "width": (1, 100_000, False, False),
        "height": (1, 100_000, False, False),
        "max_shift_px": (0.0, math.inf, False, True),
        "max_roll_deg": (0.0, 45.0, False, False),
        "too_fast_tempo": (1.0, math.inf, True, True),
        "noise_k": (0.0, 100.0, False, False),
        "max_noise_px": (0.0, math.inf, False, True),
        "timing_tolerance_steps": (0.0, 10.0, False, False),
        "max_scale_change": (0.0, 1.0, False, True),
        "min_confidence": (0.0, 1.0, False, True),
    }

    def validate(self) -> "GWRParams":
        """Check every value against its declared range; raise ``ValueError`` naming it."""
        for name, (low, high, low_open, high_open) in self._RANGES.items():
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or math.isnan(value):
                raise ValueError(f"{name}={value!r} must be a number")
            too_low = value <= low if low_open else value < low
            too_high = value >= high if high_open else value > high
            if too_low or too_high:
                lo, hi = ("(" if low_open else "["), (")" if high_open else "]")
                raise ValueError(f"{name}={value!r} must lie in {lo}{low}, {high}{hi}")
        for tau in ("tau_b", "tau_n"):
            if getattr(self, tau) * self.kappa > 1.0:
                raise ValueError(f"{tau}·kappa={getattr(self, tau) * self.kappa:g} must be at most 1 "
                                 "(Eq. habituation would push h below 0)")
        return self

    @property
    def context_weights(self) -> tuple[float, ...]:
        """α_1..α_K of Eq. (distance): ``1 - alpha0`` shared with weights ∝ e^{-k}."""
        raw = [math.exp(-k) for k in range(1, self.n_contexts + 1)]
        total = sum(raw)
        return tuple((1.0 - self.alpha0) * r / total for r in raw)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "GWRParams":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown GWR parameter(s): {', '.join(unknown)}")
        return cls(**data)

    def with_(self, **changes: Any) -> "GWRParams":
        return replace(self, **changes)
