"""Benchmark of Algorithm 2 end to end with 1 and with 2 processes: seconds per frame.

On a synthetic 2-person hug bundle (``troupe synth``: 8 cameras, 1000 x 1000, seed 0; cached
under --cache, the same bundle as bench_segmentation.py), every frame is segmented into the
persons (paper Sec. 5: appearance fit, shape prior, views) and then each person is tracked by
Algorithm 1 on his own silhouette (``worker.vision.tracking.sequence.SequenceTracker``). With
``TrackingSettings.processes`` = 2 the persons run in two worker processes and the views, the
appearance fits and the prior's pose samples in a pool of two (worker/vision/tracking/person_process.py,
worker/vision/segmentation/segment.py ``view_pool``); with 1 everything runs in-process.

Reports per setting the median wall seconds per frame (frames 1.., frame 0 is the templates'
pose) and its split (appearance fit, shape prior, views, tracking = the rest of the frame), the
parent's CPU seconds per frame, the speed-up of 2 processes over 1, and whether both settings
gave the same tracks (largest |theta| difference). The worker processes start before the timing.

Run: .venv/bin/python benchmarks/bench_parallel.py [--frames 10] [--processes 1,2]
     [--size 1000] [--cameras 8] [--json out.json]
Prints a table; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from worker.vision.bundle import load_bundle
from worker.vision.synth.bundle_writer import SynthOptions, synthesize
from worker.vision.tracking.sequence import SequenceTracker
from worker.vision.tracking.settings import TrackingSettings

DEFAULT_CACHE = Path("/tmp/troupe-bench-segmentation")
#: Frames synthesised (bench_segmentation.py's bundle has as many, so the cache is shared).
BUNDLE_FRAMES = 12
STAGES = ("appearance", "prior", "views", "tracking")


def bundle_for(args) -> Path:
    """The 2-person hug bundle of the options, synthesised once into the cache."""
    frames = max(BUNDLE_FRAMES, args.frames)
    name = f"hug_p2_c{args.cameras}_{args.size}_s0" + (
        "" if frames == BUNDLE_FRAMES else f"_f{frames}"
    )
    root = Path(args.cache) / name
    if not (root / "synth.json").is_file():
        print(f"synthesising {root} ...", flush=True)
        synthesize(
            root,
            SynthOptions(
                persons=2,
                cameras=args.cameras,
                frames=frames,
                width=args.size,
                height=args.size,
                motion="hug",
                seed=0,
            ),
        )
    return root


def run(root: Path, processes: int, n_frames: int) -> dict:
    """Track frames 0..n_frames-1 with ``processes``; per-frame wall / CPU seconds and stages."""
    rows = []
    thetas = []
    with SequenceTracker(load_bundle(root), None, TrackingSettings(processes=processes)) as seq:
        for i in range(n_frames):
            t0, c0 = time.perf_counter(), time.process_time()
            _, estimates = seq.process(i)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            thetas.append({pid: e.theta.copy() for pid, e in estimates.items()})
            if i == 0:
                continue
            seg = dict(seq.segmenter.timings)
            row = {k: seg.get(k, 0.0) for k in ("appearance", "prior", "views")}
            row["tracking"] = wall - seg.get("total", 0.0)
            row["wall"], row["cpu"] = wall, cpu
            rows.append(row)
            print(
                f"  processes={processes} frame {i}: {wall:.2f} s"
                f" ({', '.join(f'{k} {row[k]:.2f}' for k in STAGES)}; parent CPU {cpu:.2f} s)",
                flush=True,
            )
    median = {k: float(np.median([r[k] for r in rows])) for k in rows[0]}
    return {"median": median, "frames": rows, "thetas": thetas}


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--frames", type=int, default=10, help="frames tracked (frame 0 untimed)")
    ap.add_argument("--processes", default="1,2", help="comma list of TrackingSettings.processes")
    ap.add_argument("--size", type=int, default=1000, help="image width = height, pixels")
    ap.add_argument("--cameras", type=int, default=8)
    ap.add_argument("--cache", default=str(DEFAULT_CACHE))
    ap.add_argument("--json", default="", help="write the results here")
    args, _ = ap.parse_known_args()
    root = bundle_for(args)
    settings = [int(p) for p in args.processes.split(",") if p]
    load = os.getloadavg()[0]
    print(
        f"Algorithm 2: 2 persons x {args.cameras} cameras x {args.size}x{args.size}, hug,"
        f" frames 0..{args.frames - 1}; {os.cpu_count()} CPUs,"
        f" {platform.processor() or platform.machine()}, load average {load:.1f} at the start"
    )
    results = {p: run(root, p, args.frames) for p in settings}
    print("seconds per frame, median over frames 1..; CPU = the parent process only")
    print(
        f"{'processes':>9} {'frame s':>8} {'app s':>7} {'prior s':>8} {'views s':>8}"
        f" {'track s':>8} {'CPU s':>7} {'speed-up':>9}"
    )
    base = results[settings[0]]["median"]["wall"]
    for p in settings:
        m = results[p]["median"]
        print(
            f"{p:>9d} {m['wall']:>8.2f} {m['appearance']:>7.2f} {m['prior']:>8.2f}"
            f" {m['views']:>8.2f} {m['tracking']:>8.2f} {m['cpu']:>7.2f}"
            f" {base / m['wall']:>8.2f}x"
        )
    differences = {}
    for p in settings[1:]:
        diff = max(
            float(np.max(np.abs(a[pid] - b[pid])))
            for a, b in zip(results[settings[0]]["thetas"], results[p]["thetas"], strict=True)
            for pid in a
        )
        differences[p] = diff
        print(f"largest |theta| difference, processes={p} vs {settings[0]}: {diff:.3g}")
    print(f"load average at the end {os.getloadavg()[0]:.1f}")
    if args.json:
        doc = {
            "bundle": str(root),
            "frames": args.frames,
            "load_average_start": load,
            "results": {
                str(p): {
                    "median_s": results[p]["median"],
                    "frames_s": results[p]["frames"],
                    "speed_up": base / results[p]["median"]["wall"],
                }
                for p in settings
            },
            "theta_max_abs_difference": {str(p): d for p, d in differences.items()},
        }
        Path(args.json).write_text(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
