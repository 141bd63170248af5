"""Glass to glass: camera frame → MediaPipe pose → feedback over Zenoh → the tablet's JPEG with the joints drawn.

The live loop of ``coach run``, timed stage by stage at the camera's pace (``make bench``; not
part of ``make test``):

- the camera: frames of a rendered avatar squatting (``sim.render``, rendered beforehand: the
  camera's own cost is not the pipeline's), one due every 1/30 s;
- ``pose``: MediaPipe BlazePose (complexity 1, tracking) on the frame, mapped to BODY_25;
- ``feedback``: the pose put as JSON on ``coach/g2g/pose`` to ``coach serve`` in its own process
  and its feedback received back (the service's whole path and two hops on loopback);
- ``draw``: the overlay with each joint green or red (:func:`adapters.overlay.draw_overlay`);
- ``jpeg``: the frame encoded as the tablet sends it (quality 80, as ``TabletServer``).

A frame's glass-to-glass time runs from when the camera delivered it to when its JPEG is ready.
The loop takes the camera's newest frame each time round, as a live loop does: frames delivered
while it was busy are skipped (counted), never queued. Target (issue 14):
p50 ≤ 60 ms at 30 fps on this 2-core machine. Writes ``bench/results/glass.json``.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import zenoh

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from adapters.overlay import draw_overlay  # noqa: E402
from adapters.pose_estimator import MediaPipePoseEstimator, mediapipe_available  # noqa: E402
from bench_service import Service  # noqa: E402
from controller.commands.train import train_model  # noqa: E402
from gwr.params import GWRParams  # noqa: E402
from gwr.store import save_model  # noqa: E402
from sim.dataset import generate  # noqa: E402
from sim.render import render_sequence  # noqa: E402

JPEG_QUALITY = 80  # TabletServer's default


def stats_ms(values: list[float]) -> dict[str, float]:
    a = np.asarray(values) * 1e3
    return {"p50_ms": round(float(np.median(a)), 3), "p99_ms": round(float(np.percentile(a, 99)), 3),
            "mean_ms": round(float(a.mean()), 3)}


def run(service: Service, frames: list[np.ndarray], n: int, fps: float) -> dict[str, Any]:
    service.start("g2g")
    got = threading.Event()
    feedback: dict[int, dict[str, Any]] = {}

    def on_feedback(sample: zenoh.Sample) -> None:
        msg = json.loads(sample.payload.to_bytes())
        feedback[msg["seq"]] = msg
        got.set()

    sub = service.session.declare_subscriber("coach/g2g/feedback", on_feedback)
    pub = service.session.declare_publisher("coach/g2g/pose")
    stages: dict[str, list[float]] = {k: [] for k in ("wait", "pose", "feedback", "draw", "jpeg", "glass_to_glass")}
    missed = skipped = last = 0
    estimator = MediaPipePoseEstimator()
    try:
        t0 = time.perf_counter() + 0.5
        for i in range(1, n + 1):
            # the camera's newest frame (a live loop never works through a backlog: frames that
            # came while it was busy are skipped, and counted)
            newest = int((time.perf_counter() - t0) * fps)
            j = max(newest, last + 1)
            skipped += j - last - 1
            last = j
            due = t0 + j / fps
            now = time.perf_counter()
            if due > now:
                time.sleep(due - now)
            start = time.perf_counter()
            frame = frames[j % len(frames)]
            kp = estimator.estimate(frame)
            posed = time.perf_counter()
            got.clear()
            h, w = frame.shape[:2]
            pub.put(json.dumps({"seq": i, "stamp": due, "width": w, "height": h,
                                "keypoints": np.round(kp, 2).tolist()}))
            answered = got.wait(1.0)
            fed = time.perf_counter()
            msg = feedback.get(i)
            if not answered or msg is None:
                missed += 1
            overlay = draw_overlay(frame, kp, msg["joint_red"] if msg else None, rep=msg["rep"] if msg else None)
            drawn = time.perf_counter()
            ok, _jpeg = cv2.imencode(".jpg", overlay, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
            done = time.perf_counter()
            if i < 30:  # warm-up: MediaPipe's first frames, the routes
                continue
            for name, value in (("wait", start - due), ("pose", posed - start), ("feedback", fed - posed),
                                ("draw", drawn - fed), ("jpeg", done - drawn), ("glass_to_glass", done - due)):
                stages[name].append(value)
    finally:
        estimator.close()
        sub.undeclare()
        pub.undeclare()
    return {"frames": n - 30, "fps": fps, "frame_size": list(frames[0].shape[:2][::-1]),
            "frames_skipped": skipped, "frames_without_feedback": missed,
            **{k: stats_ms(v) for k, v in stages.items()}}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=330)
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--out", type=Path, default=HERE / "results" / "glass.json")
    args = parser.parse_args()
    if not mediapipe_available():
        print("MediaPipe is not installed (the [camera] extra): nothing to measure")
        return 0
    load_before = os.getloadavg()
    frames, _truth = render_sequence("01", "correct")
    with tempfile.TemporaryDirectory() as tmp:
        model = save_model(train_model(generate("01", "correct"), GWRParams()), Path(tmp) / "model.npz")
        service = Service(model, ["g2g"])
        try:
            result = run(service, frames, args.frames, args.fps)
        finally:
            service.close()
    result = {"machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform(),
                          "load_average_before": load_before, "load_average_after": os.getloadavg()},
              "glass": result, "targets": {"glass_to_glass_p50_ms": 60.0,
                                           "met": bool(result["glass_to_glass"]["p50_ms"] <= 60.0)}}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))
    g = result["glass"]
    print(f"glass to glass at {g['fps']:g} fps ({g['frame_size'][0]}x{g['frame_size'][1]}): p50 "
          f"{g['glass_to_glass']['p50_ms']} ms, p99 {g['glass_to_glass']['p99_ms']} ms; p50 per stage: "
          + ", ".join(f"{k} {g[k]['p50_ms']} ms" for k in ("wait", "pose", "feedback", "draw", "jpeg"))
          + f"; {g['frames_skipped']} frame(s) skipped, {g['frames_without_feedback']} without feedback")
    print(f"load average {load_before} -> {os.getloadavg()}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
