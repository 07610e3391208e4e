"""Benchmark: Algorithm 1 per frame and person, with each stage's share.

Run: .venv/bin/python benchmarks/bench_tracking.py [--frames N] [--size PX] [--cameras C]
     [--motion NAME] [--bundle DIR]
Synthesises a one-person bundle (walk; or tracks ``--bundle``), tracks it and prints the median
seconds per frame per stage, the share of frames with global optimisation, the resident memory
over the sequence (flat = no leak) and the mean joint error. Frame 0 (the given pose) is not
timed. Asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

import numpy as np

from worker.capture.driver import track_bundle
from worker.vision.synth.bundle_writer import SynthOptions, synthesize
from worker.vision.tracking.evaluate import evaluate

_PAGE_MB = os.sysconf("SC_PAGE_SIZE") / 2**20


def resident_mb() -> float:
    """This process's resident set size now, MiB (Linux /proc/self/statm)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * _PAGE_MB


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--size", type=int, default=1000)
    ap.add_argument("--cameras", type=int, default=8)
    ap.add_argument("--motion", default="walk")
    ap.add_argument("--bundle", type=Path, default=None, help="track this one-person bundle")
    args, _ = ap.parse_known_args()
    stages: list[dict[str, float]] = []
    global_ran: list[bool] = []
    memory: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        bundle = args.bundle
        if bundle is None:
            bundle = Path(tmp) / "b"
            synthesize(
                bundle,
                SynthOptions(
                    persons=1,
                    cameras=args.cameras,
                    frames=args.frames,
                    width=args.size,
                    height=args.size,
                    motion=args.motion,
                ),
            )

        def on_frame(p) -> None:
            if p.frame > 0:
                est = next(iter(p.persons.values()))
                stages.append(dict(est.stage_seconds))
                global_ran.append(est.global_ran)
                memory.append(resident_mb())

        track_bundle(bundle, Path(tmp) / "t", on_frame=on_frame, frames=args.frames)
        report = evaluate(bundle, Path(tmp) / "t", plots=False)
    names = sorted({k for s in stages for k in s})
    totals = np.array([sum(s.values()) for s in stages])
    print(
        f"tracking: 1 person, {args.bundle}, {len(stages)} tracked frames"
        if args.bundle is not None
        else f"tracking: 1 person, {args.cameras} cameras, {args.size}x{args.size}, "
        f"{args.motion}, {len(stages)} tracked frames"
    )
    print(f"{'stage':>14} {'median s':>10} {'share':>7}")
    for n in names:
        v = np.array([s.get(n, 0.0) for s in stages])
        print(f"{n:>14} {np.median(v):>10.3f} {v.sum() / totals.sum():>7.1%}")
    print(f"{'total':>14} {np.median(totals):>10.3f}")
    print(f"global optimisation ran in {np.mean(global_ran):.0%} of the frames")
    q = max(len(memory) // 4, 1)
    print(
        f"resident memory MiB: first quarter {np.mean(memory[:q]):.0f}, "
        f"last quarter {np.mean(memory[-q:]):.0f}, max {max(memory):.0f}"
    )
    print(
        f"mean joint error: {report['joint_error_mm']['mean']:.1f} mm, lost frames {len(report['lost_frames'])}"
    )


if __name__ == "__main__":
    main()
