"""Benchmark: what surface refinement (paper Sec. 4.2) does to the vertex error, and where the
error is.

Run: .venv/bin/python benchmarks/bench_refinement.py BUNDLE [--frames N] [--work DIR] [--runs N]
BUNDLE: a one-person synthetic bundle, e.g.
``troupe synth B --persons 1 --cameras 8 --frames 200 --motion salsa --seed 0 --wobble 0.01``.

Tracks BUNDLE four times (``--runs N``: the first N): with refinement off (skeleton only), on
(the default settings), on with the paper's free V^r solved anew from V^p in every iteration
(``SurfaceRefinementSettings(displacement="free", iterate_from="skinned")``, the defaults before
these two settings), and on with the other reading of the carried surface
(``SurfaceRefinementSettings.carry = "accumulate"``), and prints for each: mean joint error,
mean vertex error (vertex to its true position, frame 0 left out), that error split along / across the true vertex normals (every 5th frame) and by body
region (the head: vertices whose dominant bone is the neck), and the change against skeleton
only (the surface refinement's target is -20 %). Asserts nothing.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from worker.capture.driver import track_bundle
from worker.vision.body.gltf_template import load_template
from worker.vision.bundle import load_bundle
from worker.vision.export.tracks_io import read_surfaces
from worker.vision.tracking.evaluate import evaluate
from worker.vision.tracking.settings import SurfaceRefinementSettings, TrackingSettings
from worker.vision.tracking.surface_refinement import vertex_normals

#: Every this many frames the error is split along / across the true normals (normals cost).
NORMAL_SPLIT_STRIDE = 5
#: The joint whose bone skins the head.
HEAD_BONE = "neck"


def error_parts(
    estimated: np.ndarray, truth: np.ndarray, faces: np.ndarray, head: np.ndarray
) -> dict[str, float]:
    """Mean errors in mm of estimated vs true vertices, both (F, V, 3) metres: all vertices,
    the head / the rest (head: (V,) bool), and the parts along / across the true normals."""
    error = estimated - truth
    distance = np.linalg.norm(error, axis=-1) * 1000.0
    sampled = range(0, len(truth), NORMAL_SPLIT_STRIDE)
    along, across = [], []
    for i in sampled:
        n = vertex_normals(truth[i], faces)
        a = np.einsum("vk,vk->v", error[i], n)
        along.append(np.abs(a) * 1000.0)
        across.append(np.linalg.norm(error[i] - a[:, None] * n, axis=1) * 1000.0)
    return {
        "all": float(distance.mean()),
        "head": float(distance[:, head].mean()),
        "rest": float(distance[:, ~head].mean()),
        "head_share": float(distance[:, head].sum() / distance.sum()),
        "along_normal": float(np.mean(along)),
        "across_normal": float(np.mean(across)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("bundle", type=Path)
    ap.add_argument("--frames", type=int, default=None, help="first N frames (default: all)")
    ap.add_argument("--work", type=Path, default=None, help="where the tracks go")
    ap.add_argument(
        "--runs", type=int, default=4, choices=range(2, 5), help="the first N runs only (2..4)"
    )
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="bench_refinement_"))

    bundle = load_bundle(args.bundle)
    pid = next(iter(bundle.templates))
    template = load_template(bundle.templates[pid], name=pid)
    names = [j.name for j in template.skeleton.joints]
    head = template.dominant_bone == names.index(HEAD_BONE)
    truth_all = np.load(args.bundle / "ground_truth" / "vertices.npz")[pid]

    runs = {
        "skeleton only": TrackingSettings(refinement=SurfaceRefinementSettings(enabled=False)),
        "refinement (default)": TrackingSettings(),
        "free, anew from V^p": TrackingSettings(
            refinement=SurfaceRefinementSettings(displacement="free", iterate_from="skinned")
        ),
        "refinement, accumulate": TrackingSettings(
            refinement=SurfaceRefinementSettings(carry="accumulate")
        ),
    }
    chosen = list(runs)[: args.runs]
    rows = {}
    for label in chosen:
        settings = runs[label]
        out = work / "".join(ch if ch.isalnum() else "_" for ch in label)
        track_bundle(args.bundle, out, settings=settings, frames=args.frames)
        report = evaluate(args.bundle, out, plots=False)
        estimated = read_surfaces(out / "surfaces.npz")[pid].astype(np.float64)
        n = len(estimated)
        parts = error_parts(estimated[1:n], truth_all[1:n], template.faces, head)
        rows[label] = {"joint": report["joint_error_mm"]["mean"], **parts}
        print(f"{label}: tracked {n} frames into {out}", flush=True)

    base = rows["skeleton only"]["all"]
    print(f"\nbundle {args.bundle}, person {pid}; errors in mm, frame 0 left out")
    print(
        f"{'run':22s} {'joint':>6s} {'vertex':>7s} {'change':>7s} {'head':>6s} "
        f"{'share':>6s} {'rest':>6s} {'along n':>8s} {'across n':>9s}"
    )
    for label, r in rows.items():
        print(
            f"{label:22s} {r['joint']:6.2f} {r['all']:7.2f} {100 * (r['all'] / base - 1):+6.1f}% "
            f"{r['head']:6.1f} {100 * r['head_share']:5.1f}% {r['rest']:6.2f} "
            f"{r['along_normal']:8.2f} {r['across_normal']:9.2f}"
        )


if __name__ == "__main__":
    main()
