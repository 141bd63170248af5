"""The pose path's shortcuts give the numbers of the plain computations they replace, bit for bit.

The service's per-pose and per-rep work skips what cannot change a result: the Viterbi outside
each frame's window of finite costs, the transposed sum of a rep's joint means, the noise floor
of a run whose frames have not changed, nanmedian where nothing is missing. Each test here
writes the plain computation out (as the code read before the shortcut) and holds the two equal
with ``np.array_equal``, not within a tolerance: a robot's verdict must not depend on which
path computed it.
"""
from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from gwr.filters import OneEuroFilter, noise_floor, smooth_sequence
from gwr.live import RobotState
from gwr.params import GWRParams
from gwr.parts import PartObserver, displacements
from gwr.phase import PhaseReference, align, refine
from gwr.verdict import rep_summary
from sim.dataset import generate
from sim.lifelike import VARIANTS, perform

EXPERT = "01"


def plain_viterbi(ref: PhaseReference, costs: np.ndarray, t: np.ndarray, first: np.ndarray) -> np.ndarray:
    """The Viterbi path over every state of every frame, one move length at a time."""
    p = ref.params
    n, ns = costs.shape
    emit = -costs / p.sigma_px
    log_wrap, log_stay, log_restart = math.log(p.p_wrap), math.log(1.0 - p.p_wrap), math.log(p.p_restart)
    score = np.full(ns, -np.inf)
    score[first] = 0.0
    score += emit[0]
    back = np.zeros((n, ns), dtype=np.int64)
    start, end = ref._start_region, ref._end_region
    for i in range(1, n):
        dt = t[i] - t[i - 1]
        band = ref.band(dt if 0.0 < dt <= p.max_gap_s else 1.0 / ref.fps)
        prev = score.copy()
        prev[end] += log_stay
        j_end = end[int(np.argmax(score[end]))]
        j_any = int(np.argmax(score))
        entry = max((score[j_end] + log_wrap, j_end), (score[j_any] + log_restart, j_any))
        best, arg = prev.copy(), np.arange(ns)
        for k in range(1, band + 1):
            shifted = np.full(ns, -np.inf)
            shifted[k:] = prev[:-k]
            better = shifted > best
            best[better] = shifted[better]
            arg[better] = np.arange(ns)[better] - k
        into = best[start] < entry[0]
        best[start[into]] = entry[0]
        arg[start[into]] = entry[1]
        back[i] = arg
        score = best + emit[i] - math.log(band + 1)
    path = np.empty(n, dtype=np.intp)
    path[-1] = int(np.argmax(score))
    for i in range(n - 1, 0, -1):
        path[i - 1] = back[i, path[i]]
    return path


def plain_costs(ref: PhaseReference, disp: np.ndarray, seen: np.ndarray, departure: np.ndarray,
                stamps: np.ndarray) -> np.ndarray:
    """Every frame's cost at every state, each part's departure held frame by frame, as the live
    tracker holds it: the furthest reached, falling back by at most hold_rate a second."""
    p = ref.params
    held = np.empty_like(departure)
    for i in range(len(departure)):
        dt = stamps[i] - stamps[i - 1] if i else 0.0
        dt = dt if i == 0 or 0.0 < dt <= p.max_gap_s else 1.0 / ref.fps
        held[i] = departure[i] if i == 0 else np.maximum(departure[i], held[i - 1] - p.hold_rate * dt)
    return ref.costs(disp, seen, held)


def test_the_offline_alignment_is_the_plain_viterbi_path() -> None:
    ref = PhaseReference(generate(EXPERT, "correct")[..., :2])
    perf = perform(EXPERT, "arms", VARIANTS["everything"], seed=2)
    got = align(ref, perf.keypoints, perf.keypoints[0], perf.stamps)
    costs = plain_costs(ref, *PartObserver(perf.keypoints[0], 1.0, ref.part_range).displacements(perf.keypoints),
                        perf.stamps)
    expected = ref.states[plain_viterbi(ref, costs, perf.stamps, ref._start_region)]
    assert np.array_equal(got.phase, expected)
    assert len(got.reps) == 3


def test_a_rep_refined_in_its_windows_is_the_plain_viterbi_over_the_masked_grid() -> None:
    """refine costs each frame at its window's states only and works the path out there; the plain
    way costs every state, sets those outside the window to inf and runs the whole grid. Live
    phases near, noisy, far off and missing, windows narrow and wide (some frames then reach no
    state of the next: the path is chosen among -inf scores, as the plain way chooses it)."""
    ref = PhaseReference(generate(EXPERT, "correct")[..., :2])
    perf = perform("03", "legs", VARIANTS["three_reps"], seed=4)
    kp, stamps, standing = perf.keypoints, perf.stamps, perf.keypoints[0]
    truth = align(ref, kp, standing, stamps).phase
    rng = np.random.default_rng(0)
    observer = PartObserver(standing, 0.95, ref.part_range)
    for trial, window_steps in enumerate((8.0, 3.0, 12.5, 1.0, 8.0)):
        lo = int(rng.integers(0, len(kp) - 60))
        sl = slice(lo, lo + int(rng.integers(20, 60)))
        around = truth[sl] + rng.normal(0.0, 3.0 * (trial > 0), sl.stop - sl.start)
        if trial == 4:
            around[::7], around[1], around[2] = np.nan, 1e30, -50.0
        got = refine(ref, kp[sl], standing, stamps[sl], 0.95, around, window_steps=window_steps)
        full = plain_costs(ref, *displacements(kp[sl], [observer] * len(kp[sl])), stamps[sl])
        costs = np.where(np.abs(ref.states[None] - around[:, None]) <= window_steps, full, np.inf)
        expected = ref.states[plain_viterbi(ref, costs, stamps[sl], np.flatnonzero(np.isfinite(costs[0])))]
        assert np.array_equal(got, expected), (trial, window_steps)


def test_the_zero_phase_smoothing_is_a_pair_of_live_filters_run_both_ways() -> None:
    perf = perform(EXPERT, "arms", VARIANTS["wobble"], seed=1)  # joints missing for a few frames
    kp, stamps = perf.keypoints[:90].copy(), perf.stamps[:90].copy()
    stamps[40:] += 1.5  # a gap longer than the filters take as a time step
    t = stamps - stamps[0]
    forwards, backwards = OneEuroFilter(), OneEuroFilter()
    fw = np.stack([forwards.update(k, s) for k, s in zip(kp, t)])
    bw = np.stack([backwards.update(k, -s) for k, s in zip(kp[::-1], t[::-1])])[::-1]
    expected = kp.copy()
    expected[..., :2] = 0.5 * (fw[..., :2] + bw[..., :2])
    assert (kp[..., 2] == 0).any()
    assert np.array_equal(smooth_sequence(kp, stamps), expected)


def test_a_reps_joint_means_are_each_columns_mean_over_the_frames_it_was_seen_in() -> None:
    rng = np.random.default_rng(1)
    errors = rng.gamma(2.0, 3.0, (75, 25)) * rng.choice([1e-3, 1.0, 1e5], 25)
    errors[rng.uniform(size=errors.shape) < 0.03] = np.nan
    errors[:, 4] = np.nan
    joints = rep_summary(errors, errors > 5.0, GWRParams(), 1.0)["joints"]
    for j, summary in enumerate(joints.values()):
        column = errors[:, j][~np.isnan(errors[:, j])]
        assert summary["mean_error_px"] == (round(float(column.mean()), 3) if column.size else None)


def test_the_noise_floor_is_the_nanmedian_one() -> None:
    rng = np.random.default_rng(2)
    for missing, n in ((0.0, 12), (0.05, 12), (0.6, 12), (0.0, 90), (0.1, 40), (0.02, 2)):
        frames = rng.normal(200.0, 2.0, (n, 25, 3))
        frames[..., 2] = rng.uniform(size=(n, 25)) >= missing
        frames[:, 7, 2] = 0.0 if n == 40 else frames[:, 7, 2]  # a joint never seen
        xy = np.where(frames[..., 2:] > 0, frames[..., :2], np.nan)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            rms = np.sqrt(np.nanmean(np.linalg.norm(xy - np.nanmedian(xy, axis=0), axis=-1) ** 2, axis=0))
        expected = np.where((frames[..., 2] > 0).sum(axis=0) >= 3, rms, np.nan)
        assert np.array_equal(noise_floor(frames), expected, equal_nan=True)


@pytest.mark.filterwarnings("ignore:Mean of empty slice")  # a joint not yet seen in 3 frames of any run
def test_thresholds_kept_from_earlier_runs_are_the_ones_measured_afresh() -> None:
    """A run's noise floor is reused while its frames are the same; once the kept window is full,
    frames leave from the oldest run (and a run that fills the window alone changes frames
    without changing its count): a robot that forgot every floor gets the same thresholds."""
    params, rng = GWRParams(), np.random.default_rng(3)
    kept, fresh = RobotState("kept"), RobotState("fresh")
    for run in range(12):
        for st in (kept, fresh):
            st._run = run
        for _ in range(int(rng.integers(3, 130))):
            frame = rng.normal(200.0, 1.0 + run % 3, (25, 3))
            frame[:, 2] = rng.uniform(size=25) > 0.02
            kept._keep_noise(frame, 1 / 30)
            fresh._keep_noise(frame, 1 / 30)
            if rng.uniform() < 0.3:
                kept.update_thresholds(params)
                fresh._noise_floors.clear()
                fresh.update_thresholds(params)
                assert np.array_equal(kept.thresholds, fresh.thresholds)
    assert len(kept.noise_frames) == kept.noise_frames.maxlen


# --------------------------------------------------------------------------- the live pose path
def _frames(n: int, missing: float, seed: int) -> np.ndarray:
    """Lifelike frames (n, 25, 3) with joints missing at random (``missing``: their share)."""
    rng = np.random.default_rng(seed)
    perf = perform(EXPERT, "arms", VARIANTS["three_reps"], seed=seed)
    kp = perf.keypoints[rng.integers(0, len(perf.keypoints), n)].copy()
    kp[..., :2] += rng.normal(0.0, 2.0, kp[..., :2].shape)
    kp[..., 2] = np.where(rng.uniform(size=kp.shape[:2]) < missing, 0.0, kp[..., 2])
    return kp


def plain_measure(keypoints: np.ndarray, observers: list[PartObserver]) -> tuple[np.ndarray, ...]:
    """gwr.parts.measure as it read before the shortcut for frames with every joint seen."""
    from gwr.parts import _FOOT, ANCHOR_OF, JOINT, ON_FEET, PART_START, _weighted
    o = observers[0]
    if all(other is o for other in observers):
        st_xy, local, scale, part_range = o._st_xy, o._st_local, o.scale, o.part_range
        st_seen = o.standing[:, 2] > 0
    else:
        st_xy = np.stack([o._st_xy for o in observers])
        st_seen = np.stack([o.standing[:, 2] > 0 for o in observers])
        local = np.stack([o._st_local for o in observers])
        scale = np.array([o.scale for o in observers])[:, None, None]
        part_range = np.stack([o.part_range for o in observers])
    xy = keypoints[..., :2]
    present = (keypoints[..., 2] > 0) & st_seen  # a joint the standing pose lacks is measured nowhere
    feet = present & _FOOT
    w = np.where((feet.sum(axis=1) >= 2)[:, None], feet, present).astype(np.float64)
    d = xy - st_xy
    t = _weighted(w, d) / np.maximum(w.sum(axis=1), 1.0)[:, None]
    r = d - t[:, None]
    w = w / (1.0 + (r * r).sum(axis=2) / 3.0 ** 2)
    t = _weighted(w, d) / np.maximum(w.sum(axis=1), 1e-12)[:, None]
    anchor = xy[:, ANCHOR_OF]
    anchor[:, ON_FEET] = t[:, None]
    disp = (xy[:, JOINT] - anchor - local) / scale
    seen = present[:, JOINT] & (present[:, ANCHOR_OF] | ON_FEET)
    disp[~seen] = 0.0
    norm = np.sqrt((disp * disp).sum(axis=2))
    count = np.add.reduceat(seen.astype(np.float64), PART_START, axis=1)
    moved = np.add.reduceat(norm * seen, PART_START, axis=1) / np.maximum(count, 1)
    return disp, seen, np.minimum(moved / part_range, 1.0), count


@pytest.mark.parametrize("missing", [0.0, 0.03, 0.3])
def test_part_displacements_of_frames_with_every_joint_seen_are_the_plain_ones(missing: float) -> None:
    from gwr.parts import measure
    ref = PhaseReference(generate(EXPERT, "correct")[..., :2])
    kp = _frames(40, missing, seed=5)
    alone = PartObserver(kp[0], 0.93, ref.part_range)
    many = [PartObserver(k, s, ref.part_range) for k, s in zip(kp[::-1], np.linspace(0.9, 1.1, len(kp)))]
    for rows, observers in ((kp[:1], [alone]), (kp, [alone] * len(kp)), (kp, many)):
        for got, expected in zip(measure(rows, observers), plain_measure(rows, observers)):
            assert got.dtype == expected.dtype and np.array_equal(got, expected)


@pytest.mark.parametrize("missing", [0.0, 0.05, 0.5])
def test_anchor_weights_of_frames_with_every_joint_seen_are_the_plain_ones(missing: float) -> None:
    from gwr.feedback import _FOOT_MASK, _anchor_weights
    m = (_frames(30, missing, seed=6)[..., 2] > 0).astype(np.float64)
    w = m * _FOOT_MASK
    few = w.sum(axis=1) < 2
    w[few] = m[few]
    total = np.maximum(w.sum(axis=1, keepdims=True), 1.0)
    assert np.array_equal(_anchor_weights(m), w / total)
    assert np.array_equal(_anchor_weights(m[:1]), (w / total)[:1])


def test_a_trackers_transition_worked_out_after_the_feedback_is_the_one_worked_out_on_the_next_frame() -> None:
    """prepare_many works out the band-free part of the next transition (spread) after a frame's
    feedback; a tracker prepared after every frame and one never prepared follow the same beliefs,
    alone and in a batch, whatever the time between frames (the band); and spread then move is the
    transition as one function (written out here as it read)."""
    from gwr.phase import PhaseTracker, track_many
    from gwr.phase_kernels import _band_layout, move, prepare_many, spread
    ref = PhaseReference(generate(EXPERT, "correct")[..., :2])
    perf = perform(EXPERT, "legs", VARIANTS["everything"], seed=3)  # 12 fps, frames dropped
    kp, stamps = perf.keypoints, perf.stamps
    prepared = [PhaseTracker(ref, kp[0], 0.95) for _ in range(3)]
    plain = [PhaseTracker(ref, kp[0], 0.95) for _ in range(3)]
    for i in range(len(kp)):
        rows = [kp[i], kp[max(i - 5, 0)], kp[i]]
        times = [stamps[i], stamps[max(i - 5, 0)] + 0.01 * (i % 3), float(i) / 30.0]
        if i % 4:  # one of the prepared robots alone now and then
            a = track_many(prepared, np.stack(rows), times)
        else:
            a = track_many(prepared[:1], np.stack(rows[:1]), times[:1]) + track_many(prepared[1:], np.stack(rows[1:]), times[1:])
        b = track_many(plain, np.stack(rows), times)
        assert [u.phase for u in a] == [u.phase for u in b]
        assert all(np.array_equal(x._belief, y._belief) for x, y in zip(prepared, plain))
        prepare_many(prepared)
    belief = np.stack([t._belief for t in plain])
    for band in (1, 5, 6, 13):
        b = belief.copy()
        end, start = ref._end_mask[None], ref._start_mask[None]
        p = ref.params
        wrapped = p.p_wrap * np.where(end, b, 0.0).sum(axis=1)
        np.multiply(b, 1.0 - p.p_wrap, out=b, where=end)
        restart = p.p_restart * b.sum(axis=1)
        b *= 1.0 - p.p_restart
        np.add(b, ((wrapped + restart) / len(ref._start_region))[:, None], out=b, where=start)
        cs = np.zeros((len(b), ref.n_states + 1))
        np.cumsum(b, axis=1, out=cs[:, 1:])
        lo, overflow = _band_layout(ref.n_states, band)
        expected = (cs[:, 1:] - cs[:, lo]) / (band + 1)
        expected[:, -1] += (b * overflow).sum(axis=1)
        got = move(*spread(belief, start, end, float(len(ref._start_region)), p.p_wrap, p.p_restart), band)
        assert np.array_equal(got, expected)


def test_the_feedback_s_rounding_and_mean_are_numpy_s() -> None:
    """round_to is np.round's arithmetic; a frame with every joint seen takes its mean error
    without the masks, and interpolate clips the phase as np.clip does."""
    from gwr.phase import interpolate
    from gwr.rows import round_to
    rng = np.random.default_rng(7)
    for scale in (1e-4, 1.0, 30.0, 1e6):
        x = rng.gamma(2.0, scale, (4000, 25))
        x[::5] = np.round(x[::5], 4) + 0.0005  # halves at the third decimal
        for decimals in (0, 3, 4):
            assert np.array_equal(round_to(x, decimals), np.round(x, decimals))
        count = (~np.isnan(x)).sum(axis=1)
        plain = np.where(count > 0, np.where(~np.isnan(x), x, 0.0).sum(axis=1) / np.maximum(count, 1), 0.0)
        assert np.array_equal(x.sum(axis=1) / count, plain)
    expected = generate(EXPERT, "correct")[..., :2]
    phases = np.concatenate((rng.uniform(-3.0, len(expected) + 3.0, (3, 50)), [[0.0] * 50, [len(expected) - 1.0] * 50, [-0.0] * 50]))
    x = np.clip(phases, 0.0, len(expected) - 1.0)
    lo = np.minimum(np.floor(x).astype(np.intp), len(expected) - 1)
    hi = np.minimum(lo + 1, len(expected) - 1)
    w = (x - lo)[..., None, None]
    assert np.array_equal(interpolate(expected, phases), (1.0 - w) * expected[lo] + w * expected[hi])


def test_the_filters_smoothing_factor_of_a_float_cut_off_is_the_array_one() -> None:
    from gwr.filters import _alpha
    dt = np.random.default_rng(8).uniform(0.001, 1.0, (50, 1, 1))
    for cutoff in (1.0, 1.2, 0.37, 7.0):
        assert np.array_equal(_alpha(cutoff, dt), 1.0 / (1.0 + (1.0 / (2.0 * math.pi * np.asarray(cutoff))) / dt))


@pytest.mark.parametrize("missing", [0.0, 0.05, 0.4])
def test_joint_weights_of_frames_with_every_joint_seen_are_the_plain_ones(missing: float) -> None:
    from gwr.parts import PART, PART_START, measure
    from gwr.phase_kernels import joint_weights
    ref = PhaseReference(generate(EXPERT, "correct")[..., :2])
    kp = _frames(30, missing, seed=9)
    _, seen, departure, count = measure(kp, [PartObserver(kp[0], 1.0, ref.part_range)] * len(kp))
    informative = np.broadcast_to(ref.informative, departure.shape)
    weight = np.where((count > 0) & informative, np.maximum(departure, 0.02), 0.0)
    total = (weight * count).sum(axis=1, keepdims=True)  # every seen joint of a part weighs its part's weight
    share = np.divide(weight, total, out=np.zeros_like(weight), where=~(total <= 0))
    expected = share[:, PART] * seen
    got = joint_weights(seen, departure, ref.informative[None], 0.02, count)
    assert np.array_equal(got, expected)
    assert np.allclose(got.sum(axis=1)[total[:, 0] > 0], 1.0)
    assert np.array_equal(joint_weights(seen, departure, informative, 0.02), expected)
    assert np.array_equal(np.add.reduceat(seen.astype(np.float64), PART_START, axis=1), count)


@pytest.mark.parametrize("joints", [1, 2, 5, 7, 8, 9, 12, 15, 16, 17, 24, 25])
def test_the_state_costs_summed_plane_by_plane_are_numpys_sum_over_the_joints(joints: int) -> None:
    """gwr.phase_kernels.costs sums its joints plane by plane (plane_sum), in numpy's pairwise order:
    the plain per-state formula, summed along the joints' axis, bit for bit, for a trajectory's
    states shared by every row and for each row's own (gathered) states."""
    from gwr.phase_kernels import costs
    rng = np.random.default_rng(joints)
    tx, ty = rng.normal(0, 30, (60, joints)), rng.normal(0, 30, (60, joints))
    for rows in (1, 6, 33):
        disp, weight = rng.normal(0, 30, (rows, joints, 2)), rng.random((rows, joints))
        at = rng.integers(0, 60, (rows, 17))
        for x, y in ((tx, ty), (tx[at], ty[at])):
            x3, y3 = (x[None], y[None]) if x.ndim == 2 else (x, y)
            plain = (np.minimum(np.sqrt((x3 - disp[:, None, :, 0]) ** 2 + (y3 - disp[:, None, :, 1]) ** 2), 12.0)
                     * weight[:, None, :]).sum(axis=2)
            assert np.array_equal(costs(x, y, disp, weight, 12.0), plain)
