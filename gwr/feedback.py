"""Joint-wise feedback: ``d_pose`` per joint (Eq. distance, the paper's second one) with a tolerance.

The paper expects the method to work within 5° of rotation and 5 cm of translation. A person
standing a few pixels off the reference would otherwise turn every joint red at ``d_t,pose`` = 5 px,
so before measuring, the observed pose is aligned to the expected one by a small rigid motion:

- the translation comes from the feet (ankles, heels, toes; a misplaced one down-weighted), which do not move in a squat, so a
  real error of the upper body (arms not raised, knees not bent) is never absorbed by it;
- the in-image rotation about the feet is the least-squares angle of the lower body (hips, knees,
  feet: symmetric in a frontal squat), clamped to ``max_roll_deg``, so a camera roll of a few
  degrees is undone while an upper body tilted sideways is neither absorbed nor spread onto the
  legs; scoring a performance measures it once, on the standing first frame, and holds it;
- the translation is clamped to ``max_shift_px``.

Everything is vectorised over a batch of frames (the service scores many robots at once).
"""
from __future__ import annotations

import numpy as np

from gwr.body25 import FEET, INDEX, LOWER_BODY, N_JOINTS
from gwr.params import GWRParams


def present_mask(poses: np.ndarray) -> np.ndarray:
    """Joints present in poses (..., 25, 3): confidence > 0; all present for (..., 25, 2)."""
    poses = np.asarray(poses)
    if poses.shape[-1] == 3:
        return poses[..., 2] > 0
    return np.ones(poses.shape[:-1], dtype=bool)


_FOOT_MASK = np.zeros(N_JOINTS)
_FOOT_MASK[list(FEET)] = 1.0
_LOWER = np.array(LOWER_BODY)
ANCHOR_SCALE_PX = 3.0  # residual at which a foot counts half in the translation


def _anchor_weights(m: np.ndarray) -> np.ndarray:
    """Per-frame weights (n, 25) summing to 1: the seen feet, or every seen joint when fewer than
    two feet are seen."""
    if np.count_nonzero(m) == m.size:  # every joint seen (the usual frame): the weights worked out once
        w = np.empty(m.shape)
        w[:] = _ALL_SEEN_WEIGHTS
        return w
    w = m * _FOOT_MASK
    total = w.sum(axis=1, keepdims=True)
    few = total[:, 0] < 2
    if np.count_nonzero(few):
        w[few] = m[few]
        total = w.sum(axis=1, keepdims=True)
    np.maximum(total, 1.0, out=total)
    return w / total


# the weights of a frame with every joint seen: the feet, each 1/6 (a sum of ones is exact in any order)
_ALL_SEEN_WEIGHTS = _FOOT_MASK / max(float(_FOOT_MASK.sum()), 1.0)


def _translation_and_centre(observed: np.ndarray, m: np.ndarray, expected: np.ndarray,
                            max_shift_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Shift from the feet (all joints when fewer than two feet are seen), clamped; and the pivot."""
    w = _anchor_weights(m)
    centre = np.einsum("nj,njc->nc", w, expected)
    t = np.einsum("nj,njc->nc", w, observed) - centre
    # One reweighting step (Cauchy weights): a foot the estimator misplaces (a hand hanging by the
    # ankle in a squat moves MediaPipe's ankle by 20 px) must not shift the whole body.
    resid = observed - expected - t[:, None]
    w = w / (1.0 + np.einsum("njc,njc->nj", resid, resid) / ANCHOR_SCALE_PX ** 2)
    w /= np.maximum(w.sum(axis=1, keepdims=True), 1e-12)
    centre = np.einsum("nj,njc->nc", w, expected)
    t = np.einsum("nj,njc->nc", w, observed) - centre
    norm = np.sqrt(np.einsum("nc,nc->n", t, t))
    over = norm > max_shift_px
    if np.count_nonzero(over):
        t[over] *= (max_shift_px / norm[over])[:, None]
    return t, centre


def feet_translation(observed: np.ndarray, present: np.ndarray, expected: np.ndarray) -> np.ndarray:
    """How far (n, 2) px the feet of poses (n, 25, 2) moved from ``expected`` (n, 25, 2), robustly."""
    t, _ = _translation_and_centre(observed, present.astype(np.float64), expected, np.inf)
    return t


def estimate_roll(observed: np.ndarray, present: np.ndarray, expected: np.ndarray,
                  max_shift_px: float, max_roll_deg: float) -> np.ndarray:
    """In-image rotation (radians, shape (n,)) of the lower body about the feet, clamped."""
    m = present.astype(np.float64)
    t, centre = _translation_and_centre(observed, m, expected, max_shift_px)
    lm = m[:, _LOWER]
    a = expected[:, _LOWER] - centre[:, None]
    b = observed[:, _LOWER] - (t + centre)[:, None]
    cross = (lm * (a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0])).sum(axis=1)
    dot = (lm * (a * b).sum(axis=2)).sum(axis=1)
    limit = np.deg2rad(max_roll_deg)
    return np.clip(np.arctan2(cross, dot), -limit, limit)


def align(observed: np.ndarray, present: np.ndarray, expected: np.ndarray,
          max_shift_px: float, max_roll_deg: float, roll: np.ndarray | float | None = None) -> np.ndarray:
    """Observed poses (n, 25, 2) moved onto expected (n, 25, 2) within the tolerance.

    ``roll`` (radians, (n,) or scalar) is the camera roll to undo; estimated per frame when None.
    """
    t, centre = _translation_and_centre(observed, present.astype(np.float64), expected, max_shift_px)
    b = observed - (t + centre)[:, None]
    if roll is None:
        roll = estimate_roll(observed, present, expected, max_shift_px, max_roll_deg)
    if np.ndim(roll) == 0:  # one roll for the batch: a single 2 x 2 rotation by -roll
        c, s = np.cos(roll), np.sin(roll)
        out = b @ np.array([[c, -s], [s, c]])
    else:
        c, s = np.cos(roll)[:, None], np.sin(roll)[:, None]
        out = np.empty_like(b)
        out[..., 0] = c * b[..., 0] + s * b[..., 1]
        out[..., 1] = c * b[..., 1] - s * b[..., 0]
    out += centre[:, None]
    return out


def joint_errors(observed: np.ndarray, expected: np.ndarray, params: GWRParams,
                 roll: np.ndarray | float | None = None) -> np.ndarray:
    """Per-joint ``d_pose`` in pixels, shape (n, 25); NaN where the joint is missing.

    ``observed`` is (n, 25, 3) with confidences (or (n, 25, 2), all present); ``expected`` (n, 25, 2).
    ``roll`` fixes the camera roll to undo (see :func:`sequence_roll`); per frame when None.
    A frame with every joint seen and a known roll (the live service's frame) takes
    :func:`_errors_every_joint_seen`, alone or in any batch, so its numbers never depend on the
    frames it is scored with.
    """
    observed = np.asarray(observed, dtype=np.float64)
    expected = np.asarray(expected, dtype=np.float64)
    present = present_mask(observed)
    if roll is None:  # the roll estimated per frame: the general alignment
        return aligned_errors(observed, present, expected, params, roll)
    if np.count_nonzero(present) == present.size:
        return _errors_every_joint_seen(observed, expected, params.max_shift_px, roll)
    seen = present.all(axis=1)
    if not seen.any():
        return aligned_errors(observed, present, expected, params, roll)
    rolls = np.broadcast_to(np.asarray(roll, dtype=np.float64), seen.shape)
    err = np.empty(present.shape)
    err[seen] = _errors_every_joint_seen(observed[seen], expected[seen], params.max_shift_px, rolls[seen])
    err[~seen] = aligned_errors(observed[~seen], present[~seen], expected[~seen], params, rolls[~seen])
    return err


def aligned_errors(observed: np.ndarray, present: np.ndarray, expected: np.ndarray, params: GWRParams,
            roll: np.ndarray | float | None) -> np.ndarray:
    """:func:`joint_errors` of any frames: :func:`align`, then the distance per joint."""
    diff = align(observed[..., :2], present, expected, params.max_shift_px, params.max_roll_deg, roll)
    diff -= expected
    err = np.sqrt(np.einsum("njc,njc->nj", diff, diff))
    if np.count_nonzero(present) < present.size:
        err[~present] = np.nan
    return err


_FOOT_SHARE = _ALL_SEEN_WEIGHTS  # (25,) the anchor weights of a frame with every joint seen
_FOOT_SHARE_C = _FOOT_SHARE.astype(np.complex128)


def _errors_every_joint_seen(observed: np.ndarray, expected: np.ndarray, max_shift_px: float,
                             roll: np.ndarray | float) -> np.ndarray:
    """:func:`align` and the distance for frames with every joint seen, in half the time.

    The live service scores every pose of every robot, and a frame is 25 joints: the cost is the
    number of numpy calls, not their size. With the image plane as complex numbers, the rigid
    motion is one subtraction and one multiplication and the distance one ``abs``; and with every
    joint seen the anchor weights are fixed. The same motion as :func:`align` (the feet's robust
    shift, clamped; the roll about their weighted centre), equal to it within rounding.
    """
    n = len(expected)
    both = np.empty((n, N_JOINTS, 4))  # per joint: observed - expected, then expected
    np.subtract(observed[..., :2], expected, out=both[..., :2])
    both[..., 2:] = expected
    z = both.view(np.complex128)
    dz, ez = z[..., 0], z[..., 1]
    # the feet's shift, then one Cauchy reweighting of each foot by its residual (_translation_and_centre)
    r = dz - (dz @ _FOOT_SHARE_C)[:, None]
    a = np.abs(r)
    a *= a
    a *= 1.0 / ANCHOR_SCALE_PX ** 2
    a += 1.0
    w = _FOOT_SHARE / a
    w /= w.sum(axis=1, keepdims=True)
    shift_centre = np.matmul(w[:, None], both)[:, 0].view(np.complex128)  # (n, 2): the shift, the pivot
    t, centre = shift_centre[:, 0], shift_centre[:, 1]
    norm = np.abs(t)
    over = norm > max_shift_px
    if np.count_nonzero(over):
        t[over] *= max_shift_px / norm[over]
    # aligned - expected = R(observed - t - centre) + centre - expected, with f = expected - centre
    f = ez - centre[:, None]
    out = dz - t[:, None]
    out += f
    if np.ndim(roll) == 0:
        out *= complex(np.cos(roll), -np.sin(roll))
    else:
        out *= np.exp(-1j * np.asarray(roll, dtype=np.float64))[:, None]
    out -= f
    return np.abs(out)


def sequence_roll(first: np.ndarray, expected_first: np.ndarray, params: GWRParams) -> float:
    """The camera roll of a performance, measured once on its first (standing) frame, clamped.

    It is the angle between the observed and the expected body axis, feet centre to neck. A
    camera's roll does not change during a rep, while a squatting body turned a few degrees about
    the vertical moves its knees sideways, which a per-frame fit on the legs would read as roll;
    standing, the body axis stays upright however the person is turned.
    """
    first = np.asarray(first, dtype=np.float64)
    expected_first = np.asarray(expected_first, dtype=np.float64)
    present = present_mask(first[None])[0]
    neck = INDEX["Neck"]
    feet = [j for j in FEET if present[j]]
    if not present[neck] or len(feet) < 2:
        return 0.0
    axis_obs = first[neck, :2] - first[feet, :2].mean(axis=0)
    axis_exp = expected_first[neck] - expected_first[feet].mean(axis=0)
    angle = np.arctan2(axis_exp[0] * axis_obs[1] - axis_exp[1] * axis_obs[0], axis_exp @ axis_obs)
    limit = np.deg2rad(params.max_roll_deg)
    return float(np.clip(angle, -limit, limit))


def mean_error(errors: np.ndarray) -> np.ndarray:
    """Mean joint-wise error over present joints, shape (n,); NaN for a frame with none."""
    present = ~np.isnan(errors)
    count = present.sum(axis=1)
    total = np.where(present, errors, 0.0).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def red_joints(errors: np.ndarray, params: GWRParams, thresholds: np.ndarray | None = None) -> np.ndarray:
    """A joint is red when its error exceeds ``d_t,pose`` (or its own ``thresholds`` (25,));
    missing joints are not red."""
    limit = params.d_pose_px if thresholds is None else thresholds
    with np.errstate(invalid="ignore"):  # a missing joint's NaN compares False (the limits are > 0)
        return np.greater(errors, limit)


def joint_thresholds(params: GWRParams, noise_px: np.ndarray | None) -> np.ndarray:
    """Per-joint red threshold (25,): ``d_t,pose`` + ``noise_k`` × the joint's wobble.

    The wobble (:func:`gwr.filters.noise_floor`, measured on the person's standing frames after
    filtering) is what the estimator adds to every frame of that joint; a joint whose error is
    within a few times its own wobble of ``d_t,pose`` cannot be told wrong from noisy. The wobble
    counts up to ``max_noise_px``, so a joint the estimator loses track of is still judged.
    """
    noise = np.zeros(N_JOINTS) if noise_px is None else np.nan_to_num(np.asarray(noise_px, float), nan=0.0)
    return params.d_pose_px + params.noise_k * np.clip(noise, 0.0, params.max_noise_px)


def body_height(pose: np.ndarray) -> float:
    """Height in pixels of the bounding box of a pose's present joints (25, 2|3)."""
    pose = np.asarray(pose, dtype=np.float64)
    ys = pose[pose[:, 2] > 0, 1] if pose.shape[-1] == 3 else pose[:, 1]
    return float(ys.max() - ys.min()) if ys.size >= 2 else 0.0


def body_heights(poses: np.ndarray) -> np.ndarray:
    """:func:`body_height` of each pose of (n, 25, 2|3): shape (n,)."""
    poses = np.asarray(poses, dtype=np.float64)
    present = present_mask(poses)
    ys = poses[..., 1]
    top = np.where(present, ys, np.inf).min(axis=-1)
    bottom = np.where(present, ys, -np.inf).max(axis=-1)
    return np.where(present.sum(axis=-1) >= 2, bottom - top, 0.0)


def _heights_over(poses: np.ndarray, reference: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Heights (n,) of poses (n, 25, 2|3) and of ``reference`` (25, 2|3) over the joints both show.

    Like for like: a person whose toes and heels are not seen (framed from the ankles up, or an
    estimator that misses them) is not a person standing farther away."""
    present = present_mask(poses) & present_mask(reference)
    both = present.sum(axis=-1) >= 2
    ys, ref_y = poses[..., 1], np.broadcast_to(reference[:, 1], present.shape)
    ours = np.where(present, ys, -np.inf).max(axis=-1) - np.where(present, ys, np.inf).min(axis=-1)
    theirs = np.where(present, ref_y, -np.inf).max(axis=-1) - np.where(present, ref_y, np.inf).min(axis=-1)
    return np.where(both, ours, 0.0), np.where(both, theirs, 0.0)


def body_scales(poses: np.ndarray, expected_first: np.ndarray, params: GWRParams) -> np.ndarray:
    """:func:`body_scale` of each pose of (n, 25, 2|3) against one trajectory's first step: (n,)."""
    ours, theirs = _heights_over(np.asarray(poses, dtype=np.float64), np.asarray(expected_first, dtype=np.float64))
    limit = params.max_scale_change
    ok = (ours > 0) & (theirs > 0)
    return np.where(ok, np.clip(ours / np.where(ok, theirs, 1.0), 1.0 - limit, 1.0 + limit), 1.0)


SIZED_BEYOND = 0.8  # of max_scale_change: a recording's person larger or smaller than this is sized first


def recording_scale(poses: np.ndarray, expected_first: np.ndarray, params: GWRParams) -> float:
    """How much larger (> 1) or smaller a recording's person is than the trajectory's body when
    that is beyond ``SIZED_BEYOND`` of ``max_scale_change``; 1.0 within it.

    A recording has no positioning check, and its keypoints are in the pixels of whatever camera
    and resolution made it: a phone's 1080p video has a person twice as tall as the coach's frame.
    The person's standing height is the 90th percentile of their heights over the recording (a
    person is tallest standing). Beyond the bound, :func:`rescale` by this factor brings the
    whole recording to the trajectory's size, and :func:`body_scale` measures what is left on the
    standing pose, well inside its clamp; within it, nothing changes.
    """
    ours, theirs = _heights_over(np.asarray(poses, dtype=np.float64), np.asarray(expected_first, dtype=np.float64))
    ok = (ours > 0) & (theirs > 0)
    if not ok.any():
        return 1.0
    ratio = float(np.percentile(ours[ok] / theirs[ok], 90))
    bound = SIZED_BEYOND * params.max_scale_change
    return ratio if abs(ratio - 1.0) > bound else 1.0


def body_scale(standing: np.ndarray, expected_first: np.ndarray, params: GWRParams) -> float:
    """The person's standing height over the trajectory's, within ``1 ± max_scale_change``, both
    measured over the joints the person shows."""
    return float(body_scales(np.asarray(standing, dtype=np.float64)[None], expected_first, params)[0])


def rescale(observed: np.ndarray, scale: float | np.ndarray) -> np.ndarray:
    """Poses (..., 25, 2|3) scaled by ``1 / scale`` about their feet: the trajectory's pixels.

    A person standing 10 % closer than the trajectory's body is 10 % larger in the image; every
    error would grow with their distance from the feet. Confidences are kept. ``scale`` is one
    number, or one per pose (the poses' leading shape).
    """
    observed = np.asarray(observed, dtype=np.float64)
    if np.ndim(scale) == 0 and scale == 1.0:
        return observed
    scale = np.asarray(scale, dtype=np.float64)[..., None, None]
    out = observed.copy()
    present = present_mask(observed)
    w = _anchor_weights(present.reshape(-1, N_JOINTS).astype(np.float64)).reshape(present.shape)
    centre = np.einsum("...j,...jc->...c", w, observed[..., :2])[..., None, :]
    out[..., :2] = centre + (observed[..., :2] - centre) / scale
    return out
