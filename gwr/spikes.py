"""Joints the pose estimator places far off for a frame, confidently, taken as missing.

OpenPose and MediaPipe now and then hang one joint of a person somewhere else for a frame: on a
background part, on the other hand, where a limb is hidden. Below ``min_confidence`` such joints
are dropped already (:func:`gwr.poses.drop_unreliable`); reported confidently they were used as
seen, and the damage is not the joint's own: the smoothing filter spreads the spike over the next
frames, the standing pose and the body height (a bounding box) take it up, and every joint of the
rep is compared a few per cent too large or small. With 20 % of a real person's frames carrying 2-3
joints displaced up to 40 px at confidence 0.35-0.6, `coach feedback` flagged 2-9 joints on their
own rep.

A spike shows against the joint's own motion: a joint moves on smoothly between frames (its next
position is where its last velocity takes it, within the estimator's wobble and the limb's
acceleration), a spike jumps off that path and back. :class:`SpikeGuard` follows one person frame
by frame and takes a joint as missing where it lands farther from that prediction than
:data:`SPIKE_SHARE` of the body's height, or :data:`SPIKE_WOBBLE` times the joint's own recent
misprediction (a jittery estimator widens its gate), plus what the limbs' acceleration allows in the
time since the joint was last taken (:data:`SPIKE_ACCEL`: at 3 poses/s it lets anything through).
When many joints jump at once the body moved (a camera shake, a frame rate dropping), not a
joint: then every one is taken. A joint refused :data:`MAX_HELD` frames in a row is taken
again (it did move there). The same causal rule serves the live service (one guard per robot) and a
whole recording (:func:`despike_sequence`).
"""
from __future__ import annotations

import numpy as np

SPIKE_SHARE = 0.06  # of the body's height: nearer its predicted place than this, a joint is taken
SPIKE_WOBBLE = 5.0  # times the joint's mean misprediction of late (a jittery estimator's gate)
SPIKE_ACCEL = 11.0  # body heights / s^2 the limbs may accelerate (real clips at 10 poses/s: 0.11 H)
HEIGHT_HALF_LIFE_S = 5.0  # the body's height is the largest span of late (a squat folds it)
BODY_MOVED = 1 / 3  # this share of the seen joints off their path at once: the body moved
MAX_HELD = 2  # a joint refused this many frames in a row is taken on the next
WOBBLE_RATE = 0.1  # weight of a frame in the running misprediction (the first ten: a mean)
SURE_SHARE = 0.5  # a step taken this near its prediction sets the joint's velocity; one nearer
# the gate (a small spike let through, perhaps) leaves it at rest, so the next frame is not refused


class SpikeGuard:
    """One person's poses with spiked joints taken as missing, frame by frame (module docstring).

    ``position``, ``velocity`` (25, 2) where each joint was last taken and how fast it moved then
    (px, px/s), ``stamp`` (25,) when (None: all at the last frame's); ``wobble`` (25,) its running
    mean misprediction in px, of ``samples`` steps; ``held`` (25,) frames refused in a row;
    ``height`` the body's (px, :func:`_height`). ``refused`` counts the joints taken as missing."""

    def __init__(self) -> None:
        self.position = np.zeros((25, 2))
        self.velocity = np.zeros((25, 2))
        self.stamp = np.full(25, np.nan)  # NaN: never taken
        self.wobble = np.zeros(25)
        self.samples = np.zeros(25)
        self.held = np.zeros(25)
        self.height = 0.0
        self.refused = 0
        self._steady, self._last = False, np.nan  # every joint taken in the last frame, at _last

    def update(self, keypoints: np.ndarray, stamp: float) -> np.ndarray:
        """``keypoints`` (25, 3) of the frame at ``stamp`` seconds with its spiked joints missing
        (``0, 0, 0``): the same array when none is, a copy when one is."""
        if self._steady and keypoints[:, 2].min() > 0:  # the usual pose: every joint seen, now and
            dt = stamp - self._last  # in the last frame, taken then: one time step for all
            if dt > 0:
                xy = keypoints[:, :2]
                step = xy - self.position
                err = step - self.velocity * dt
                miss = np.sqrt(np.einsum("ij,ij->i", err, err))
                gate = _gate(self.height, self.wobble, dt)
                if (miss <= gate).all():
                    velocity, wobble, samples = _advanced(step, dt, miss, gate, self.wobble, self.samples)
                    height = _height(xy[:, 1], self.height, dt)
                    self._on_path(xy.copy(), velocity, wobble, samples, float(height), stamp)
                    return keypoints
        return self._checked(keypoints, stamp)

    def _on_path(self, xy: np.ndarray, velocity: np.ndarray, wobble: np.ndarray, samples: np.ndarray,
                 height: float, stamp: float) -> None:
        """Every joint of a usual pose taken: the state :func:`_advanced` worked out (``xy`` (25, 2)
        a copy of the pose's, kept)."""
        self.position, self.velocity, self.wobble, self.samples, self.height = xy, velocity, wobble, samples, height
        self.stamp, self._last = None, stamp  # every joint's: _last

    def _checked(self, keypoints: np.ndarray, stamp: float) -> np.ndarray:
        """:meth:`update` of a pose that is not the usual one, joint by joint."""
        xy = keypoints[:, :2]
        seen = keypoints[:, 2] > 0
        stamps = np.full(25, self._last) if self.stamp is None else self.stamp
        dt = stamp - stamps  # NaN for a joint never taken: never off (comparisons with NaN are False)
        step = xy - self.position
        miss = np.hypot(*(step - self.velocity * dt[:, None]).T)
        gate = _gate(self.height, self.wobble, dt)
        off = seen & (miss > gate) & (self.held < MAX_HELD)
        n_off = int(np.count_nonzero(off))
        if n_off and n_off > BODY_MOVED * np.count_nonzero(seen & (dt > 0)):
            off[:], n_off = False, 0  # the body moved, not a joint
        taken = seen & ~off
        back = taken & (dt > 0) & (self.held < MAX_HELD)  # on its path (a joint taken after MAX_HELD
        sure = back & (miss <= SURE_SHARE * gate)  # refusals moved there: it starts from rest)
        self.velocity = np.where(sure[:, None], step / np.where(sure, dt, 1.0)[:, None],
                                 np.where(taken[:, None], 0.0, self.velocity))
        steady = back & (self.held == 0)
        rate = np.maximum(WOBBLE_RATE, 1.0 / (self.samples + 1.0))
        self.wobble = np.where(steady, self.wobble + rate * (miss - self.wobble), self.wobble)
        self.samples = self.samples + steady
        self.position = np.where(taken[:, None], xy, self.position)
        self.stamp = np.where(taken, stamp, stamps)
        self.held = np.where(taken, 0.0, self.held + off)
        self._steady = bool(taken.all())
        ys = xy[taken, 1]
        if ys.size >= 2:
            self.height = float(_height(ys, self.height, stamp - self._last if np.isfinite(self._last) else 0.0))
        self._last = stamp
        if not n_off:
            return keypoints
        self.refused += n_off
        out = keypoints.copy()
        out[off] = 0.0
        return out


def _advanced(step: np.ndarray, dt: float | np.ndarray, miss: np.ndarray, gate: np.ndarray, wobble: np.ndarray,
              samples: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A usual pose's velocities, running mispredictions and their counts, every joint taken (one
    guard's (25, ...), or a round's (n, 25, ...) with ``dt`` (n, 1, 1))."""
    sure = miss <= SURE_SHARE * gate
    velocity = np.where(sure[..., None], step / dt, 0.0)
    wobble = wobble + np.maximum(WOBBLE_RATE, 1.0 / (samples + 1.0)) * (miss - wobble)
    return velocity, wobble, samples + 1.0


def _height(ys: np.ndarray, before: float | np.ndarray, dt: float | np.ndarray) -> np.ndarray:
    """The body's height: its joints' vertical span (``ys`` (..., 25)), or the one before fading
    with :data:`HEIGHT_HALF_LIFE_S`, whichever is larger: a squat folds the span to about half,
    and the gate must not close on the way down."""
    return np.maximum(ys.max(axis=-1) - ys.min(axis=-1), before * 0.5 ** (dt / HEIGHT_HALF_LIFE_S))


def _gate(height: float | np.ndarray, wobble: np.ndarray, dt: float | np.ndarray) -> np.ndarray:
    """How far (px) each joint may land from its predicted place ``dt`` s after it was last taken."""
    return np.maximum(SPIKE_SHARE * height, SPIKE_WOBBLE * wobble) + SPIKE_ACCEL * height * dt * dt


def despike_many(guards: list[SpikeGuard], keypoints: np.ndarray, stamps: list[float]) -> list[np.ndarray]:
    """:meth:`SpikeGuard.update` of each guard's frame ``keypoints[i]`` (n, 25, 3), or a list of
    them, at ``stamps[i]`` (distinct guards, one per robot of a round): the usual pose's test
    worked out for all at once (the same numbers), the others decided one by one. A usual pose's
    result is its row of ``keypoints``, a view."""
    if len(guards) == 1:
        return [guards[0].update(keypoints[0], stamps[0])]
    keypoints = np.asarray(keypoints)  # the rows of a round (a list of (25, 3) after gwr.swaps)
    every = keypoints[:, :, 2].min(axis=1) > 0
    rows = [i for i, (g, e, t) in enumerate(zip(guards, every.tolist(), stamps)) if g._steady and e and t > g._last]
    usual = np.zeros(len(guards), bool)
    if rows:
        at = [guards[i] for i in rows]
        dt = np.array([stamps[i] - g._last for i, g in zip(rows, at)])
        h = np.array([g.height for g in at])
        xy = keypoints[rows, :, :2]
        step = xy - np.array([g.position for g in at])
        err = step - np.array([g.velocity for g in at]) * dt[:, None, None]
        miss = np.sqrt(np.einsum("nij,nij->ni", err, err))
        wobble = np.array([g.wobble for g in at])
        gate = _gate(h[:, None], wobble, dt[:, None])
        ok = np.flatnonzero((miss <= gate).all(axis=1))
        if ok.size:
            samples = np.array([at[k].samples for k in ok.tolist()])
            velocity, wobble, samples = _advanced(step[ok], dt[ok, None, None], miss[ok], gate[ok], wobble[ok], samples)
            height = _height(xy[ok, :, 1], h[ok], dt[ok])
            for j, k in enumerate(ok.tolist()):
                i = rows[k]
                at[k]._on_path(xy[k], velocity[j], wobble[j], samples[j], height[j].item(), stamps[i])
                usual[i] = True
    return [keypoints[i] if usual[i] else g._checked(keypoints[i], stamps[i]) for i, g in enumerate(guards)]


def despike_sequence(keypoints: np.ndarray, stamps: np.ndarray) -> tuple[np.ndarray, int]:
    """A recording (n, 25, 3) with its spiked joints missing, frame by frame as the live service
    does it; and how many joints were taken as missing."""
    guard = SpikeGuard()
    out = np.array([guard.update(kp, float(t)) for kp, t in zip(keypoints, stamps)]).reshape(np.shape(keypoints))
    return out, guard.refused


__all__ = ["MAX_HELD", "SPIKE_ACCEL", "SPIKE_SHARE", "SPIKE_WOBBLE", "SpikeGuard", "despike_many", "despike_sequence"]
