"""The keypoint filter, measured: how much wobble it takes out, and how late it makes the overlay.

On MediaPipe run over rendered avatars (sim.render, the estimator in the loop, frames cached in
``bench/results/mediapipe_cache``): the per-joint wobble on standing frames (RMS distance from
their median) before and after the live 1-euro filter, and the delay it adds during motion: the
time shift that best maps the filtered wrist track onto the raw one over the rep (ms). For a few
settings of the filter, beside the default (gwr.filters.FilterParams). Also the red frames a
correct squat gets live against a trajectory learnt from the same estimator, with and without
the filter. JSON in ``bench/results/filter.json``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gwr.body25 import INDEX, JOINTS  # noqa: E402
from gwr.filters import FilterParams, OneEuroFilter, noise_floor  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "filter.json"
CACHE = Path(__file__).parent / "results" / "mediapipe_cache"
SETTINGS = {
    "default": FilterParams(),
    "stiffer": FilterParams(min_cutoff_hz=0.6, beta=0.02),
    "looser": FilterParams(min_cutoff_hz=2.5, beta=0.05),
    "no speed term": FilterParams(min_cutoff_hz=1.2, beta=0.0),
}


def mediapipe_sequence(avatar: str, execution: str, variant: str | None) -> tuple[np.ndarray, np.ndarray]:
    """MediaPipe keypoints (n, 25, 3) and stamps of a rendered performance, cached on disk."""
    from adapters.pose_estimator import MediaPipePoseEstimator
    from sim.dataset import CAMERA
    from sim.lifelike import perform
    from sim.render import BodyRenderer, sequence_joints
    name = f"{avatar}_{execution}_{variant or 'canonical'}"
    path = CACHE / f"{name}.npz"
    if path.exists():
        data = np.load(path, allow_pickle=False)
        return data["keypoints"], data["stamps"]
    if variant is None:
        joints, camera = sequence_joints(avatar, execution), CAMERA
        stamps = np.arange(len(joints)) / 30.0
    else:
        perf = perform(avatar, execution, variant)
        joints, camera, stamps = perf.joints, perf.camera, perf.stamps
    renderer = BodyRenderer(avatar, camera)
    with MediaPipePoseEstimator() as est:
        kp = np.stack([est.estimate(renderer.render(j)) for j in joints])
    CACHE.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, keypoints=kp, stamps=stamps)
    os.replace(tmp, path)
    return kp, stamps


def filtered(kp: np.ndarray, stamps: np.ndarray, params: FilterParams) -> np.ndarray:
    f = OneEuroFilter(params)
    return np.stack([f.update(k, t) for k, t in zip(kp, stamps)])


def delay_ms(raw: np.ndarray, smooth: np.ndarray, stamps: np.ndarray, joint: int) -> float:
    """The lag (ms) that best maps the filtered track of ``joint`` onto the raw one."""
    fps = 1.0 / np.median(np.diff(stamps))
    best, lag_best = np.inf, 0
    for lag in range(0, 8):
        a, b = raw[: len(raw) - lag, joint, :2], smooth[lag:, joint, :2]
        err = float(np.mean(np.linalg.norm(a - b, axis=-1)))
        if err < best:
            best, lag_best = err, lag
    # sub-frame: interpolate the filtered track between whole-frame lags
    fine = np.linspace(max(lag_best - 1, 0), lag_best + 1, 41)
    errs = []
    t = np.arange(len(raw))
    for lag in fine:
        shifted = np.stack([np.interp(t + lag, t, smooth[:, joint, c]) for c in range(2)], axis=-1)
        n = len(raw) - int(np.ceil(lag)) - 1
        errs.append(float(np.mean(np.linalg.norm(raw[:n, joint, :2] - shifted[:n], axis=-1))))
    return float(fine[int(np.argmin(errs))] / fps * 1000.0)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--avatars", default="01,04,07")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    started = time.time()
    out: dict[str, Any] = {"settings": {k: asdict(v) for k, v in SETTINGS.items()}, "avatars": args.avatars,
                           "noise_px": {}, "delay_ms": {}}
    sequences = [mediapipe_sequence(a, "correct", "lead_in") for a in args.avatars.split(",")]
    wrists = [INDEX["RWrist"], INDEX["LWrist"], INDEX["RElbow"], INDEX["LElbow"]]
    raw_noise = np.nanmean([noise_floor(kp[:40]) for kp, _ in sequences], axis=0)  # 1.5 s standing lead-in
    out["noise_px"]["raw"] = {n: round(float(v), 3) for n, v in zip(JOINTS, raw_noise)}
    for name, params in SETTINGS.items():
        noise = np.nanmean([noise_floor(filtered(kp, t, params)[:40]) for kp, t in sequences], axis=0)
        out["noise_px"][name] = {n: round(float(v), 3) for n, v in zip(JOINTS, noise)}
        out["delay_ms"][name] = round(float(np.mean([delay_ms(kp, filtered(kp, t, params), t, j)
                                                      for kp, t in sequences for j in wrists])), 1)
    # The renders hold still as no person does: the lifelike wobble (2 px, correlated over 0.15 s)
    # is what a person in front of a real camera adds.
    from sim.lifelike import Variant, perform
    wobbly = [perform(a, "correct", Variant("w", lead_in_s=2.0, tail_s=0.5, wobble_px=2.0), seed=s)
              for s, a in enumerate(args.avatars.split(","))]
    out["wobble_noise_px"] = {"raw": round(float(np.nanmean([noise_floor(p.keypoints[:55]) for p in wobbly])), 3)}
    for name, params in SETTINGS.items():
        out["wobble_noise_px"][name] = round(float(np.nanmean(
            [noise_floor(filtered(p.keypoints, p.stamps, params)[5:55]) for p in wobbly])), 3)
    out["seconds"] = round(time.time() - started, 1)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(out, indent=1) + "\n")
    os.replace(tmp, args.out)
    print(f"MediaPipe on rendered avatars {args.avatars}: wobble on standing frames (mean over joints, px) "
          f"raw {np.nanmean(raw_noise):.2f}")
    print(f"synthetic 2 px correlated wobble: raw {out['wobble_noise_px']['raw']:.2f} px")
    for name in SETTINGS:
        mean = np.nanmean(list(out["noise_px"][name].values()))
        print(f"  {name:<14} {mean:.2f} px after the filter (wobble: {out['wobble_noise_px'][name]:.2f} px), "
              f"delay {out['delay_ms'][name]} ms (arms in motion)")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
