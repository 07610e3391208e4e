"""Ablation of Algorithm 1 (paper Fig. 10 / Fig. 16): which stages buy what.

Run: .venv/bin/python benchmarks/bench_ablation.py [--frames N] [--size PX] [--cameras C]
     [--motion NAME] [--wobble M] [--bundle DIR] [--variants NAME ...]

Synthesises one one-person bundle (or reuses ``--bundle``), tracks it with every variant

    local only | global only (ISA on the whole space every frame, 15 x 300) | local + global

each with and without surface refinement (Sec. 4.2), and prints per variant: joint error
mean +- std (mm), vertex error mean +- std (mm), lost frames, the share of frames where the
global optimisation ran and the median seconds per frame. Frame 0 (the given template pose)
is left out of every statistic. Asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from worker.capture.driver import track_bundle
from worker.vision.synth.bundle_writer import SynthOptions, synthesize
from worker.vision.tracking.evaluate import LOST_FRAME_MM
from worker.vision.tracking.settings import SurfaceRefinementSettings, TrackingSettings

#: Variant name -> (pipeline, surface refinement on).
VARIANTS: dict[str, tuple[str, bool]] = {
    "local": ("local", False),
    "local+refine": ("local", True),
    "global": ("global", False),
    "global+refine": ("global", True),
    "local+global": ("local+global", False),
    "local+global+refine": ("local+global", True),
}
#: Default wobble of the synthetic surface, metres (makes the refinement measurable).
DEFAULT_WOBBLE_M = 0.01


def _errors(bundle: Path, tracks_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """Joint errors (F-1, J) and vertex errors (F-1, V) in mm of frames 1.. of one person."""
    doc = json.loads((tracks_dir / "tracks.json").read_text())
    gt = json.loads((bundle / "ground_truth" / "joints.json").read_text())
    pid = next(iter(doc["persons"]))
    names = doc["persons"][pid]["joint_names"]
    g = gt["persons"][pid]
    gi = [g["joint_names"].index(n) for n in names]
    n = len(doc["frames"])
    truth = np.asarray(g["positions"], dtype=np.float64)[:n][:, gi]
    est = np.array([[f["persons"][pid]["joints"][nm] for nm in names] for f in doc["frames"]])
    joints = np.linalg.norm(est - truth, axis=-1)[1:] * 1000.0
    surf = np.load(tracks_dir / "surfaces.npz")[pid][:n]
    gt_v = np.load(bundle / "ground_truth" / "vertices.npz")[pid][:n]
    vertices = np.linalg.norm(surf.astype(np.float64) - gt_v, axis=-1)[1:] * 1000.0
    return joints, vertices


def run_variant(bundle: Path, out: Path, pipeline: str, refine: bool) -> dict[str, float]:
    """Track ``bundle`` with one variant; its row of the table."""
    settings = TrackingSettings(
        pipeline=pipeline, refinement=SurfaceRefinementSettings(enabled=refine)
    )
    seconds: list[float] = []
    global_ran: list[bool] = []

    def on_frame(p) -> None:
        if p.frame > 0:
            est = next(iter(p.persons.values()))
            seconds.append(est.seconds)
            global_ran.append(est.global_ran)

    t0 = time.perf_counter()
    track_bundle(bundle, out, settings=settings, on_frame=on_frame)
    wall = time.perf_counter() - t0
    joints, vertices = _errors(bundle, out)
    per_frame = joints.mean(axis=1)
    return {
        "joint_mean": float(joints.mean()),
        "joint_std": float(joints.std()),
        "vertex_mean": float(vertices.mean()),
        "vertex_std": float(vertices.std()),
        "lost": int((per_frame > LOST_FRAME_MM).sum()),
        "global_share": float(np.mean(global_ran)) if global_ran else 0.0,
        "median_s": float(np.median(seconds)) if seconds else 0.0,
        "wall_s": wall,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--size", type=int, default=400)
    ap.add_argument("--cameras", type=int, default=8)
    ap.add_argument("--motion", default="dance")
    ap.add_argument("--wobble", type=float, default=DEFAULT_WOBBLE_M, help="metres")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--bundle", type=Path, default=None, help="track this bundle instead")
    ap.add_argument("--variants", nargs="*", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--json", type=Path, default=None, help="also write the rows here")
    args = ap.parse_args()
    rows: dict[str, dict[str, float]] = {}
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
                    seed=args.seed,
                    wobble_m=args.wobble,
                ),
            )
            what = (
                f"{args.motion}, 1 person, {args.cameras} cameras, {args.size}x{args.size}, "
                f"{args.frames} frames, wobble {args.wobble} m, seed {args.seed}"
            )
        else:
            what = str(bundle)
        for name in args.variants:
            pipeline, refine = VARIANTS[name]
            rows[name] = run_variant(bundle, Path(tmp) / name, pipeline, refine)
            print(f"  done {name}: {rows[name]['wall_s']:.0f} s", flush=True)
    print(f"ablation: {what} (frame 0 left out)")
    print(
        f"{'variant':>20} {'joint mm':>14} {'vertex mm':>14} {'lost':>5} {'global':>7} "
        f"{'s/frame':>8}"
    )
    for name, r in rows.items():
        print(
            f"{name:>20} {r['joint_mean']:>6.1f} ± {r['joint_std']:<5.1f} "
            f"{r['vertex_mean']:>6.1f} ± {r['vertex_std']:<5.1f} {r['lost']:>5d} "
            f"{r['global_share']:>7.0%} {r['median_s']:>8.2f}"
        )
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
