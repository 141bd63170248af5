"""Real clips under what unseen recordings bring: spurious low-confidence joints, swapped sides, a mirrored video.

For the CDC home, gym and UI-PRMD s01 clips a model is trained on rep 1 (as ``coach feedback``
does) and scores rep 1 with its 10 standing frames before it:

- with spurious joints (DERIVED, ``tests.real_data.spurious_joints``): 10/20/30 % of the frames
  carrying 1/2/3 joints displaced up to 40 px at confidence 0.05-0.25, three draws per level; the
  most joints flagged per level, with the joints used as seen (``min_confidence`` 0) and dropped
  below the default floor. Wanted: at most 1 at every level;
- with left and right swapped for a few frames (DERIVED, ``tests.real_data.swapped_sides``): bursts
  of 1-3 frames covering 10/20 % of the frames, the legs, the legs and arms, or every group, three
  draws each; the most joints flagged (10-13 with the legs at 10 % before ``gwr.swaps``). Wanted:
  at most 1;
- mirrored (DERIVED, ``tests.real_data.mirrored_video``), with and without the trajectory's mirror
  image; reps found and joints flagged. Wanted: 1 rep, at most 1 joint.

JSON in ``bench/results/real_robustness.json``.
"""
from __future__ import annotations

import itertools
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controller.commands.train import train_model  # noqa: E402
from gwr.params import GWRParams  # noqa: E402
from tests.real_data import load, mirrored_video, spurious_joints, swapped_sides  # noqa: E402

import clip_rows  # noqa: E402  (bench/, beside this script)

RESULTS = Path(__file__).parent / "results" / "real_robustness.json"
CLIPS = ("cdc_half_squat_home", "fitnessscape_back_squat_gym", "uiprmd_deep_squat_s01")
LEAD_IN = 10
LEVELS = list(itertools.product((0.1, 0.2, 0.3), (1, 2, 3)))
DRAWS = 3
SWAPS = list(itertools.product((0.1, 0.2), (("legs",), ("legs", "arms"), ("hips", "legs", "shoulders", "arms", "face"))))


def measure(name: str) -> dict[str, Any]:
    clip = load(name)
    attempt = clip.rep_keypoints(1, lead_in=LEAD_IN)
    stamps = np.arange(len(attempt)) / clip.fps
    row: dict[str, Any] = {"clip": name}
    for label, floor in (("as_seen", 0.0), ("dropped", GWRParams().min_confidence)):
        model = train_model(clip.rep_keypoints(1), GWRParams(min_confidence=floor), fps=clip.fps)
        row[label] = {f"{int(share * 100)}%x{n}": max(
            len(model.score(spurious_joints(attempt, share, n, seed=s), stamps=stamps).flagged) for s in range(DRAWS))
            for share, n in LEVELS}
    model = train_model(clip.rep_keypoints(1), GWRParams(), fps=clip.fps)
    row["swapped_sides"] = {f"{int(share * 100)}%x{'+'.join(groups)}": max(
        len(model.score(swapped_sides(attempt, share, groups, seed=s)[0], stamps=stamps).flagged) for s in range(DRAWS))
        for share, groups in SWAPS}
    for label, mirror in (("mirrored_video_without", False), ("mirrored_video_with", True)):
        score = model.score(mirrored_video(attempt), stamps=stamps, mirror=mirror)
        row[label] = {"reps": len(score.reps), "flagged": len(score.flagged), "mirrored": score.mirrored}
    row["ok"] = bool(max(row["dropped"].values()) <= 1 and max(row["swapped_sides"].values()) <= 1 and row["mirrored_video_with"]["reps"] == 1
                     and row["mirrored_video_with"]["flagged"] <= 1)
    return row


def _line(r: dict[str, Any]) -> str:
    return (f"{r['clip']:<30} spurious joints, most flagged: as seen {max(r['as_seen'].values())}, "
            f"dropped {max(r['dropped'].values())}; swapped sides {max(r['swapped_sides'].values())}; mirrored video: without {r['mirrored_video_without']}, "
            f"with {r['mirrored_video_with']}")


def main(argv: list[str] | None = None) -> int:
    return clip_rows.run(__doc__, RESULTS, lambda: [measure(name) for name in CLIPS], _line, argv)


if __name__ == "__main__":
    raise SystemExit(main())
