"""The real recordings in tests/data/real: the data itself, and what the current feedback makes of it.

The data checks hold the annotations to the frames (each rep goes from standing down and back up,
nothing between the reps looks like a rep), the keypoints to the video (``coach pose`` on the
shipped video gives the shipped keypoints) or, for the motion-capture clips, to the marker files
shipped beside them (``tests/uiprmd.py`` makes the same keypoints again), and every clip to a
recorded source and licence.

The current ``coach feedback`` and ``coach record`` are run on the clips; the issues' targets
(``tests/real_targets.py``) that the clips can check are asserted here.
"""
from __future__ import annotations

import hashlib
import itertools
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from adapters.openpose import read_sequence
from adapters.pose_estimator import mediapipe_available
from controller.cli import main
from gwr.body25 import JOINTS, N_JOINTS
from sim.lifelike import perform
from tests import real_data, real_targets, uiprmd
from tests.real_data import ROOT, clip_names, every_other_frame, faster, load
from tests.real_targets import GYM_1REP, HOME, LEAD_IN, feedback

CLIPS = clip_names()
VIDEO_CLIPS = [name for name in CLIPS if load(name).annotations["video"]]
MOCAP_CLIPS = [name for name in CLIPS if "derived_from" in load(name).annotations]
LICENCE_WORDS = {"public-domain-us-gov": "public domain", "CC-BY-3.0": "Creative Commons Attribution 3.0",
                 "ODC-PDDL-1.0": "public domain (Open Data Commons Public Domain Dedication and License v1.0"}
STANDING_SHARE = 0.25  # of a clip's deepest hip excursion: at most this far down is still standing
BOTTOM_SHARE = 0.8  # the annotated bottom lies within this share of the rep's own deepest point


def test_the_clips_are_there() -> None:
    assert {"cdc_half_squat_home", "fitnessscape_back_squat_gym", "fitnessscape_back_squat_gym_1rep"} <= set(CLIPS)


def test_the_index_lists_exactly_the_clips_with_their_licences() -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    listed = set(re.findall(r"\[`([a-z0-9_]+)`\]\(\1/SOURCE\.md\)", readme))
    assert listed == set(CLIPS)
    assert "MIT" in readme


@pytest.mark.parametrize("name", CLIPS)
def test_each_clip_names_its_source_licence_and_changes(name: str) -> None:
    clip = load(name)
    source = (clip.directory / "SOURCE.md").read_text(encoding="utf-8")
    licence = LICENCE_WORDS[clip.annotations["licence"]]
    first_lines = "\n".join(source.splitlines()[:6])
    assert f"**Licence: {licence}" in first_lines, f"{name}: SOURCE.md must open with its licence ({licence})"
    assert re.search(r"\b[0-9a-f]{40}\b", source), f"{name}: SOURCE.md must name the commit the copy came from"
    assert clip.annotations.get("source_url", "commons.wikimedia.org/wiki/File:") in source
    assert "## What we changed" in source
    for rep in clip.reps:  # the annotation table in words matches the machine-readable one
        assert f"{rep.start}-{rep.end}" in source


@pytest.mark.parametrize("name", CLIPS)
def test_keypoints_are_openpose_body25_in_the_coach_frame(name: str) -> None:
    clip = load(name)
    a = clip.annotations
    seq = read_sequence(clip.keypoint_dir)
    assert len(seq) == a["frames"] == len(clip.keypoints)
    assert seq.frames == list(range(a["frames"]))
    assert all(p.name.startswith(f"{name}_") for p in seq.files)
    assert seq.keypoints.shape == (a["frames"], N_JOINTS, 3)
    width, height = a["keypoint_frame"]
    found = seq.keypoints[..., 2] > 0
    assert (seq.keypoints[..., 0][found] >= 0).all() and (seq.keypoints[..., 0][found] <= width).all()
    assert (seq.keypoints[..., 1][found] >= 0).all() and (seq.keypoints[..., 1][found] <= height).all()
    assert (seq.keypoints[..., 2] <= 1).all()
    assert (seq.n_people <= 1).all()  # one person in these clips


@pytest.mark.parametrize("name", VIDEO_CLIPS)
def test_the_video_is_the_one_the_keypoints_were_made_from(name: str) -> None:
    clip = load(name)
    a = clip.annotations
    assert hashlib.sha256(clip.video.read_bytes()).hexdigest() == a["video_sha256"]
    assert clip.video.stat().st_size < 2 * 2**20
    capture = cv2.VideoCapture(str(clip.video))
    try:
        assert capture.isOpened()
        size = [int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)), int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))]
        fps = capture.get(cv2.CAP_PROP_FPS)
        count = 0
        while capture.read()[0]:
            count += 1
    finally:
        capture.release()
    assert size == a["video_size"] and size[0] <= 480 and size[1] <= 320
    assert fps == pytest.approx(a["fps"], rel=1e-4)
    assert count == a["frames"]


def test_the_motion_capture_clips_are_there_and_carry_no_video() -> None:
    assert {"uiprmd_deep_squat_s01", "uiprmd_deep_squat_s02", "uiprmd_deep_squat_s02_incorrect",
            "uiprmd_deep_squat_s03", "uiprmd_deep_squat_s03_incorrect"} <= set(MOCAP_CLIPS)
    assert not set(MOCAP_CLIPS) & set(VIDEO_CLIPS) and set(MOCAP_CLIPS) | set(VIDEO_CLIPS) == set(CLIPS)


@pytest.mark.parametrize("name", MOCAP_CLIPS)
def test_the_marker_files_are_the_recorded_copies(name: str) -> None:
    clip = load(name)
    derived = clip.annotations["derived_from"]
    shipped = sorted(p.name for p in (clip.directory / uiprmd.SOURCE_DIR).iterdir())
    assert shipped == sorted(derived["files"]) == sorted(h["file"] for h in derived["file_hashes"])
    for h in derived["file_hashes"]:
        data = (clip.directory / uiprmd.SOURCE_DIR / h["file"]).read_bytes()
        assert hashlib.sha256(data).hexdigest() == h["sha256"]
        assert hashlib.sha1(b"blob %d\0" % len(data) + data).hexdigest() == h["git_blob"]  # the copy's own bytes
        assert h["copy_path"].endswith(h["file"])
    assert re.fullmatch(r"[0-9a-f]{40}", derived["copy"]["commit"])
    assert derived["copy"]["commit"] in (clip.directory / "SOURCE.md").read_text(encoding="utf-8")


@pytest.mark.parametrize("name", MOCAP_CLIPS)
def test_the_keypoints_are_the_ones_made_from_the_shipped_markers(name: str) -> None:
    clip = load(name)
    made = uiprmd.build(clip.directory)
    assert made.shape == clip.keypoints.shape
    assert np.abs(made - clip.keypoints).max() < 1e-9
    assert clip.fps == uiprmd.FPS
    seen = clip.keypoints[..., 2] == 1  # confidence 1 in the frame; 0, 0, 0 where a joint leaves it
    assert (seen | (clip.keypoints == 0).all(axis=-1)).all()
    # only subject 5's raised hands leave the frame (above its top edge, standing), in a few frames
    out = {JOINTS[j] for j in np.nonzero(~seen)[1]}
    assert out <= ({"LWrist", "RWrist"} if name.startswith("uiprmd_deep_squat_s05") else set())
    assert (~seen).any(axis=1).mean() < 0.5


def test_consecutive_marker_files_join_without_a_gap() -> None:
    """Each repetition file starts on the frame the previous one ended on (the join drops it)."""
    for name in MOCAP_CLIPS:
        clip = load(name)
        files = [uiprmd.read_markers(clip.directory / uiprmd.SOURCE_DIR / f)
                 for f in clip.annotations["derived_from"]["files"]]
        for before, after in itertools.pairwise(files):
            assert np.abs(before[-1] - after[0]).max() < 0.002  # metres
        assert len(uiprmd.join_reps(files)) == sum(len(f) for f in files) - (len(files) - 1)


def test_the_markers_become_a_standing_person_facing_the_camera() -> None:
    """Frame 0 of the first clip in the coach's world frame: upright, left on +x, feet on the floor."""
    clip = load("uiprmd_deep_squat_s01")
    files = clip.annotations["derived_from"]["files"]
    markers = uiprmd.join_reps([uiprmd.read_markers(clip.directory / uiprmd.SOURCE_DIR / f) for f in files])
    world = uiprmd.to_camera_world(uiprmd.body25_world(markers[:20]))[0]
    j = {name: world[i] for i, name in enumerate(JOINTS)}
    assert j["LHip"][0] > j["RHip"][0] and j["LShoulder"][0] > j["RShoulder"][0] and j["LAnkle"][0] > j["RAnkle"][0]
    assert j["Nose"][2] > j["Neck"][2] and j["LBigToe"][2] > j["LHeel"][2]  # facing +z, the camera
    assert 0.8 < j["MidHip"][1] < 1.0 and 1.3 < j["Neck"][1] < 1.5 and abs(j["LHeel"][1]) < 0.1
    assert 0.15 < j["LHip"][0] - j["RHip"][0] < 0.25  # a hip width, metres
    assert np.hypot(*world[:, [0, 2]].mean(axis=0)) < 0.15  # standing on the origin


@pytest.mark.parametrize("name", CLIPS)
def test_reps_are_ordered_inside_the_clip_and_the_person_is_seen_throughout(name: str) -> None:
    clip = load(name)
    assert clip.reps and [r.index for r in clip.reps] == list(range(1, len(clip.reps) + 1))
    previous_end = -1
    for rep in clip.reps:
        assert previous_end < rep.start < rep.bottom[0] <= rep.bottom[1] < rep.end < len(clip.keypoints)
        assert rep.start >= LEAD_IN and not clip.missing[rep.start - LEAD_IN:rep.end + 1].any()
        assert rep.label == ("incorrect" if name.endswith("_incorrect") else "correct")
        previous_end = rep.end
    for segment in clip.annotations["segments"]:
        assert 0 <= segment["start"] <= segment["end"] < len(clip.keypoints) and segment["what"]


def _excursion(name: str) -> tuple[np.ndarray, float]:
    """How far the mid hip is below its standing height per frame (px), and the clip's deepest."""
    clip = load(name)
    hip = clip.hip_height()
    outside = np.ones(len(hip), dtype=bool)
    for rep in clip.reps:
        outside[rep.start:rep.end + 1] = False
    standing = float(np.nanmedian(hip[outside]))
    down = hip - standing
    return down, float(np.nanmax(down))


@pytest.mark.parametrize("name", CLIPS)
def test_each_annotated_rep_goes_from_standing_down_and_back_up(name: str) -> None:
    clip = load(name)
    down, deepest = _excursion(name)
    height = np.ptp(clip.keypoints[clip.reps[0].start, :, 1][clip.keypoints[clip.reps[0].start, :, 2] > 0])
    assert deepest > 0.1 * height  # a squat, not a sway
    for rep in clip.reps:
        for edge in (rep.start - 1, rep.start, rep.end, rep.end + 1):
            assert down[edge] < STANDING_SHARE * deepest, f"{name} rep {rep.index}: not standing at frame {edge}"
        own = np.nanmax(down[rep.start:rep.end + 1])
        assert own > 0.6 * deepest, f"{name} rep {rep.index} is much shallower than the others"
        bottom = down[rep.bottom[0]:rep.bottom[1] + 1]
        assert (bottom >= BOTTOM_SHARE * own).all(), f"{name} rep {rep.index}: the bottom is not where annotated"
        assert int(np.nanargmax(down[rep.start:rep.end + 1])) + rep.start in range(rep.bottom[0], rep.bottom[1] + 1)


@pytest.mark.parametrize("name", CLIPS)
def test_nothing_between_the_annotated_reps_looks_like_a_rep(name: str) -> None:
    clip = load(name)
    down, deepest = _excursion(name)
    inside = np.zeros(len(down), dtype=bool)
    for rep in clip.reps:
        inside[rep.start:rep.end + 1] = True
    outside = down[~inside & ~np.isnan(down)]
    assert outside.max() < 0.5 * deepest, f"{name}: an unannotated excursion of {outside.max():.0f} px"


def test_the_one_rep_gym_clip_is_the_start_of_the_gym_clip() -> None:
    whole, cut = load("fitnessscape_back_squat_gym"), load("fitnessscape_back_squat_gym_1rep")
    assert [(r.start, r.end) for r in cut.reps] == [(r.start, r.end) for r in whole.reps[:1]]
    n = len(cut.keypoints)
    assert np.abs(cut.keypoints[:, :, :2] - whole.keypoints[:n, :, :2]).mean() < 1.0


def test_every_other_frame_halves_a_rep() -> None:
    rep = load("cdc_half_squat_home").rep_keypoints(2)
    fast = every_other_frame(rep)
    assert len(fast) == (len(rep) + 1) // 2 and np.array_equal(fast[1], rep[2])


@pytest.mark.skipif(not mediapipe_available(), reason="mediapipe ([camera] extra) not installed")
def test_coach_pose_on_the_shipped_video_gives_the_shipped_keypoints(tmp_path: Path) -> None:
    clip = load("fitnessscape_back_squat_gym_1rep")
    out = tmp_path / "pose"
    assert main(["pose", str(clip.video), "--out", str(out), "--prefix", clip.name]) == 0
    fresh = read_sequence(out)
    assert [p.name for p in fresh.files] == [p.name for p in read_sequence(clip.keypoint_dir).files]
    both = (fresh.keypoints[..., 2] > 0) & (clip.keypoints[..., 2] > 0)
    assert both.mean() > 0.95
    assert np.abs(fresh.keypoints[..., :2] - clip.keypoints[..., :2])[both].mean() < 1.0


# ------------------------------------------------------------------ issue 10's targets on them
CLIPS_WITH_REPS = ("cdc_half_squat_home", "fitnessscape_back_squat_gym")


@pytest.mark.parametrize("name", CLIPS_WITH_REPS)
def test_a_persons_own_rep_after_a_lead_in_flags_at_most_one_joint(name: str) -> None:
    result = real_targets.check_own_rep_after_lead_in(name)
    assert result.passed, result.detail
    [rep] = result.data["reps"]
    assert rep["tempo"] == pytest.approx(1.0, abs=0.05) and rep["too_fast"] is False


@pytest.mark.parametrize("name", CLIPS_WITH_REPS)
def test_the_same_persons_rep_twice_as_fast_is_reported_faster(name: str) -> None:
    """Rep 2 at twice its speed (DERIVED: every second frame) against rep 1; at its own speed too."""
    result = real_targets.check_faster_rep_reported_faster(name)
    assert result.passed, result.detail
    assert result.data["tempo_fast"] == pytest.approx(2 * result.data["tempo"], rel=0.1)


TEMPO_CLIPS = (*CLIPS_WITH_REPS, real_targets.MOCAP_S01, real_targets.MOCAP_S02, real_targets.MOCAP_S03)


@pytest.mark.parametrize("rep", [1, 2])
@pytest.mark.parametrize("name", TEMPO_CLIPS)
def test_a_persons_own_rep_reads_the_same_tempo_with_standing_after_it_and_too_fast_at_1_6x(name: str,
                                                                                          rep: int) -> None:
    """The rep against itself as the reference, with the recording's 10 standing frames before it
    and none or 10 after: tempo 1.0 within 5 %, at most one joint flagged; the same rep 1.6 times
    as fast (DERIVED: resampled in time) too fast, twice as fast faster still. The reference is cut
    at the annotated start, a few per cent into the way down, as a demonstration's rep is."""
    clip = load(name)
    reference = clip.rep_keypoints(rep)
    for tail in (0, 10):
        own = feedback(reference, clip.rep_keypoints(rep, lead_in=LEAD_IN, tail=tail))
        assert len(own["reps"]) == 1 and len(own["flagged"]) <= real_targets.MAX_FLAGGED, real_targets._rep_summary(own)
        assert own["reps"][0]["tempo"] == pytest.approx(1.0, abs=0.05) and own["reps"][0]["too_fast"] is False
    attempt = clip.rep_keypoints(rep, lead_in=LEAD_IN, tail=10)
    fast, faster_still = (feedback(reference, faster(attempt, f))["reps"] for f in (1.6, 2.0))
    assert len(fast) == 1 and fast[0]["too_fast"] is True, fast
    assert len(faster_still) == 1 and faster_still[0]["tempo"] > fast[0]["tempo"], faster_still


@pytest.mark.parametrize("unseen", [("LBigToe", "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel"),
                                    ("LBigToe", "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel", "LAnkle",
                                     "RAnkle")], ids=["no toes or heels", "no feet"])
@pytest.mark.parametrize("name", [*CLIPS_WITH_REPS, real_targets.MOCAP_S01])
def test_a_persons_own_rep_framed_without_their_feet_flags_nothing(name: str, unseen: tuple[str, ...]) -> None:
    """The same rep with the foot points unseen in every frame (a camera framing from the ankles
    up, an estimator that misses them): one rep, nothing flagged, the tempo unchanged."""
    clip = load(name)
    attempt = clip.rep_keypoints(1, lead_in=LEAD_IN)
    attempt[:, [JOINTS.index(j) for j in unseen], 2] = 0.0
    result = feedback(clip.rep_keypoints(1), attempt)
    assert result["flagged"] == [] and len(result["reps"]) == 1, real_targets._rep_summary(result)
    assert result["reps"][0]["tempo"] == pytest.approx(1.0, abs=0.06)


@pytest.mark.parametrize("shift", [(60.0, 0.0), (-45.0, 25.0)], ids=["60 px right", "45 px left, 25 px down"])
@pytest.mark.parametrize("name", [*CLIPS_WITH_REPS, real_targets.MOCAP_S01])
def test_a_persons_own_rep_recorded_elsewhere_in_the_frame_flags_nothing(name: str, shift: tuple) -> None:
    """A recording has no positioning check: the same rep where the person stands farther along the
    frame than the reference did gives the same verdict (nothing flagged, the same rep and tempo)."""
    clip = load(name)
    attempt = clip.rep_keypoints(1, lead_in=LEAD_IN)
    moved = attempt.copy()
    moved[..., :2] += np.where(moved[..., 2:] > 0, shift, 0.0)
    here, there = feedback(clip.rep_keypoints(1), attempt), feedback(clip.rep_keypoints(1), moved)
    assert there["flagged"] == [] and len(there["reps"]) == 1, real_targets._rep_summary(there)
    assert there["reps"][0]["tempo"] == pytest.approx(here["reps"][0]["tempo"], abs=0.02)


def _resized(poses: np.ndarray, factor: float) -> np.ndarray:
    """Poses as a camera of ``factor`` times the resolution sees them (coordinates times factor)."""
    out = poses.copy()
    out[..., :2] *= factor
    return out


@pytest.mark.parametrize("factor", [0.5, 2.25], ids=["half the size", "a 1080p camera's size"])
@pytest.mark.parametrize("name", [*CLIPS_WITH_REPS, real_targets.MOCAP_S01])
def test_a_persons_own_rep_recorded_at_another_resolution_flags_nothing(name: str, factor: float) -> None:
    """A recording's keypoints are in the pixels of the camera that made it (real OpenPose JSON of a
    1080p video; a person half as far away): the same rep at half or 2.25 times the size gives the
    same verdict, and the same rep twice as fast at that size is reported faster. (At 2.25 times
    the keypoints leave the coach's frame and `coach feedback` fits them into it first:
    tests/test_coach_frame.py; at half, the recording is sized to the trajectory.)"""
    clip = load(name)
    attempt = clip.rep_keypoints(1, lead_in=LEAD_IN)
    here = feedback(clip.rep_keypoints(1), attempt)
    there = feedback(clip.rep_keypoints(1), _resized(attempt, factor))
    assert there["flagged"] == [] and len(there["reps"]) == 1, real_targets._rep_summary(there)
    assert there["reps"][0]["tempo"] == pytest.approx(here["reps"][0]["tempo"], abs=0.02)
    fast = feedback(clip.rep_keypoints(1), _resized(every_other_frame(attempt), factor))
    assert len(fast["reps"]) == 1 and fast["reps"][0]["tempo"] >= real_targets.FASTER_TEMPO, \
        real_targets._rep_summary(fast)


@pytest.mark.parametrize("name", list(real_targets.MOCAP_LEAN))
def test_a_forward_lean_recorded_at_twice_the_size_still_flags_the_torso_or_the_hips(name: str) -> None:
    """Sizing a recording to the reference takes off how large the person is, not how they move."""
    reference = load(name).rep_keypoints(1)
    lean = load(real_targets.MOCAP_LEAN[name]).rep_keypoints(1, lead_in=LEAD_IN, tail=LEAD_IN)
    result = feedback(reference, _resized(lean, 2.0))
    assert len(result["reps"]) == 1, real_targets._rep_summary(result)
    assert set(real_targets.TORSO_OR_HIPS) & set(result["flagged"]), real_targets._rep_summary(result)


@pytest.mark.parametrize("name", CLIPS_WITH_REPS)
def test_every_complete_rep_of_a_real_recording_is_found_where_it_was_annotated(name: str) -> None:
    result = real_targets.check_reps_counted(name)
    assert result.passed, result.detail
    clip = load(name)
    for (start, end), rep in zip(result.data["found"], clip.reps):
        # the tracker's rep runs from leaving 10 % of the way to coming back within 10 % of standing
        assert rep.start <= start <= rep.start + 0.15 * rep.n_frames
        assert rep.end - 0.15 * rep.n_frames <= end <= rep.end + 2


def test_the_scored_rep_is_the_reference_rep_itself_frame_for_frame() -> None:
    clip = load("cdc_half_squat_home")
    reference = clip.rep_keypoints(1)
    result = feedback(reference, reference)
    assert result["flagged"] == [] and len(result["reps"]) == 1
    assert len(result["frames"]) == len(reference) and list(result["joints"]) == list(JOINTS)


@pytest.mark.parametrize("flat", [False, True], ids=["trunk plane", "flat"])
@pytest.mark.parametrize("name", CLIPS_WITH_REPS)
def test_a_visible_forward_lean_flags_the_torso_and_is_the_dominant_issue(name: str, flat: bool) -> None:
    """Rep 1 leaning forward 30 degrees more at the bottom (DERIVED: tests.real_data.forward_lean),
    against rep 1: the torso is flagged and named, the legs are not; without the lean it is clean."""
    result = real_targets.check_forward_lean(name, flat=flat)
    assert result.passed, result.detail
    assert {"Neck", "RShoulder", "LShoulder"} <= set(result.data["flagged"]), result.detail
    assert not {"RKnee", "LKnee", "RAnkle", "LAnkle"} & set(result.data["flagged"]), result.detail
    assert result.data["dominant"] == ["upper body"], result.detail
    [rep] = result.data["reps"]
    assert rep["tempo"] == pytest.approx(1.0, abs=0.05)  # the lean does not drag the phase


@pytest.mark.parametrize("name", CLIPS_WITH_REPS)
def test_a_visible_forward_lean_is_flagged_against_the_persons_coach_record_demonstration(name: str) -> None:
    """The reference their ``coach record`` demonstration, the lean DERIVED: the torso flagged; the
    same rep without the lean clean, and one rep found in each."""
    result = real_targets.check_forward_lean_against_demonstration(name)
    assert result.passed, result.detail
    assert {"Neck", "RShoulder", "LShoulder"} <= set(result.data["flagged"]), result.detail


@pytest.mark.parametrize("name", CLIPS_WITH_REPS)
def test_the_derived_lean_moves_only_the_upper_body_and_grows_with_depth(name: str) -> None:
    clip = load(name)
    rep = clip.rep_keypoints(1, lead_in=LEAD_IN)
    standing = np.median(rep[:LEAD_IN], axis=0)
    view, lean = real_data.measured_view(rep, standing), real_data.forward_lean
    assert lean(rep, 0.0, view) == pytest.approx(rep)
    flat, plane = lean(rep, 30.0, view, flat=True), lean(rep, 30.0, view)
    lower = [j for j in range(N_JOINTS) if j not in real_data.UPPER_BODY]
    assert np.array_equal(plane[:, lower], rep[:, lower]) and np.array_equal(plane[..., 2], rep[..., 2])
    bottom = int(np.argmax(real_data.squat_depth(rep, standing)))
    neck, hip = JOINTS.index("Neck"), JOINTS.index("MidHip")
    height = rep[bottom, hip, 1] - rep[bottom, neck, 1]
    assert rep[bottom, hip, 1] - flat[bottom, neck, 1] == pytest.approx(height * np.cos(np.radians(30)), rel=1e-6)
    assert rep[bottom, hip, 1] - plane[bottom, neck, 1] < 0.8 * height  # a trunk already leaning loses height faster
    assert np.abs(plane[:LEAD_IN, :, :2] - rep[:LEAD_IN, :, :2]).max() < 1.0  # standing: (almost) no lean


def test_the_derived_lean_moves_the_neck_as_a_camera_sees_a_simulated_body_lean() -> None:
    """The projection model against a real 3D lean: sim.lifelike's avatar with its trunk pitched
    20 degrees more at the bottom, seen by the simulated pinhole camera from the front."""
    upright = perform("01", "correct", "lead_in", seed=3)
    leaning = perform("01", "correct", "lead_in", seed=3, lean_deg=20.0).keypoints
    standing = np.median(upright.keypoints[:LEAD_IN], axis=0)
    view = real_data.measured_view(upright.keypoints, standing)
    neck = JOINTS.index("Neck")
    bottom = int(np.argmax(real_data.squat_depth(upright.keypoints, standing)))
    seen = np.linalg.norm(leaning[bottom, neck, :2] - upright.keypoints[bottom, neck, :2])
    for flat, (low, high) in ((False, (0.9, 1.1)), (True, (0.0, 0.25))):
        derived = real_data.forward_lean(upright.keypoints, 20.0, view, standing=standing, flat=flat)
        moved = np.linalg.norm(derived[bottom, neck, :2] - upright.keypoints[bottom, neck, :2])
        assert low * seen <= moved <= high * seen, (flat, moved, seen)


# ------------------------------------------------------------------ issue 12's targets on them
@pytest.mark.skipif(not mediapipe_available(), reason="mediapipe ([camera] extra) not installed")
@pytest.mark.parametrize("check", [real_targets.check_record_home_video, real_targets.check_record_gym_one_rep])
def test_coach_record_finds_every_complete_rep_of_a_real_video_and_no_other(check) -> None:
    result = check()
    assert result.passed, result.detail
    clip = load(HOME if check is real_targets.check_record_home_video else GYM_1REP)
    for (start, end), rep in zip(result.data["spans"], clip.reps):
        # from leaving 10 % of the way down to coming back within 10 % of the standing level around it
        assert rep.start - 2 <= start <= rep.start + 0.15 * rep.n_frames
        assert rep.end - 0.15 * rep.n_frames <= end <= rep.end + 0.1 * rep.n_frames
    assert result.data["result"]["rep_used"]["start_frame"] in [s for s, _ in result.data["spans"]]


# ------------------------------------------------------------------ the motion-capture clips (no video)
@pytest.mark.parametrize("name", [real_targets.MOCAP_S01, real_targets.MOCAP_S02, real_targets.MOCAP_S03])
def test_a_motion_capture_persons_own_rep_after_a_lead_in_flags_at_most_one_joint(name: str) -> None:
    result = real_targets.check_own_rep_after_lead_in(name)
    assert result.passed, result.detail
    [rep] = result.data["reps"]
    assert rep["too_fast"] is False


@pytest.mark.parametrize("name", [real_targets.MOCAP_S01, real_targets.MOCAP_S02, real_targets.MOCAP_S03])
def test_a_motion_capture_persons_next_rep_flags_at_most_one_joint(name: str) -> None:
    """Each subject's rep 2 against their rep 1 (subjects 2 and 3 flagged 2 and 12 joints while
    their standing pose, not their pose at the trajectory's first step, was the tracker's origin)."""
    result = real_targets.check_next_rep_after_lead_in(name)
    assert result.passed, result.detail


@pytest.mark.parametrize("name", [real_targets.MOCAP_S01, real_targets.MOCAP_S02, real_targets.MOCAP_S03])
def test_a_three_rep_recording_gives_three_reps_and_two_after_the_reference(name: str) -> None:
    result = real_targets.check_three_rep_recording(name)
    assert result.passed, result.detail
    for found, expected in zip(result.data["found"], result.data["expected"]):
        for (start, end), (a, b) in zip(found, expected):
            # each starts and ends within 15 % of the rep's length of its annotation (subject 1's rep 2
            # holds just short of the trajectory's end through the standing pause: its rest ends it)
            assert a <= start <= a + 0.15 * (b - a + 1) and b - 0.15 * (b - a + 1) <= end <= b + 2


@pytest.mark.parametrize("name", list(real_targets.MOCAP_LEAN))
def test_a_visible_forward_lean_flags_the_torso_or_the_hips(name: str) -> None:
    """The same person's leaning rep (10 standing frames before and after) against their correct rep 1."""
    result = real_targets.check_forward_lean_mocap(name)
    assert result.passed, result.detail
    assert len(result.data["reps"]) == 1


OTHER_SUBJECT_PAIRS = list(itertools.permutations(real_targets.MOCAP_SUBJECTS, 2))


def _pair_id(pair: tuple[str, str]) -> str:
    reference, subject = (name.rsplit("_", 1)[1] for name in pair)
    return f"{subject} on {reference}"


@pytest.mark.parametrize("rep", [1, 2], ids=["the baseline itself", "rep 2"])
@pytest.mark.parametrize("pair", OTHER_SUBJECT_PAIRS, ids=_pair_id)
def test_a_baseline_scored_on_its_own_subnodes_flags_nothing_and_finds_its_rep(pair: tuple[str, str],
                                                                              rep: int) -> None:
    """Another subject's rep 1 is the reference, the subject's rep 1 (after its lead-in) their baseline:
    the subnodes are made from that very recording, so it flags nothing (their rep 2 at most one
    joint), with its one rep where it is annotated. Subject 2 on subject 1 flagged 12 joints when the
    baseline's standing was the frame most like the other body's standing (mid-descent, frame 17),
    and subject 2 on subject 3 15 when one subnode stood for a bottom that moves 19 px as the path
    holds a step."""
    result = real_targets.check_baseline_on_its_own_subnodes(*pair, rep)
    assert result.passed, result.detail


@pytest.mark.parametrize("pair", [(r, s) for s in real_targets.MOCAP_LEAN for r in real_targets.MOCAP_SUBJECTS if r != s],
                         ids=_pair_id)
def test_a_visible_forward_lean_still_flags_the_torso_or_the_hips_on_the_persons_own_subnodes(
        pair: tuple[str, str]) -> None:
    result = real_targets.check_forward_lean_on_own_subnodes(*pair)
    assert result.passed, result.detail
