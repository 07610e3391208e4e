"""Benchmark: the contact acceptance runs, several persons in contact tracked over a sequence.

Run: .venv/bin/python benchmarks/bench_contact.py MOTION PERSONS CAMERAS [--size PX]
     [--frames N] [--seed S] [--degraded] [--work DIR] [--synth-only] [--json FILE]

Synthesises ``troupe synth --motion MOTION --persons PERSONS --cameras CAMERAS --width PX
--height PX --frames N --seed S`` under ``--work`` (cached by name). ``--degraded`` adds
sensor noise 4, silhouette noise 0.2, calibration jitter 0.5 px and similar-toned clothes, and
removes ``masks/`` so that the tracker subtracts the background. Then tracks it with the
default settings (``track_bundle``, as ``troupe track``) and prints per person the mean joint
error, the labelling accuracy over the true foreground (overall and the worst camera; paper
Sec. 6.2.2), identity swaps and lost frames as ``troupe eval`` counts them, the share of
person-frames with global optimisation and the median seconds per frame. Frame 0 (the given
pose) is left out of the errors and timings. ``--synth-only`` stops after the synthesis, so
that one process can synthesise the next bundle while another tracks. Asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from suite.runs import BundleSpec, ensure_bundle, track_run  # noqa: E402

#: The degraded data of the refinement and contact benchmarks: `troupe synth` options.
DEGRADED = {
    "sensor_noise": 4.0,
    "silhouette_noise": 0.2,
    "calib_jitter_px": 0.5,
    "similar_tones": True,
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("motion")
    ap.add_argument("persons", type=int)
    ap.add_argument("cameras", type=int)
    ap.add_argument("--size", type=int, default=1000, help="image side, pixels")
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--degraded", action="store_true")
    ap.add_argument("--work", type=Path, default=Path("/tmp/troupe-bench-contact"))
    ap.add_argument("--synth-only", action="store_true")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = ap.parse_args()

    spec = BundleSpec(
        persons=args.persons, cameras=args.cameras, width=args.size, height=args.size,
        frames=args.frames, motion=args.motion, seed=args.seed,
    )  # fmt: skip
    bundle, _ = ensure_bundle(
        args.work,
        spec,
        name=spec.name + ("_degraded" if args.degraded else ""),
        options=replace(spec.options(), **DEGRADED) if args.degraded else None,
        drop_masks=args.degraded,
    )
    print(f"bundle {bundle} ({spec.describe()}{', degraded' if args.degraded else ''})")
    if args.synth_only:
        return
    out = args.work / "out" / bundle.name
    run = track_run(bundle, out, bundle.name)
    figures = {
        "bundle": bundle.name,
        "per_person_joint_mm": run.per_person_mm,
        "joint_error_mm": run.joint_error_mm,
        "label_accuracy": run.label_accuracy,
        "worst_camera": run.worst_camera,
        "identity_swaps": run.identity_swaps,
        "lost_frames": run.lost_frames,
        "global_share": run.global_share,
        "median_s_per_frame": run.median_s,
        "median_cpu_s_per_frame": run.median_cpu_s,
    }
    for key, value in figures.items():
        print(f"{key}: {value}")
    if args.json:
        args.json.write_text(json.dumps(figures, indent=2))


if __name__ == "__main__":
    main()
