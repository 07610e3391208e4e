"""Benchmark: seconds per synthesised frame (2 persons x 8 cameras x 1000x1000 by default).

Run: .venv/bin/python benchmarks/bench_synth.py [--frames N] [--width W] [--height H]
Prints a table; asserts nothing.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from worker.vision.synth.bundle_writer import SynthOptions, synthesize


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--persons", type=int, default=2)
    ap.add_argument("--cameras", type=int, default=8)
    ap.add_argument("--width", type=int, default=1000)
    ap.add_argument("--height", type=int, default=1000)
    ap.add_argument("--motion", default="hug")
    args, _ = ap.parse_known_args()
    opts = SynthOptions(
        persons=args.persons,
        cameras=args.cameras,
        frames=args.frames,
        width=args.width,
        height=args.height,
        motion=args.motion,
    )
    with tempfile.TemporaryDirectory() as tmp:
        report = synthesize(Path(tmp) / "b", opts)
    f = np.array(report.frame_s)
    print(
        f"synth: {args.persons} persons x {args.cameras} cameras x {args.width}x{args.height},"
        f" motion {args.motion}, {args.frames} frames"
    )
    print(f"{'set-up s':>10} {'median s/frame':>15} {'min':>7} {'max':>7}")
    print(f"{report.setup_s:>10.2f} {np.median(f):>15.2f} {f.min():>7.2f} {f.max():>7.2f}")


if __name__ == "__main__":
    main()
