"""A round of many robots takes shortcuts a robot alone does not; each gives the numbers of the plain
computation, bit for bit: the keypoints of a round checked and converted at once
(``gwr.intake.fast_poses``), the reps that end in one round smoothed together
(``gwr.filters.smooth_sequences``, ``gwr.live.rep_verdicts``), the trackers' costs worked out in
chunks of like support (``gwr.phase.track_many``), the red joints debounced for the round at once.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from adapters.memory_bus import InMemoryBus
from gwr.filters import smooth_sequence, smooth_sequences
from gwr.intake import _fast_pose, fast_poses
from gwr.messages import MessageError, Pose
from gwr.service import FeedbackService
from sim.dataset import generate
from sim.lifelike import VARIANTS, perform


@pytest.fixture(scope="module")
def model_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from controller.commands.train import train_model
    from gwr.params import GWRParams
    from gwr.store import save_model
    return save_model(train_model(generate("01", "correct"), GWRParams()), tmp_path_factory.mktemp("m") / "model.npz")


def _payloads() -> list[Any]:
    kp = np.round(generate("01", "correct", jitter_px=1.0, seed=1)[30], 2).tolist()

    def pose(**change: Any) -> dict[str, Any]:
        return {"seq": 3, "stamp": 0.1, "width": 480, "height": 320, "keypoints": [list(k) for k in kp], **change}

    def bad(joint: int, index: int, value: Any) -> dict[str, Any]:
        p = pose()
        p["keypoints"][joint][index] = value
        return p

    return [pose(), bad(3, 1, 7), bad(0, 0, True), bad(1, 1, float("nan")), bad(2, 0, float("inf")),
            bad(4, 2, 1.5), bad(5, 2, -0.1), bad(6, 0, 2e6), bad(7, 1, 10 ** 400), bad(8, 1, "1.5"), bad(9, 0, None),
            pose(seq=2.0), pose(stamp=True), pose(width=0), pose(keypoints=kp[:24]), pose(keypoints=[kp[0][:2]] * 25),
            {"seq": 1}, [1, 2], None, pose(stamp=5), bad(10, 2, 0)]


def test_a_rounds_poses_checked_at_once_get_each_poses_own_verdict_and_keypoints() -> None:
    payloads = _payloads()
    for rows in (payloads, payloads[:1] * 3, [payloads[0], payloads[1], payloads[19]], payloads[1:2] * 2):
        together = fast_poses(rows)
        for payload, got in zip(rows, together):
            own = _fast_pose(payload)
            assert (got is None) == (own is None), payload
            if own is not None:
                assert got[0] == own[0] and got[1].dtype == own[1].dtype and np.array_equal(got[1], own[1])
                assert got[1].base is None or got[1].base.size == 75  # its own array, not a view of the round's
    accepted = [p for p, got in zip(payloads, fast_poses(payloads)) if got is not None]
    assert len(accepted) == 4  # the plain pose, an int among the floats, an int stamp, a confidence of 0
    for payload in accepted:  # what the shortcut takes, the contract's validator takes too
        assert np.array_equal(np.array(Pose.from_dict(payload).keypoints), fast_poses([payload, payload])[0][1])
    for payload, got in zip(payloads, fast_poses(payloads)):
        if got is None and isinstance(payload, dict) and payload.get("seq") == 3 and payload.get("width") == 480:
            with pytest.raises((MessageError, OverflowError)):
                Pose.from_dict(payload)


def test_recordings_smoothed_together_are_each_smoothed_alone() -> None:
    perfs = [perform("01", "arms", VARIANTS["wobble"], seed=1), perform("01", "correct", VARIANTS["fps_10"], seed=2)]
    rng = np.random.default_rng(0)
    seqs = [perfs[0].keypoints[:57], perfs[1].keypoints[:31], perfs[0].keypoints[5:6], perfs[1].keypoints[:2],
            perfs[0].keypoints[10:70]]
    stamps = [perfs[0].stamps[:57], perfs[1].stamps[:31], None, None, np.cumsum(rng.uniform(-0.01, 1.5, 60))]
    assert any((s[..., 2] == 0).any() for s in seqs)  # joints missing in some frames
    together = smooth_sequences(seqs, stamps)
    for seq, t, got in zip(seqs, stamps, together):
        assert np.array_equal(got, smooth_sequence(seq, t))


def test_a_fleet_out_of_step_and_in_step_in_one_batch_gets_what_each_robot_gets_alone(model_file: Path) -> None:
    """40 robots (more than one chunk of the trackers' costs), most of them out of step (reps end in
    any round), some in step (reps ending in the same round: their verdicts worked out together),
    joints missing now and then: batched, each robot's feedback and events are the ones it gets
    with its poses handled one at a time."""
    from gwr.store import load_model
    clip = np.concatenate([perform("01", "correct", VARIANTS["three_reps"], seed=1).keypoints,
                           perform("01", "legs", VARIANTS["wobble"], seed=2).keypoints])
    robots = [f"f{i:02d}" for i in range(40)]
    offset = [0 if i % 5 == 0 else 11 * i for i in range(len(robots))]
    n = 240

    def payload(j: int, i: int) -> dict[str, Any]:
        kp = clip[(i + offset[j]) % len(clip)]
        return {"seq": i, "stamp": i / 30.0, "width": 480, "height": 320, "keypoints": np.round(kp, 2).tolist()}

    def run(batched: bool) -> dict[str, list[tuple[str, Any]]]:
        bus = InMemoryBus()
        out: dict[str, list[tuple[str, Any]]] = {r: [] for r in robots}
        for r in robots:
            bus.subscribe(f"coach/{r}/*", lambda k, p, r=r: out[r].append((k.rsplit("/", 1)[1], p)))
        svc = FeedbackService(bus, load_model(model_file), robots, clock=lambda: 0.0, threaded=False).start()
        try:
            for r in robots:
                svc._control(r, {"cmd": "start"})
            for i in range(0, n, 3):  # three rounds a batch
                frames = range(i, min(i + 3, n))
                if batched:
                    svc._process([("pose", r, payload(j, f), 0.0) for f in frames for j, r in enumerate(robots)])
                else:
                    for f in frames:
                        for j, r in enumerate(robots):
                            svc._process([("pose", r, payload(j, f), 0.0)])
        finally:
            svc.close()
            bus.close()
        return out

    alone, together = run(False), run(True)
    for r in robots:
        for kind in ("feedback", "events"):
            assert [p for k, p in together[r] if k == kind] == [p for k, p in alone[r] if k == kind], (r, kind)
    done = [p["rep"] for r in robots for k, p in together[r] if k == "events" and p["event"] == "rep_done"]
    assert len(done) >= 40


def test_reps_placed_again_together_get_each_reps_own_viterbi_path() -> None:
    """refine_many steps several reps' Viterbi paths together (of different lengths, frame rates,
    gaps, people, trajectories); each gets refine's path alone, which the plain Viterbi holds
    (tests/test_fast_paths.py)."""
    from gwr.phase import PhaseReference, PhaseTracker, refine
    from gwr.refine import refine_many
    refs = [PhaseReference(generate("01", "correct")[..., :2]), PhaseReference(generate("02", "correct")[..., :2])]
    cases = [("01", "correct", "three_reps", 0), ("02", "arms", "everything", 1), ("01", "speed", "fps_10", 0),
             ("01", "legs", "wobble", 0), ("02", "correct", "fps_15", 1), ("01", "correct", "three_reps", 0)]
    args = []
    for seed, (body, ex, variant, r) in enumerate(cases):
        perf = perform(body, ex, VARIANTS[variant], seed=seed)
        tracker = PhaseTracker(refs[r], perf.keypoints[0], 1.0)
        live = np.array([tracker.update(k, float(s)).phase for k, s in zip(perf.keypoints, perf.stamps)])
        cut = slice(seed * 3, len(perf.keypoints) - seed * 5)
        stamps = perf.stamps[cut].copy()
        if seed == 3:
            stamps[20:] += 2.0  # a gap beyond the longest move
        args.append((refs[r], perf.keypoints[cut], perf.keypoints[0], stamps, 1.0 + 0.02 * seed, live[cut]))
    args.append((refs[0], args[0][1][:1], args[0][2], args[0][3][:1], 1.0, args[0][5][:1]))  # a rep of one frame
    together = refine_many(*map(list, zip(*args)))
    for a, got in zip(args, together):
        assert np.array_equal(got, refine(*a))
