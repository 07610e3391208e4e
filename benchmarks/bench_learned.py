"""Benchmark of the learned-evidence stage (worker.vision.learned): prints seconds per frame.

Scene: Pose2Sim's Demo_MultiPerson (``tests/data``, read in place), 4 real views of
1088 x 1920 with 2 performers, each view used twice: 8 cameras x 2 persons per frame.

Rows:

* ``detect``: frame 0, the tiled detector in every view (whole frame + tiles), then the
  landmark model in every detection's ROI, every mask pasted into the full image;
* ``track``: frames 1..N, the ROIs from the previous frame's landmarks (no detector), the
  landmark model per person per view, every mask pasted (the steady state while tracking).

Each row gives wall seconds per frame and the process's CPU seconds per frame (all threads),
which depend less on what else the machine runs.

Run: .venv/bin/python benchmarks/bench_learned.py [--frames N] [--workers W] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

from worker.vision.learned import LearnedEvidence, LearnedSettings, rois_from  # noqa: E402

VIDEOS = (
    REPO_ROOT / "tests/data/perfanalytics__pose2sim/Pose2Sim/Demo_MultiPerson/videos"
)
VIEWS = ("cam01", "cam02", "cam03", "cam04")
REPEAT_VIEWS = 2


def read_frames(count: int) -> list[dict[str, np.ndarray]]:
    """The first ``count`` frames as camera -> RGB image, each view under two camera names."""
    frames: list[dict[str, np.ndarray]] = [{} for _ in range(count)]
    for cam in VIEWS:
        capture = cv2.VideoCapture(str(VIDEOS / f"{cam}.mp4"))
        for i in range(count):
            ok, bgr = capture.read()
            if not ok:
                raise SystemExit(f"cannot read frame {i} of {cam}")
            rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            for copy in range(REPEAT_VIEWS):
                frames[i][f"{cam}_{copy}"] = rgb
        capture.release()
    return frames


def paste_masks(evidence) -> int:
    """Touch every person's full-image mask (pasting it); returns how many."""
    masks = [e.mask for persons in evidence.persons.values() for e in persons.values()]
    return len(masks)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=11, help="frames read (1 detect + N-1 track)")
    parser.add_argument("--workers", type=int, default=2, help="threads of the stage's pool")
    parser.add_argument("--json", type=Path, default=None, help="also write the rows here")
    args = parser.parse_args()

    frames = read_frames(args.frames)
    settings = LearnedSettings(max_workers=args.workers)
    with LearnedEvidence(settings) as stage:
        # one warm-up call per thread and model (interpreters are made on first use)
        stage.frame("warm-up", frames[0])
        start, cpu = time.perf_counter(), time.process_time()
        evidence = stage.frame(0, frames[0])
        masks = paste_masks(evidence)
        detect_s, detect_cpu = time.perf_counter() - start, time.process_time() - cpu
        persons = sum(len(p) for p in evidence.persons.values())

        track_s, track_cpu = [], []
        for i in range(1, args.frames):
            rois = rois_from(evidence)
            start, cpu = time.perf_counter(), time.process_time()
            evidence = stage.frame(i, frames[i], rois)
            paste_masks(evidence)
            track_s.append(time.perf_counter() - start)
            track_cpu.append(time.process_time() - cpu)
        tracked = sum(len(p) for p in evidence.persons.values())

    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"load average {os.getloadavg()[0]:.1f} at the end (shared machines vary)"
    )
    print(
        f"cameras: {len(frames[0])} ({len(VIEWS)} Pose2Sim views x {REPEAT_VIEWS}), "
        f"pool threads: {args.workers}"
    )
    print(f"{'row':<8} {'persons':>8} {'frames':>7} {'s/frame':>9} {'cpu s/frame':>12}")
    print(
        f"{'detect':<8} {persons:>8} {1:>7} {detect_s:>9.3f} {detect_cpu:>12.3f}"
        f"   ({masks} masks pasted)"
    )
    if track_s:
        print(
            f"{'track':<8} {tracked:>8} {len(track_s):>7} {statistics.median(track_s):>9.3f}"
            f" {statistics.median(track_cpu):>12.3f}"
            f"   (median; wall min {min(track_s):.3f}, max {max(track_s):.3f})"
        )
    print("cpu s/frame: CPU seconds of this process (all threads); on an idle machine the wall")
    print("time is about cpu / min(cores, pool threads)")
    if args.json:
        rows = {"detect": {"persons": persons, "frames": 1, "s_per_frame": detect_s,
                           "cpu_s_per_frame": detect_cpu}}  # fmt: skip
        if track_s:
            rows["track"] = {
                "persons": tracked, "frames": len(track_s),
                "s_per_frame": statistics.median(track_s),
                "cpu_s_per_frame": statistics.median(track_cpu),
            }  # fmt: skip
        doc = {"cameras": len(frames[0]), "workers": args.workers,
               "load_average": os.getloadavg()[0], "rows": rows}  # fmt: skip
        args.json.write_text(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
